#!/usr/bin/env bash
# Copy the ablation sweep's records here and redraw its report, with the committed ERP-BPNN and
# RANDOM-BPNN runs of the paper protocol as the baselines (unfinished runs' records are copied
# too, STATUS says how far they got; the report leaves them out).
#   bash docs/results/ablations/update.sh /work/abl/runs
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
bash "$here/../compare.sh" "$here" "$1"
