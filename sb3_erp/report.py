"""``sb3-erp report DIR``: the paper's Table I and Figures 4-6 from ``<DIR>/<method>/seed<k>/`` runs.

Units: returns are raw episode returns; distances are reported in centimetres (the scale of the
paper's Table I, whose values only make sense in cm for a 0.21 m arm) and, in the CSV, in metres
too. Every value is a run's ``mean/best_<metric>``: the best so far of each task, averaged over
tasks, at the first iteration by which the episode count reached the threshold.
"""

from __future__ import annotations

import csv
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_erp.common.metrics import HIGHER_IS_BETTER, METRICS, read_metrics

THRESHOLDS = (60_000, 75_000, 80_000, 100_000)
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


def find_runs(root: Path, finished_only: bool = False) -> dict[str, dict[int, Path]]:
    """``{method: {seed: run folder}}`` for every folder holding a ``metrics.csv``.

    :param root: folder holding ``<method>/seed<k>/``.
    :param finished_only: skip runs without a final model (still running, or stopped).
    """
    runs: dict[str, dict[int, Path]] = {}
    for metrics in sorted(root.glob("*/seed*/metrics.csv")):
        run = metrics.parent
        if finished_only and not (run / "final_model.zip").is_file():
            continue
        runs.setdefault(run.parent.name, {})[int(run.name.removeprefix("seed"))] = run
    return runs


def value_at(rows: Sequence[dict[str, Any]], episodes: int, metric: str) -> float | None:
    """``mean/best_<metric>`` at the first row with at least ``episodes`` episodes (``None`` if not reached)."""
    for row in rows:
        if row["episodes"] >= episodes:
            return row[f"mean/best_{metric}"]
    return None


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% (rliable's aggregate; linear interpolation)."""
    values = np.sort(np.asarray(values, dtype=np.float64))
    n = len(values)
    lo, hi = 0.25 * n, 0.75 * n
    # Weighted mean over [lo, hi): whole samples inside, fractions at the edges.
    weights = np.clip(np.minimum(np.arange(1, n + 1), hi) - np.maximum(np.arange(n), lo), 0, None)
    return float(np.sum(weights * values) / np.sum(weights))


def bootstrap_ci(values: np.ndarray, stat: Any = iqm, n: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap interval of ``stat`` over runs."""
    rng = np.random.default_rng(seed)
    values = np.asarray(values, dtype=np.float64)
    samples = [stat(rng.choice(values, size=len(values), replace=True)) for _ in range(n)]
    return float(np.percentile(samples, 2.5)), float(np.percentile(samples, 97.5))


def table(runs: dict[str, dict[int, Path]], metrics: dict[tuple[str, int], list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Rows of Table I: one per metric and threshold, with mean, std and n per method."""
    rows = []
    for metric in METRICS:
        for threshold in THRESHOLDS:
            row: dict[str, Any] = {"metric": metric, "episodes": threshold}
            for method, seeds in runs.items():
                values = [value_at(metrics[(method, s)], threshold, metric) for s in seeds]
                values = [v * SCALE[metric] for v in values if v is not None]
                row[method] = (float(np.mean(values)), float(np.std(values)), len(values)) if values else None
            rows.append(row)
    return rows


def _fmt(cell: tuple[float, float, int] | None) -> str:
    if cell is None:
        return "n/a"
    mean, std, n = cell
    return f"{mean:.2f} ± {std:.2f} (n={n})"


def write_table(rows: list[dict[str, Any]], runs: dict[str, dict[int, Path]], out: Path) -> str:
    methods = list(runs)
    lines = []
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
    (out / "table1.md").write_text(markdown)
    with open(out / "table1.csv", "w", newline="") as f:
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


def write_iqm(runs: dict[str, dict[int, Path]], metrics: dict[tuple[str, int], list[dict[str, Any]]], out: Path) -> str:
    """IQM with 95% bootstrap CIs over seeds at each threshold (at the paper's scale)."""
    lines = ["| metric | episodes | " + " | ".join(runs) + " |", "|---" * (2 + len(runs)) + "|"]
    for metric in METRICS:
        for threshold in THRESHOLDS:
            cells = []
            for method, seeds in runs.items():
                values = np.array(
                    [v * SCALE[metric] for s in seeds if (v := value_at(metrics[(method, s)], threshold, metric)) is not None]
                )
                if len(values) == 0:
                    cells.append("n/a")
                    continue
                lo, hi = bootstrap_ci(values)
                cells.append(f"{iqm(values):.2f} [{lo:.2f}, {hi:.2f}] (n={len(values)})")
            lines.append(f"| {LABELS[metric]} | {threshold:,} | " + " | ".join(cells) + " |")
    markdown = "\n".join(lines) + "\n"
    (out / "iqm.md").write_text(markdown)
    return markdown


def _pyplot() -> Any:
    """matplotlib's pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def plot_curves(runs: dict[str, dict[int, Path]], metrics: dict[tuple[str, int], list[dict[str, Any]]], out: Path) -> Path:
    """Figure 4: the three metrics against episodes, mean and std band over seeds per method."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for method, seeds in runs.items():
        # Each seed's curve ends where its run got to; the mean is over the seeds present there.
        reach = max(metrics[(method, s)][-1]["episodes"] for s in seeds)
        grid = np.linspace(0, reach, 200)
        for ax, metric in zip(axes, METRICS):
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
    for ax, metric in zip(axes, METRICS):
        ax.set_xlabel("episodes (all tasks)")
        ax.set_title(("max " if HIGHER_IS_BETTER[metric] else "min ") + LABELS[metric])
        ax.grid(alpha=0.3)
    axes[0].legend()
    return _save(fig, out / "fig4_metrics.png")


def plot_selection(
    runs: dict[str, dict[int, Path]], metrics: dict[tuple[str, int], list[dict[str, Any]]], out: Path, window: int = 35
) -> Path | None:
    """Figure 6: how often ERP trained each task over a moving window of main-loop iterations."""
    if "erp-bpnn" not in runs:
        return None
    plt = _pyplot()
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
    return _save(fig, out / "fig6_selection.png")


def _best_models(run: Path, episodes: int | None, n_envs: int, seed: int) -> Iterator[tuple[str, Any, Any]]:
    """``(task name, task view, raw env)`` for each task's saved best policy (the view
    normalises the env's raw observations with the task's saved statistics).

    Uses ``best_at_<N>/`` for the smallest saved N >= ``episodes`` when the run saved snapshots,
    else ``best/`` (the best up to the end of the run). Every method sees the same goals (same seed).
    """
    from sb3_erp.config import read_run_config
    from sb3_erp.mt_ppo import MultiTaskPPO
    from sb3_erp.run import make_envs

    folder = run / "best"
    if episodes is not None:
        snapshots = sorted((int(p.name.removeprefix("best_at_")), p) for p in run.glob("best_at_*") if p.is_dir())
        later = [p for n, p in snapshots if n >= episodes]
        folder = later[0] if later else folder
    if not folder.is_dir():
        return
    config = read_run_config(run / "config.yml")
    config.n_envs = n_envs
    config.seed = seed
    envs = make_envs(config)
    for task_file in sorted(folder.glob("*.zip")):
        model = MultiTaskPPO.load(task_file)
        view = model.task_policy(task_file.stem)
        yield task_file.stem, view, envs[view.task]


def rollout_paths(run: Path, episodes: int | None, seed: int = 12345) -> dict[str, dict[str, np.ndarray]] | None:
    """Fingertip paths of one deterministic episode per arm with the run's best policies (see :func:`_best_models`)."""
    paths = {}
    for name, model, env in _best_models(run, episodes, n_envs=1, seed=seed):
        obs = env.reset()
        tips, target = [], None
        for _ in range(50):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, done, infos = env.step(action)
            tips.append(infos[0]["fingertip"])
            target = infos[0]["target"]
            if done[0]:
                break
        paths[name] = {"path": np.array(tips), "target": np.array(target)}
    return paths or None


def evaluate_best(
    run: Path, episodes: int | None, deterministic: bool, n_envs: int = 8, per_env: int = 2, seed: int = 12345
) -> dict[str, dict[str, float]]:
    """Each task's best policy re-run for ``n_envs * per_env`` episodes: mean return, final distance, deviation.

    :param run: a run folder.
    :param episodes: which snapshot (see :func:`_best_models`).
    :param deterministic: actions are the policy's mean (``True``) or sampled, as in training.
    :param n_envs: envs per task.
    :param per_env: episodes per env.
    :param seed: env seed (the same goals for every method).
    """
    results = {}
    for name, model, env in _best_models(run, episodes, n_envs=n_envs, seed=seed):
        obs = env.reset()
        finished: list[dict[str, float]] = []
        counts = np.zeros(n_envs, dtype=int)
        while (counts < per_env).any():
            action, _ = model.predict(obs, deterministic=deterministic)
            obs, _, dones, infos = env.step(action)
            for i in np.flatnonzero(dones):
                if counts[i] < per_env and "episode" in infos[i]:
                    finished.append(infos[i]["episode"])
                counts[i] += 1
        results[name] = {
            "return": float(np.mean([e["r"] for e in finished])),
            "distance": float(np.mean([e["distance"] for e in finished])),
            "path_deviation": float(np.mean([e["path_deviation"] for e in finished])),
        }
    return results


def write_policy_eval(runs: dict[str, dict[int, Path]], out: Path, episodes: int | None = 100_000) -> str | None:
    """The best policies at ``episodes`` re-run with sampled and with mean actions (``policy_eval.md``).

    The paper's metrics average the sampled training and evaluation episodes; this table shows how
    much of the final distance and deviation is the exploration noise of a stochastic policy.
    """
    cells: dict[tuple[str, bool], list[dict[str, float]]] = {}
    for method, seeds in runs.items():
        for run in seeds.values():
            for deterministic in (False, True):
                per_task = evaluate_best(run, episodes, deterministic)
                if per_task:
                    keys = ("return", "distance", "path_deviation")
                    mean = {k: float(np.mean([v[k] for v in per_task.values()])) for k in keys}
                    cells.setdefault((method, deterministic), []).append(mean)
    if not cells:
        return None
    lines = [
        f"Best policies at {episodes:,} episodes (or the run's end) re-run on the same 16 goals per arm, mean over arms, "
        "mean +- std over seeds (n). Distances in cm.",
        "",
        "| method | actions | return | final distance (cm) | deviation (cm) | n |",
        "|---|---|---|---|---|---|",
    ]
    for (method, deterministic), values in cells.items():
        row = [method, "mean (deterministic)" if deterministic else "sampled (as in training)"]
        for key, scale in (("return", 1.0), ("distance", 100.0), ("path_deviation", 100.0)):
            v = np.array([x[key] for x in values]) * scale
            row.append(f"{v.mean():.2f} +- {v.std():.2f}")
        row.append(str(len(values)))
        lines.append("| " + " | ".join(row) + " |")
    text = "\n".join(lines) + "\n"
    (out / "policy_eval.md").write_text(text)
    return text


def plot_paths(runs: dict[str, dict[int, Path]], out: Path, episodes: int | None = 80_000) -> Path | None:
    """Figure 5: end-effector paths and final positions of each arm for each method (seed 0 runs)."""
    plt = _pyplot()
    per_method = {m: rollout_paths(seeds[min(seeds)], episodes) for m, seeds in runs.items()}
    per_method = {m: p for m, p in per_method.items() if p}
    if not per_method:
        return None
    tasks = sorted({t for p in per_method.values() for t in p})
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 4.5), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for method, paths in per_method.items():
            if task in paths:
                path = paths[task]["path"] * 100
                line = ax.plot(path[:, 0], path[:, 1], label=method)[0]
                ax.plot(*path[-1], "o", color=line.get_color())
                target = paths[task]["target"] * 100
        ax.plot(*target, "*", color="red", markersize=14, label="goal")
        ax.add_patch(plt.Circle((0, 0), 21, fill=False, ls=":", color="grey"))
        ax.set_aspect("equal")
        ax.set_xlim(-23, 23)
        ax.set_ylim(-23, 23)
        ax.set_title(task)
        ax.set_xlabel("x (cm)")
    axes[0, 0].set_ylabel("y (cm)")
    axes[0, 0].legend(loc="lower left", fontsize=8)
    return _save(fig, out / "fig5_paths.png")


def report(
    root: str | Path,
    out: str | Path | None = None,
    path_episodes: int | None = 80_000,
    finished_only: bool = False,
    evaluate_policies: bool = False,
) -> Path:
    """Write Table I (Markdown, CSV), the IQM table and Figures 4-6 for the runs under ``root``.

    :param root: folder holding ``<method>/seed<k>/metrics.csv``.
    :param out: where to write (default ``<root>/report``).
    :param path_episodes: episode count whose best policies Figure 5 draws (see :func:`rollout_paths`).
    :param finished_only: leave out runs that have not finished (a partial curve would shift the
        mean where it ends).
    :param evaluate_policies: also re-run the best policies at 100K episodes with sampled and with
        mean actions (``policy_eval.md``, see :func:`write_policy_eval`).
    """
    root = Path(root)
    out = Path(out) if out is not None else root / "report"
    out.mkdir(parents=True, exist_ok=True)
    runs = find_runs(root, finished_only)
    if not runs:
        raise FileNotFoundError(f"no runs under {root} (expected <method>/seed<k>/metrics.csv)")
    order = ["erp-bpnn", "random-bpnn", "random-mlp"]
    runs = dict(sorted(runs.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order)))
    metrics = {(m, s): read_metrics(run / "metrics.csv") for m, seeds in runs.items() for s, run in seeds.items()}
    rows = table(runs, metrics)
    write_table(rows, runs, out)
    write_iqm(runs, metrics, out)
    plot_curves(runs, metrics, out)
    plot_selection(runs, metrics, out)
    plot_paths(runs, out, path_episodes)
    if evaluate_policies:
        write_policy_eval(runs, out)
    return out
