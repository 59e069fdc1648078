"""``sb3-erp report DIR``: the paper's Table I and Figures 4-6 from ``<DIR>/<method>/seed<k>/`` runs.

Units: returns are raw episode returns; distances are reported in centimetres (the scale of the
paper's Table I, whose values only make sense in cm for a 0.21 m arm) and, in the CSV, in metres
too. Every value is a run's ``mean/best_<metric>``: the best so far of each task, averaged over
tasks, at the first iteration by which the episode count reached the threshold (the reading
``mean-of-task-bests``; :data:`READINGS` has the others the paper's words allow).
"""

from __future__ import annotations

import csv
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_erp.experiments.figures import pyplot, save_figure
from sb3_erp.experiments.metrics import HIGHER_IS_BETTER, METRICS, read_metrics
from sb3_erp.experiments.policy_replay import plot_final_paths, plot_paths, write_final_eval, write_policy_eval
from sb3_erp.experiments.stats import (
    BOOTSTRAP_REPS,
    iqm_interval,
    paired_permutation_test,
    probability_of_improvement,
    sample_std,
)

THRESHOLDS = (60_000, 75_000, 80_000, 100_000)
#: How a run's value at a threshold aggregates the tasks (the paper: "achieved across all tasks",
#: "minimum ... obtained over all tasks", "the smallest expected deviation" E_T[...]):
#: ``mean-of-task-bests``: each task's best so far, then the mean over tasks (``mean/best_*``);
#: ``best-task``: the best task's best so far;
#: ``best-of-task-mean``: the mean over tasks at each main-loop iteration (every task recorded),
#: then the best of those means so far.
READINGS = ("mean-of-task-bests", "best-task", "best-of-task-mean")
LABELS = {
    "return": "Episodic Return",
    "distance": "Distance to Goal (cm)",
    "path_deviation": "Deviation from Shortest Path (cm)",
}
SCALE = {"return": 1.0, "distance": 100.0, "path_deviation": 100.0}  # to the paper's scale
#: The paper's Table I (mean, std over 5 seeds), for side-by-side comparison.
PAPER_TABLE = {
    "return": {
        "erp-bpnn": [(-7.95, 0.48), (-6.26, 0.20), (-6.09, 0.13), (-5.58, 0.08)],
        "random-bpnn": [(-9.55, 0.94), (-7.32, 0.45), (-6.72, 0.34), (-5.86, 0.17)],
        "random-mlp": [(-9.12, 0.82), (-7.24, 1.15), (-6.69, 0.91), (-5.95, 0.69)],
    },
    "distance": {
        "erp-bpnn": [(5.3, 1.79), (2.25, 0.33), (2.03, 0.34), (1.29, 0.18)],
        "random-bpnn": [(9.13, 2.86), (4.85, 1.58), (3.42, 0.97), (1.55, 0.4)],
        "random-mlp": [(7.92, 1.82), (4.82, 2.89), (3.57, 2.39), (2.25, 2.1)],
    },
    "path_deviation": {
        "erp-bpnn": [(21.25, 2.33), (16.71, 0.93), (15.85, 0.73), (13.94, 0.27)],
        "random-bpnn": [(24.39, 4.15), (21.29, 2.32), (18.03, 1.23), (14.97, 0.6)],
        "random-mlp": [(22.44, 3.01), (19.3, 1.48), (17.88, 1.97), (14.79, 0.8)],
    },
}


def metrics_file(run: Path) -> Path | None:
    """A run's ``metrics.csv``, or the gzipped record of it (``docs/results/runs/``)."""
    for name in ("metrics.csv", "metrics.csv.gz"):
        if (run / name).is_file():
            return run / name
    return None


def is_finished_record(run: Path) -> bool:
    """Whether a run folder (final model) or a committed record (``STATUS``) is of a finished run."""
    status = run / "STATUS"
    return (run / "final_model.zip").is_file() or (status.is_file() and status.read_text().strip() == "finished")


def find_runs(root: Path, finished_only: bool = False) -> dict[str, dict[int, Path]]:
    """``{method: {seed: run folder}}`` for every folder holding a ``metrics.csv`` (or a record's
    ``metrics.csv.gz``).

    :param root: folder holding ``<method>/seed<k>/``.
    :param finished_only: skip runs that have not finished (still running, or stopped).
    """
    runs: dict[str, dict[int, Path]] = {}
    for run in sorted({p.parent for p in root.glob("*/seed*/metrics.csv*")}):
        seed = run.name.removeprefix("seed")
        if not seed.isdigit() or metrics_file(run) is None or (finished_only and not is_finished_record(run)):
            continue
        runs.setdefault(run.parent.name, {})[int(seed)] = run
    return runs


class ReportError(ValueError):
    """A folder that ``report`` cannot read as runs, with what it expected."""


def _no_runs(roots: Sequence[Path]) -> ReportError:
    """The error for folders holding no ``<method>/seed<k>/`` runs, saying what they hold instead."""
    for root in roots:
        if metrics_file(root) is not None:
            return ReportError(
                f"{root} is one run; report reads a folder of runs laid out as <method>/seed<k>/ "
                f"(e.g. {root.parent.parent if root.parent.name else root.parent})"
            )
        if metrics_file(root.parent) is None and any(root.glob("seed*/metrics.csv*")):
            return ReportError(f"{root} holds the seeds of one method; give the folder above it ({root.parent})")
    return ReportError(f"no runs under {', '.join(map(str, roots))} (expected <method>/seed<k>/metrics.csv)")


def _warn_skipped(roots: Sequence[Path]) -> None:
    """Say which seed folders are left out for holding no ``metrics.csv`` (a run that never started)."""
    skipped = [run for root in roots for run in sorted(root.glob("*/seed*")) if run.is_dir() and metrics_file(run) is None]
    if skipped:
        warnings.warn(
            f"left out {len(skipped)} seed folder(s) with no metrics.csv (runs that never started): "
            + ", ".join(str(p) for p in skipped),
            stacklevel=3,
        )


def _with_rows(
    runs: dict[str, dict[int, Path]], metrics: dict[tuple[str, int], list[dict[str, Any]]]
) -> dict[str, dict[int, Path]]:
    """``runs`` less those whose ``metrics.csv`` holds no iteration yet, said in a warning."""
    empty = [run for method, seeds in runs.items() for seed, run in seeds.items() if not metrics[(method, seed)]]
    if empty:
        warnings.warn(
            f"left out {len(empty)} run(s) whose metrics.csv holds no iteration yet: " + ", ".join(map(str, empty)),
            stacklevel=3,
        )
    kept = {m: {s: run for s, run in seeds.items() if metrics[(m, s)]} for m, seeds in runs.items()}
    return {m: seeds for m, seeds in kept.items() if seeds}


#: The packages a run's ``run_info.json`` names whose versions can change its rows.
VERSIONED = ("torch", "stable_baselines3", "gymnasium", "mujoco", "numpy")


def installed_versions() -> dict[str, str]:
    """The installed versions of :data:`VERSIONED`, as ``run_info.json`` writes them."""
    from importlib.metadata import PackageNotFoundError, version

    found = {}
    for name in VERSIONED:
        try:
            found[name] = version(name.replace("_", "-"))
        except PackageNotFoundError:
            continue
    return found


def _warn_versions(runs: Iterable[Path]) -> None:
    """Warn when runs were made under versions other than the installed ones (their rows need not
    be reproduced bit for bit here)."""
    import json

    here = installed_versions()
    differ: dict[str, set[str]] = {}
    for run in runs:
        try:
            info = json.loads((run / "run_info.json").read_text())
        except (OSError, ValueError):
            continue
        for name, installed in here.items():
            made = info.get(name)
            if made is not None and made.split("+")[0] != installed.split("+")[0]:
                differ.setdefault(name, set()).add(made)
    if differ:
        listed = "; ".join(f"{name} {', '.join(sorted(v))} (installed: {here[name]})" for name, v in sorted(differ.items()))
        warnings.warn(
            f"some runs were made under other versions than the installed ones: {listed}. The tables are theirs; "
            "a re-run here may differ in the last bits (pip install -c constraints.txt gives the committed results' versions)",
            stacklevel=3,
        )


def _task_names(row: dict[str, Any]) -> list[str]:
    return [key.removesuffix("/best_return") for key in row if key.endswith("/best_return") and not key.startswith("mean/")]


def value_at(rows: Sequence[dict[str, Any]], episodes: int, metric: str, reading: str = READINGS[0]) -> float | None:
    """A run's value of ``metric`` at the first row with at least ``episodes`` episodes, under
    ``reading`` (see :data:`READINGS`); ``None`` if the run did not get there.

    :param rows: the run's ``metrics.csv`` rows.
    :param episodes: the threshold.
    :param metric: ``return``, ``distance`` or ``path_deviation``.
    :param reading: how the tasks are aggregated.
    """
    if reading not in READINGS:
        raise ValueError(f"reading must be one of {READINGS}, got {reading!r}")
    end = next((i for i, row in enumerate(rows) if row["episodes"] >= episodes), None)
    if end is None or f"mean/best_{metric}" not in rows[end]:
        return None
    best = max if HIGHER_IS_BETTER[metric] else min
    if reading == "mean-of-task-bests":
        return rows[end][f"mean/best_{metric}"]
    names = _task_names(rows[end])
    if reading == "best-task":
        values = [rows[end][f"{name}/best_{metric}"] for name in names]
        return None if any(v is None for v in values) else best(values)
    means = []
    for row in rows[: end + 1]:
        values = [row[f"{name}/{metric}"] for name in names]
        if all(v is not None for v in values):
            means.append(float(np.mean(values)))
    return best(means) if means else None


def task_values_at(rows: Sequence[dict[str, Any]], episodes: int, metric: str) -> list[float] | None:
    """Each task's best ``metric`` so far at the first row with at least ``episodes`` episodes
    (the run's scores on each task, for rliable's run x task statistics); ``None`` if the run did
    not get there or a task has none yet.

    :param rows: the run's ``metrics.csv`` rows.
    :param episodes: the threshold.
    :param metric: a metric of :data:`METRICS`.
    """
    end = next((i for i, row in enumerate(rows) if row["episodes"] >= episodes), None)
    if end is None:
        return None
    values = [rows[end].get(f"{name}/best_{metric}") for name in _task_names(rows[end])]
    return None if any(v is None for v in values) else [float(v) for v in values]


def score_matrix(
    metrics: dict[tuple[str, int], list[dict[str, Any]]], method: str, seeds: Sequence[int], episodes: int, metric: str
) -> np.ndarray:
    """The ``runs x tasks`` matrix of each run's per-task best at ``episodes`` (the paper's scale),
    runs that did not get there left out.

    :param metrics: every run's rows, by ``(method, seed)``.
    :param method: the method.
    :param seeds: its seeds.
    :param episodes: the threshold.
    :param metric: a metric of :data:`METRICS`.
    """
    found = [v for s in seeds if (v := task_values_at(metrics[(method, s)], episodes, metric)) is not None]
    if not found:
        return np.zeros((0, 0))
    return np.array(found, dtype=np.float64) * SCALE[metric]


def table(
    runs: dict[str, dict[int, Path]], metrics: dict[tuple[str, int], list[dict[str, Any]]], reading: str = READINGS[0]
) -> list[dict[str, Any]]:
    """Rows of Table I: one per metric and threshold, with mean, sample std (ddof 1) and n per method."""
    rows = []
    for metric in METRICS:
        for threshold in THRESHOLDS:
            row: dict[str, Any] = {"metric": metric, "episodes": threshold}
            for method, seeds in runs.items():
                values = [value_at(metrics[(method, s)], threshold, metric, reading) for s in seeds]
                values = [v * SCALE[metric] for v in values if v is not None]
                row[method] = (float(np.mean(values)), sample_std(values), len(values)) if values else None
            rows.append(row)
    return rows


def _fmt(cell: tuple[float, float, int] | None) -> str:
    if cell is None:
        return "n/a"
    mean, std, n = cell
    return f"{mean:.2f} ± {std:.2f} (n={n})"


def write_table(rows: list[dict[str, Any]], runs: dict[str, dict[int, Path]], out: Path, reading: str = READINGS[0]) -> str:
    """Table I as ``table1.md`` and ``table1.csv`` (``table1_<reading>.*`` for the other readings)."""
    methods = list(runs)
    stem = "table1" if reading == READINGS[0] else f"table1_{reading}"
    lines = [f"Reading: {reading}. Mean ± sample standard deviation (ddof 1) over seeds (n seeds).", ""]
    for metric in METRICS:
        lines += [
            f"| {LABELS[metric]} | "
            + " | ".join(f"**{m}** (ours)" for m in methods)
            + " | "
            + " | ".join(f"{m} (paper)" for m in methods)
            + " |"
        ]
        lines += ["|---" * (1 + 2 * len(methods)) + "|"]
        for row in (r for r in rows if r["metric"] == metric):
            ours = [_fmt(row[m]) for m in methods]
            paper = []
            for m in methods:
                ref = PAPER_TABLE[metric].get(m)
                paper.append(
                    f"{ref[THRESHOLDS.index(row['episodes'])][0]} ± {ref[THRESHOLDS.index(row['episodes'])][1]}" if ref else ""
                )
            lines.append(f"| {row['episodes']:,} episodes | " + " | ".join(ours) + " | " + " | ".join(paper) + " |")
        lines.append("")
    markdown = "\n".join(lines)
    (out / f"{stem}.md").write_text(markdown)
    with open(out / f"{stem}.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["metric", "episodes", "method", "mean", "std", "n", "unit", "mean_si", "std_si", "unit_si"])
        for row in rows:
            for m in methods:
                if row[m] is not None:
                    mean, std, n = row[m]
                    scale = SCALE[row["metric"]]
                    unit = "cm" if scale == 100.0 else "return"
                    writer.writerow(
                        [
                            row["metric"],
                            row["episodes"],
                            m,
                            mean,
                            std,
                            n,
                            unit,
                            mean / scale,
                            std / scale,
                            "m" if scale == 100.0 else "return",
                        ]
                    )
    return markdown


def write_paper_gap(tables: dict[str, list[dict[str, Any]]], out: Path) -> str | None:
    """``paper_gap.md``: per reading and metric, how far our Table I is from the paper's: the mean
    absolute difference over the cells both have (methods x thresholds, paper units), and how many
    of our means fall within the paper's mean ± its std."""
    lines = [
        "Distance of Table I from the paper's, per reading: mean |ours - paper| over the cells "
        "(methods x thresholds, paper units: return, cm), and cells whose mean lies within the paper's mean ± std.",
        "",
        "| reading | " + " | ".join(f"{LABELS[m]}: mean abs. diff. | within paper ± std" for m in METRICS) + " |",
        "|---" * (1 + 2 * len(METRICS)) + "|",
    ]
    found = False
    for reading, rows in tables.items():
        cells = []
        for metric in METRICS:
            gaps, inside = [], 0
            for row in (r for r in rows if r["metric"] == metric):
                for method, ref in PAPER_TABLE[metric].items():
                    if row.get(method) is None:
                        continue
                    mean, std = ref[THRESHOLDS.index(row["episodes"])]
                    gaps.append(abs(row[method][0] - mean))
                    inside += abs(row[method][0] - mean) <= std
            found = found or bool(gaps)
            cells += [f"{np.mean(gaps):.2f}" if gaps else "n/a", f"{inside} of {len(gaps)}"]
        lines.append(f"| {reading} | " + " | ".join(cells) + " |")
    if not found:
        return None
    text = "\n".join(lines) + "\n"
    (out / "paper_gap.md").write_text(text)
    return text


def _header(columns: list[str]) -> list[str]:
    """A Markdown table's header rows: metric, episodes, then ``columns``."""
    return ["| metric | episodes | " + " | ".join(columns) + " |", "|---" * (2 + len(columns)) + "|"]


def write_iqm(
    runs: dict[str, dict[int, Path]],
    metrics: dict[tuple[str, int], list[dict[str, Any]]],
    out: Path,
    bootstrap_reps: int = BOOTSTRAP_REPS,
) -> str:
    """``iqm.md``: rliable's IQM over every run x task score (each task's best so far at the
    threshold, the paper's scale) with its 95% stratified-bootstrap interval, per method.

    :param runs: method -> seed -> run folder.
    :param metrics: each run's metric rows, by (method, seed).
    :param out: where to write.
    :param bootstrap_reps: bootstrap replications of each interval.
    """
    lines = [
        "IQM over run x task scores (each task's best so far at the threshold; rliable), 95% stratified-bootstrap "
        "interval over runs, n runs.",
        "",
        *_header(list(runs)),
    ]
    for metric in METRICS:
        for threshold in THRESHOLDS:
            cells = []
            for method, seeds in runs.items():
                scores = score_matrix(metrics, method, list(seeds), threshold, metric)
                if len(scores) == 0:
                    cells.append("n/a")
                    continue
                point, lo, hi = iqm_interval(scores, reps=bootstrap_reps)
                cells.append(f"{point:.2f} [{lo:.2f}, {hi:.2f}] (n={len(scores)})")
            lines.append(f"| {LABELS[metric]} | {threshold:,} | " + " | ".join(cells) + " |")
    markdown = "\n".join(lines) + "\n"
    (out / "iqm.md").write_text(markdown)
    return markdown


def write_improvement(
    runs: dict[str, dict[int, Path]],
    metrics: dict[tuple[str, int], list[dict[str, Any]]],
    out: Path,
    baseline: str,
    reading: str = READINGS[0],
    bootstrap_reps: int = BOOTSTRAP_REPS,
) -> str | None:
    """``improvement.md``: for every method against ``baseline``, at each threshold and metric,
    rliable's probability of improvement over run x task scores with its 95% interval, and, on
    the seeds both have (a seed's task sequence is shared where the methods draw alike), the mean
    paired difference of the reading's value with the exact sign-flip test's p value.

    :param runs: method -> seed -> run folder.
    :param metrics: each run's metric rows, by (method, seed).
    :param out: where to write.
    :param baseline: the method every other is compared with.
    :param reading: the reading of the paired differences (:data:`READINGS`).
    :param bootstrap_reps: bootstrap replications of each interval.
    """
    if baseline not in runs:
        return None
    others = [m for m in runs if m != baseline]
    lines = [
        f"Against {baseline}: P(X > {baseline}) over run x task scores (rliable; 95% stratified-bootstrap interval; "
        f"above 0.5 is better), then on the shared seeds the mean paired difference of the {reading} value "
        "(X minus baseline, the paper's scale; better is higher for the return, lower for distances) and the exact "
        "two-sided sign-flip test's p.",
        "",
        *_header(others),
    ]
    for metric in METRICS:
        sign = 1.0 if HIGHER_IS_BETTER[metric] else -1.0  # rliable ranks higher as better
        for threshold in THRESHOLDS:
            base = score_matrix(metrics, baseline, list(runs[baseline]), threshold, metric)
            cells = []
            for method in others:
                mine = score_matrix(metrics, method, list(runs[method]), threshold, metric)
                if len(mine) == 0 or len(base) == 0:
                    cells.append("n/a")
                    continue
                p, lo, hi = probability_of_improvement(sign * mine, sign * base, reps=bootstrap_reps)
                cell = f"{p:.2f} [{lo:.2f}, {hi:.2f}] (n={len(mine)} vs {len(base)})"
                shared = [s for s in runs[method] if s in runs[baseline]]
                pairs = [
                    (x, y)
                    for s in shared
                    if (x := value_at(metrics[(method, s)], threshold, metric, reading)) is not None
                    and (y := value_at(metrics[(baseline, s)], threshold, metric, reading)) is not None
                ]
                if len(pairs) >= 2:
                    x, y = (np.array(v) * SCALE[metric] for v in zip(*pairs))
                    cell += f"; paired {np.mean(x - y):+.2f}, p = {paired_permutation_test(x, y):.3f} ({len(pairs)} seeds)"
                cells.append(cell)
            lines.append(f"| {LABELS[metric]} | {threshold:,} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (out / "improvement.md").write_text(text)
    return text


def plot_curves(runs: dict[str, dict[int, Path]], metrics: dict[tuple[str, int], list[dict[str, Any]]], out: Path) -> Path:
    """Figure 4: the three metrics against episodes, mean and std band over seeds per method."""
    plt = pyplot()
    # The metrics the runs recorded (a task set other than the reachers may have only the return).
    shown = [m for m in METRICS if any(f"mean/best_{m}" in rows[0] for rows in metrics.values() if rows)]
    fig, axes = plt.subplots(1, len(shown), figsize=(5 * len(shown), 4), squeeze=False)
    axes = axes[0]
    for method, seeds in runs.items():
        # Each seed's curve ends where its run got to; the mean is over the seeds present there.
        reach = max(metrics[(method, s)][-1]["episodes"] for s in seeds)
        grid = np.linspace(0, reach, 200)
        for ax, metric in zip(axes, shown):
            curves = []
            for s in seeds:
                rows = [r for r in metrics[(method, s)] if r[f"mean/best_{metric}"] is not None]
                if rows:
                    x = np.array([r["episodes"] for r in rows])
                    y = np.array([r[f"mean/best_{metric}"] for r in rows]) * SCALE[metric]
                    curves.append(np.interp(grid, x, y, left=np.nan, right=np.nan))
            if not curves:
                continue
            curves_arr = np.array(curves)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # grid points no seed reached
                mean, std = np.nanmean(curves_arr, axis=0), np.nanstd(curves_arr, axis=0)
            ax.plot(grid, mean, label=f"{method} (n={len(curves)})")
            ax.fill_between(grid, mean - std, mean + std, alpha=0.2)
    for ax, metric in zip(axes, shown):
        ax.set_xlabel("episodes (all tasks)")
        ax.set_title(("max " if HIGHER_IS_BETTER[metric] else "min ") + LABELS[metric])
        ax.grid(alpha=0.3)
    axes[0].legend()
    return save_figure(fig, out / "fig4_metrics.png")


def plot_selection(
    runs: dict[str, dict[int, Path]], metrics: dict[tuple[str, int], list[dict[str, Any]]], out: Path, window: int = 35
) -> Path | None:
    """Figure 6: how often ERP trained each task over a moving window of main-loop iterations."""
    if "erp-bpnn" not in runs:
        return None
    plt = pyplot()
    seeds = runs["erp-bpnn"]
    fig, axes = plt.subplots(len(seeds), 1, figsize=(10, 2.6 * len(seeds)), squeeze=False)
    for ax, seed in zip(axes[:, 0], seeds):
        rows = [r for r in metrics[("erp-bpnn", seed)] if r["phase"] == "main"]
        names = sorted({r["task"] for r in metrics[("erp-bpnn", seed)]})
        if len(rows) < window:
            continue
        chosen = np.array([[r["task"] == name for name in names] for r in rows], dtype=float)
        kernel = np.ones(window) / window
        for k, name in enumerate(names):
            ax.plot(np.arange(window, len(rows) + 1), np.convolve(chosen[:, k], kernel, mode="valid"), label=name)
        ax.set_ylabel("selection frequency")
        ax.set_title(f"erp-bpnn seed {seed}: tasks chosen by ERP, moving window of {window} iterations")
        ax.set_ylim(0, 1)
        ax.legend(loc="upper right")
    axes[-1, 0].set_xlabel("main-loop iteration")
    return save_figure(fig, out / "fig6_selection.png")


def report(
    root: str | Path | Sequence[str | Path],
    out: str | Path | None = None,
    path_episodes: int | None = 80_000,
    finished_only: bool = False,
    evaluate_policies: bool = False,
    readings: Sequence[str] = (READINGS[0],),
    baseline: str | None = None,
    evaluate_final_episodes: int = 0,
    bootstrap_reps: int = BOOTSTRAP_REPS,
) -> Path:
    """Write Table I (Markdown, CSV), the IQM table and Figures 4-6 for the runs under ``root``.

    :param root: folder holding ``<method>/seed<k>/metrics.csv`` (or the records'
        ``metrics.csv.gz``), or several such folders (their methods must differ).
    :param out: where to write (default ``<first root>/report``).
    :param path_episodes: episode count whose best policies Figure 5 draws (see :func:`rollout_paths`).
    :param finished_only: leave out runs that have not finished (a partial curve would shift the
        mean where it ends).
    :param evaluate_policies: also re-run the best policies at 100K episodes with sampled and with
        mean actions (``policy_eval.md``, see :func:`write_policy_eval`).
    :param readings: the readings Table I is written under (:data:`READINGS`; the first of them
        is ``table1.md`` when it is the default one, the others ``table1_<reading>.md``).
    :param baseline: a method to compare every other with (``improvement.md``).
    :param evaluate_final_episodes: if > 0, evaluate the final policies with that many
        mean-action episodes per task and seed (``final_eval.md``, any task set).
    :param bootstrap_reps: bootstrap replications of every interval (rliable's default is 50,000;
        fewer make a report faster and its intervals' ends noisier).
    """
    roots = [Path(root)] if isinstance(root, (str, Path)) else [Path(r) for r in root]
    out = Path(out) if out is not None else roots[0] / "report"
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[str, dict[int, Path]] = {}
    for folder in roots:
        for method, seeds in find_runs(folder, finished_only).items():
            if method in runs:
                raise ValueError(f"method {method!r} is in more than one of {[str(r) for r in roots]}")
            runs[method] = seeds
    if not runs:
        raise _no_runs(roots)
    _warn_skipped(roots)
    metrics = {(m, s): read_metrics(metrics_file(run)) for m, seeds in runs.items() for s, run in seeds.items()}  # type: ignore[arg-type]
    runs = _with_rows(runs, metrics)
    if not runs:
        raise ReportError(
            f"no run under {', '.join(map(str, roots))} has finished an iteration yet "
            "(every metrics.csv holds its header only)"
        )
    for reading in readings:
        if reading not in READINGS:
            raise ValueError(f"reading must be one of {READINGS}, got {reading!r}")
    _warn_versions(run for seeds in runs.values() for run in seeds.values())
    order = ["erp-bpnn", "random-bpnn", "random-mlp", "mtppo"]
    runs = dict(sorted(runs.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order)))
    tables = {reading: table(runs, metrics, reading) for reading in readings}
    # Table I is the paper's reacher metrics; task sets without them (no final distances) get
    # no Table I, IQM or improvement table, rather than tables of n/a.
    reached = any(r.get("mean/best_distance") is not None for rows in metrics.values() for r in rows)
    if reached:
        longest = max(rows[-1]["episodes"] for rows in metrics.values() if rows)
        if longest < THRESHOLDS[0]:
            warnings.warn(
                f"Table I reads the runs at {', '.join(f'{t:,}' for t in THRESHOLDS)} episodes and the longest run has "
                f"{longest:,.0f}: every cell is n/a (the curves in fig4_metrics.png show the runs as far as they went)",
                stacklevel=2,
            )
        for reading, rows in tables.items():
            write_table(rows, runs, out, reading)
        write_paper_gap(tables, out)
        write_iqm(runs, metrics, out, bootstrap_reps)
        if baseline is not None:
            write_improvement(runs, metrics, out, baseline, bootstrap_reps=bootstrap_reps)
    plot_curves(runs, metrics, out)
    plot_selection(runs, metrics, out)
    plot_paths(runs, out, path_episodes)
    plot_final_paths(runs, out)
    if evaluate_policies:
        write_policy_eval(runs, out)
    if evaluate_final_episodes > 0:
        write_final_eval(runs, out, evaluate_final_episodes, bootstrap_reps)
    return out
