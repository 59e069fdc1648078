"""How fast runs learn: the steps a run took to reach a mean success rate over its tasks.

Read from the evaluations during training that every method of a comparison shares: the
iterations that recorded every task's success rate (a per-task method's evaluation of the other
tasks, every ``eval_every``-th main-loop iteration, beside the trained task's own rollout;
MTPPO's every iteration). Both arms of a pair with the same ``eval_every`` and rollout sizes
evaluate at the same steps, so a schedule that learns faster shows here, at the resolution of
those evaluations (the table states it). A run that never reaches a threshold counts, in a paired
difference, as having reached it at its last step: a lower bound of its time, so the difference
it enters is, if anything, too small.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_erp.experiments.metrics import read_metrics
from sb3_erp.experiments.report import metrics_file
from sb3_erp.experiments.stats import paired_permutation_test

#: Mean success rates over tasks whose first crossing the reports give.
THRESHOLDS = (0.5, 0.8)


def evaluation_points(rows: Sequence[dict[str, Any]], names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Timesteps and mean success rate over tasks at the iterations that recorded every task's
    success rate (evaluations during training; sampled actions).

    :param rows: a run's ``metrics.csv`` rows (:func:`~sb3_erp.experiments.metrics.read_metrics`).
    :param names: the task names.
    """
    xs, ys = [], []
    for row in rows:
        values = [row.get(f"{name}/success_rate") for name in names]
        if all(v is not None for v in values):
            xs.append(row["timesteps"])
            ys.append(float(np.mean(values)))
    return np.array(xs, dtype=np.float64), np.array(ys, dtype=np.float64)


def steps_to(rows: Sequence[dict[str, Any]], names: Sequence[str], threshold: float) -> float | None:
    """The timesteps of the first evaluation whose mean success over tasks is at least
    ``threshold``; ``None`` if none is.

    :param rows: a run's ``metrics.csv`` rows.
    :param names: the task names.
    :param threshold: a mean success rate in [0, 1].
    """
    xs, ys = evaluation_points(rows, names)
    reached = np.nonzero(ys >= threshold)[0]
    return float(xs[reached[0]]) if len(reached) else None


def _runs_rows(seeds: dict[int, Path]) -> dict[int, list[dict[str, Any]]]:
    return {seed: read_metrics(metrics_file(run)) for seed, run in sorted(seeds.items())}  # type: ignore[arg-type]


def threshold_table(
    runs: dict[str, dict[int, Path]], names: Sequence[str], thresholds: Sequence[float] = THRESHOLDS
) -> list[str]:
    """Markdown: per method, its evaluations during training (how many a run, the median steps
    between two), and for each threshold the seeds that reached it and the mean and median of
    their steps to it (millions).

    :param runs: method -> seed -> run folder.
    :param names: the task names.
    :param thresholds: mean success rates.
    """
    head = " | ".join(f"{100 * t:.0f}%: reached | mean (M) | median (M)" for t in thresholds)
    lines = [
        "Steps to a mean success over tasks (all tasks' steps, training and evaluation, millions), from the "
        "evaluations during training (iterations that recorded every task's success rate, sampled actions): "
        "per method, evaluations a run and the median steps between two, then for each threshold the seeds "
        "that reached it and the mean and median of their steps.",
        "",
        f"| method | seeds | evaluations a run | steps between (M) | {head} |",
        "|---|---|---|---|" + "---|---|---|" * len(thresholds),
    ]
    for method, seeds in runs.items():
        by_seed = _runs_rows(seeds)
        points = [evaluation_points(rows, names)[0] for rows in by_seed.values()]
        counts = [len(x) for x in points]
        gaps = np.concatenate([np.diff(x) for x in points]) if any(c > 1 for c in counts) else np.array([])
        cells = [
            f"{method}",
            f"{len(by_seed)}",
            f"{int(np.median(counts))}",
            f"{np.median(gaps) / 1e6:.2f}" if len(gaps) else "n/a",
        ]
        for t in thresholds:
            reached = [s for s in (steps_to(rows, names, t) for rows in by_seed.values()) if s is not None]
            cells.append(f"{len(reached)} of {len(by_seed)}")
            cells += [f"{np.mean(reached) / 1e6:.2f}", f"{np.median(reached) / 1e6:.2f}"] if reached else ["n/a", "n/a"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def paired_steps(
    row_seeds: dict[int, Path], column_seeds: dict[int, Path], names: Sequence[str], threshold: float
) -> tuple[list[int], np.ndarray, np.ndarray, int]:
    """On the seeds both methods ran: each one's steps to ``threshold`` (a run that never reached
    it: its last step), and how many of those runs never reached it.

    :param row_seeds: seed -> run folder, one method.
    :param column_seeds: seed -> run folder, the other.
    :param names: the task names.
    :param threshold: a mean success rate.
    """
    shared = sorted(set(row_seeds) & set(column_seeds))
    censored = 0
    sides = []
    for seeds in (row_seeds, column_seeds):
        steps = []
        for seed in shared:
            rows = read_metrics(metrics_file(seeds[seed]))  # type: ignore[arg-type]
            reached = steps_to(rows, names, threshold)
            censored += reached is None
            steps.append(reached if reached is not None else float(rows[-1]["timesteps"]) if rows else np.nan)
        sides.append(np.array(steps, dtype=np.float64))
    return shared, sides[0], sides[1], censored


def paired_threshold_table(
    runs: dict[str, dict[int, Path]],
    names: Sequence[str],
    questions: Sequence[tuple[str, str, str]],
    thresholds: Sequence[float] = THRESHOLDS,
) -> list[str]:
    """Markdown (none when no question has runs for both arms): per question and threshold, on
    the seeds both arms ran, the mean paired difference of the steps to it (row minus column,
    millions: negative, the row got there first), the exact two-sided sign-flip test's p, the
    pairs the row got there first and later, and the runs that never reached it (counted at
    their last step).

    :param runs: method -> seed -> run folder.
    :param names: the task names.
    :param questions: ``(question, row, column)`` triples.
    :param thresholds: mean success rates.
    """
    lines = []
    for question, row, column in questions:
        if row not in runs or column not in runs:
            continue
        for t in thresholds:
            shared, a, b, censored = paired_steps(runs[row], runs[column], names, t)
            if not shared:
                continue
            d = (a - b) / 1e6
            lines.append(
                f"| {question} | {row} - {column} | {100 * t:.0f}% | {len(shared)} | {float(d.mean()):+.2f} "
                f"| {paired_permutation_test(a, b):.3f} | {int((d < 0).sum())}/{int((d > 0).sum())} | {censored} |"
            )
    if not lines:
        return []
    return [
        "Planned comparisons of the steps to a mean success over tasks (from the evaluations during training): "
        "mean paired difference (row minus column, millions of steps; negative: the row got there first), the "
        "exact two-sided sign-flip test's p, pairs where the row got there first / later, and runs that never "
        "reached the threshold (counted at their last step, a lower bound of their time).",
        "",
        "| question | row - column | threshold | n | difference (M) | p | first/later | not reached |",
        "|---|---|---|---|---|---|---|---|",
        *lines,
    ]
