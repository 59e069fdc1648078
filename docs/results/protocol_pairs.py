"""Two evaluations of the same final policies, side by side: per policy the mean success over tasks
under each, their difference, and what the difference amounts to over the policies.

    python docs/results/protocol_pairs.py --drawn-sd metaworld_eval_each_goal.json metaworld_eval.json \
        docs/results/metaworld_mt10/runs docs/results/metaworld_mt10_choice/runs docs/results/metaworld_mt10_pilots/runs

Every ``<method>/seed<k>/`` record under the roots that holds both files is one pair. With the
mean action and one episode per goal (``metaworld_eval_each_goal.json``), a task's success rate is
the share of its 50 goal variations the policy solves, and Meta-World's 50 drawn goals
(``metaworld_eval.json``) are a sample of those variations with replacement: ``--drawn-sd`` adds
the standard deviation that sampling gives a policy's mean over tasks,
``sqrt(sum_t p_t (1 - p_t) / 50) / n_tasks`` from the first file's per-goal rates ``p_t``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np


def pairs(first: str, second: str, roots: list[Path]) -> list[tuple[str, dict, dict]]:
    """``(method seed, first evaluation, second evaluation)`` of every record holding both files."""
    found = []
    for root in roots:
        for record in sorted(root.glob("*/seed*")):
            a, b = record / first, record / second
            if a.is_file() and b.is_file():
                found.append((f"{record.parent.name} {record.name}", json.loads(a.read_text()), json.loads(b.read_text())))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("first", help="evaluation file of a record, e.g. metaworld_eval_each_goal.json")
    parser.add_argument("second", help="the evaluation to set it against, e.g. metaworld_eval.json")
    parser.add_argument("roots", nargs="+", type=Path, help="folders of <method>/seed<k>/ records")
    parser.add_argument("--drawn-sd", action="store_true", help="the sd 50 drawn goals give (first file: one per goal)")
    args = parser.parse_args()
    found = pairs(args.first, args.second, args.roots)
    if not found:
        raise SystemExit(f"no record under {', '.join(map(str, args.roots))} holds both {args.first} and {args.second}")
    extra = " drawn goals, expected sd (points) |" if args.drawn_sd else ""
    print(f"| policy | {args.first} (%) | {args.second} (%) | difference (points) | tasks that differ |{extra}")
    print("|---|---|---|---|---|" + ("---|" if args.drawn_sd else ""))
    diffs, expected = [], []
    for name, a, b in found:
        tasks = list(a["success"])
        d = 100 * (a["mean_success"] - b["mean_success"])
        differ = sum(a["success"][t] != b["success"][t] for t in tasks)
        sd = 100 * math.sqrt(sum(a["success"][t] * (1 - a["success"][t]) / 50 for t in tasks)) / len(tasks)
        diffs.append(d)
        expected.append(sd)
        print(
            f"| {name} | {100 * a['mean_success']:.1f} | {100 * b['mean_success']:.1f} | {d:+.1f} "
            f"| {differ} of {len(tasks)} |" + (f" {sd:.1f} |" if args.drawn_sd else "")
        )
    d = np.array(diffs)
    print()
    summary = (
        f"{len(d)} policies: difference mean {d.mean():+.2f} points, sample sd {d.std(ddof=1) if len(d) > 1 else 0:.2f}, "
        f"from {d.min():+.1f} to {d.max():+.1f} ({(d > 0).sum()} higher, {(d < 0).sum()} lower, {(d == 0).sum()} equal); "
        f"root mean square {math.sqrt((d**2).mean()):.2f}"
    )
    if args.drawn_sd:
        summary += f" against the sampling's expected {math.sqrt((np.array(expected) ** 2).mean()):.2f}"
    print(summary)


if __name__ == "__main__":
    main()
