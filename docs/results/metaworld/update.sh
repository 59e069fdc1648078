#!/usr/bin/env bash
# Copy the Meta-World benchmark's run records (and their Meta-World evaluations) here and redraw
# its table and curves (docs/METAWORLD.md):
#   sb3-erp reproduce --config hyperparams/metaworld.yml --methods erp-bpnn mtppo random-bpnn random-mlp --seeds 3 --out /work/mw_runs
#   sb3-erp metaworld /work/mw_runs            # evaluates each finished run once (metaworld_eval.json)
#   bash docs/results/metaworld/update.sh /work/mw_runs
# `reproduce --records docs/results/metaworld/runs` skips the runs recorded here as finished.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
DEST="$here" SKIP_REPORT=1 bash "$here/../collect.sh" "$1"
for run in "$1"/*/seed*; do
  [ -f "$run/metaworld_eval.json" ] || continue
  cp "$run/metaworld_eval.json" "$here/runs/$(basename "$(dirname "$run")")/$(basename "$run")/"
done
python -m sb3_erp.experiments.cli metaworld "$here/runs" --out "$here" --no-evaluate
