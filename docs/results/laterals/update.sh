#!/usr/bin/env bash
# Copy the subset-laterals runs' records here and redraw their report, with the committed
# ERP-BPNN and RANDOM-BPNN runs of the paper protocol as the baselines (issue 3/7).
#   sb3-erp reproduce --config hyperparams/reacher_laterals.yml --methods erp-bpnn-sources1 --seeds 3 --out /work/lat
#   bash docs/results/laterals/update.sh /work/lat
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
DEST="$here" SKIP_REPORT=1 bash "$here/../collect.sh" "$1"
mkdir -p "$here/baselines"
for m in erp-bpnn random-bpnn; do
  rm -rf "$here/baselines/$m"; ln -s "../../runs/$m" "$here/baselines/$m"
done
python -m sb3_erp.cli report "$here/baselines" "$here/runs" --out "$here" --finished-only --reading all --baseline random-bpnn
