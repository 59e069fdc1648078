#!/usr/bin/env bash
# Copy a variant's run records into DEST and draw its report there, with the committed ERP-BPNN
# and RANDOM-BPNN runs of the paper protocol (docs/results/runs) as the baselines.
#   bash docs/results/compare.sh DEST RUNS_DIR
set -euo pipefail
results=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$1"
dest=$(cd "$1" && pwd)
DEST="$dest" SKIP_REPORT=1 bash "$results/collect.sh" "$2"
mkdir -p "$dest/baselines"
for m in erp-bpnn random-bpnn; do
  rm -rf "$dest/baselines/$m"; ln -s "../../runs/$m" "$dest/baselines/$m"
done
python -m sb3_erp.experiments.cli report "$dest/baselines" "$dest/runs" --out "$dest" --finished-only --reading all --baseline random-bpnn
