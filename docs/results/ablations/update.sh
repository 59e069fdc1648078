#!/usr/bin/env bash
# Copy the ablation sweep's finished records here and redraw its report, with the committed
# ERP-BPNN and RANDOM-BPNN runs of the paper protocol as the baselines.
#   bash docs/results/ablations/update.sh /work/abl/runs
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
DEST="$here" SKIP_REPORT=1 bash "$here/../collect.sh" "$1"
# Unfinished runs' records are copied too (STATUS says how far they got); the report leaves them out.
mkdir -p "$here/baselines"
for m in erp-bpnn random-bpnn; do
  rm -rf "$here/baselines/$m"; ln -s "../../runs/$m" "$here/baselines/$m"
done
python -m sb3_erp.cli report "$here/baselines" "$here/runs" --out "$here" --finished-only --reading all --baseline random-bpnn
