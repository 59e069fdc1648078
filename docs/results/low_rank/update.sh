#!/usr/bin/env bash
# Copy the low-rank-laterals runs' records here and redraw their report, with the committed
# ERP-BPNN and RANDOM-BPNN runs of the paper protocol as the baselines.
#   sb3-erp reproduce --config hyperparams/reacher_laterals.yml --methods erp-bpnn-rank1 --seeds 3 --jobs 3 --out /work/rank
#   bash docs/results/low_rank/update.sh /work/rank
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
bash "$here/../compare.sh" "$here" "$1"
