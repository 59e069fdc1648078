#!/usr/bin/env bash
# Copy the subset-laterals runs' records here and redraw their report, with the committed
# ERP-BPNN and RANDOM-BPNN runs of the paper protocol as the baselines.
#   sb3-erp reproduce --config hyperparams/reacher_laterals.yml --methods erp-bpnn-sources1 --seeds 3 --out /work/lat
#   bash docs/results/laterals/update.sh /work/lat
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
bash "$here/../compare.sh" "$here" "$1"
