#!/usr/bin/env bash
# Copy the eval_every runs' records here and redraw their report, with the committed ERP-BPNN
# and RANDOM-BPNN runs of the paper protocol as the baselines.
#   sb3-erp reproduce --config hyperparams/reacher_eval_every.yml --methods erp-bpnn-eval3 --seeds 3 --out /work/ev_runs
#   bash docs/results/eval_every/update.sh /work/ev_runs
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
bash "$here/../compare.sh" "$here" "$1"
