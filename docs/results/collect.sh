#!/usr/bin/env bash
# Copy a protocol's run records (small) into docs/results (or $DEST) and draw the report there.
#   bash docs/results/collect.sh RUNS_DIR [CODE_DIR]
#   DEST=docs/results/single_goal REPORT_ARGS="--reading all" bash docs/results/collect.sh RUNS_DIR
#   SKIP_REPORT=1: copy the records only (finished runs get STATUS finished, others their progress)
# CODE_DIR: a checkout of the commit that made the runs (their run_info.json names it), needed
# when the saved models' parameter layout differs from this checkout's (Figure 5 loads them).
set -euo pipefail
runs=$(cd "$1" && pwd)
code=${2:-}
here=$(cd "$(dirname "$0")" && pwd)
code_root=$(cd "$here/../.." && pwd)
if [ -n "${DEST:-}" ]; then mkdir -p "$DEST"; here=$(cd "$DEST" && pwd); fi
for run in "$runs"/*/seed*; do
  [ -f "$run/metrics.csv" ] || continue
  dest="$here/runs/$(basename "$(dirname "$run")")/$(basename "$run")"
  mkdir -p "$dest"
  gzip -9 -c "$run/metrics.csv" > "$dest/metrics.csv.gz"
  cp "$run/config.yml" "$run/run_info.json" "$dest/"
  if [ -f "$run/final_model.zip" ]; then echo finished > "$dest/STATUS"; else echo "unfinished: $(($(wc -l < "$run/metrics.csv") - 1)) iterations" > "$dest/STATUS"; fi
done
if [ -n "${SKIP_REPORT:-}" ]; then
  exit 0
elif [ -n "$code" ]; then
  cp "$code_root/sb3_erp/experiments/report.py" "$code/sb3_erp/report_now.py"
  # From inside $code, so that its sb3_erp (not this checkout's) is the one imported.
  cd "$code" && PYTHONPATH="$code" python -c "import sys; from sb3_erp.report_now import report; report(sys.argv[1], sys.argv[2], finished_only=True)" "$runs" "$here"
else
  # shellcheck disable=SC2086
  python -m sb3_erp.experiments.cli report "$runs" --out "$here" --finished-only --evaluate-policies ${REPORT_ARGS:-}
fi
