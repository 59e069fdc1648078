"""What the 10-seed comparison of ERP-BPNN with RANDOM-BPNN could detect: per metric and
threshold, the paired differences' mean, sign-flip p and sample std, and the difference the test
detects with 80% power at 0.05, were the differences normal with that spread
(``sb3_erp.experiments.stats.detectable_difference``). Writes ``power.md`` beside this file:

    python docs/results/ten_seeds/power.py
"""

from pathlib import Path

import numpy as np

from sb3_erp.experiments.metrics import read_metrics
from sb3_erp.experiments.report import LABELS, METRICS, SCALE, THRESHOLDS, find_runs, metrics_file, value_at
from sb3_erp.experiments.stats import detectable_difference, paired_permutation_test, sample_std

here = Path(__file__).resolve().parent
runs = find_runs(here.parents[0] / "runs", finished_only=True)
methods = ("erp-bpnn", "random-bpnn")
seeds = sorted(set(runs[methods[0]]) & set(runs[methods[1]]))
rows = {(m, s): read_metrics(metrics_file(runs[m][s])) for m in methods for s in seeds}
lines = [
    f"ERP-BPNN minus RANDOM-BPNN on seeds {seeds[0]}-{seeds[-1]} (mean-of-task-bests reading, the paper's scale): "
    "mean paired difference, exact two-sided sign-flip p, sample std of the differences, and the difference "
    "the test detects with 80% power at 0.05 were the differences normal with that std.",
    "",
    "| metric | episodes | n | difference | p | std | 80% power at |",
    "|---|---|---|---|---|---|---|",
]
for metric in METRICS:
    for threshold in THRESHOLDS:
        x, y = (np.array([value_at(rows[(m, s)], threshold, metric) for s in seeds]) * SCALE[metric] for m in methods)
        d = x - y
        spread = sample_std(d)
        lines.append(
            f"| {LABELS[metric]} | {threshold:,} | {len(d)} | {d.mean():+.2f} | {paired_permutation_test(x, y):.3f} "
            f"| {spread:.2f} | {detectable_difference(len(d), spread, alpha=0.05):.2f} |"
        )
(here / "power.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
