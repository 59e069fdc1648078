"""``sb3-erp metaworld DIR``: Meta-World's evaluation of finished runs, and their tables and curves.

Each finished run of ``<DIR>/<method>/seed<k>/`` is evaluated once with Meta-World's protocol
(:func:`sb3_erp.envs.metaworld.evaluate_success`: 50 mean-action episodes per task); the result
goes to the run's ``metaworld_eval.json`` (with the run's wall time and steps), which later calls
read instead of evaluating again (and which a committed record keeps). The report
(``metaworld.md``, ``fig_metaworld_success.png``): success rate per task and mean over tasks,
mean ± sample std over seeds and the IQM over run x task scores with 95% bootstrap intervals
(as Meta-World+ reports), wall time,
and the learning curves of the success rates recorded during training.
"""

from __future__ import annotations

import csv
import json
import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_erp.envs.metaworld_goals import GOALS
from sb3_erp.experiments.figures import pyplot as _pyplot
from sb3_erp.experiments.figures import save_figure as _save
from sb3_erp.experiments.metrics import read_metrics
from sb3_erp.experiments.published import Published, load_published, published_table
from sb3_erp.experiments.report import ReportError, find_runs, metrics_file
from sb3_erp.experiments.stats import (
    BOOTSTRAP_REPS,
    detectable_difference,
    holm,
    iqm_interval,
    paired_permutation_test,
    probability_of_improvement,
    sample_std,
    smallest_sign_flip_p,
)
from sb3_erp.experiments.time_to_success import paired_threshold_table, threshold_table

EVAL_FILE = "metaworld_eval.json"
#: Each evaluation's actions and the file of a run that holds it: the policy's mean action
#: (Meta-World's protocol) or actions sampled from it, as in training.
EVAL_FILES = {"mean": EVAL_FILE, "sampled": "metaworld_eval_sampled.json"}


def eval_file(actions: str = "mean", goals: str = "random") -> str:
    """The file of a run that holds its evaluation with these ``actions`` and ``goals``:
    :data:`EVAL_FILES`' name, ``_each_goal`` before its suffix for ``goals="each"``.

    :param actions: one of :data:`EVAL_FILES`.
    :param goals: one of :data:`~sb3_erp.envs.metaworld_goals.GOALS`.
    :raises ReportError: another.
    """
    check_actions(actions)
    if goals not in GOALS:
        raise ReportError(f"goals must be one of {list(GOALS)}, got {goals!r}")
    name = EVAL_FILES[actions]
    return name if goals == "random" else name.replace(".json", "_each_goal.json")


ORDER = ("erp-bpnn", "random-bpnn", "random-mlp", "mtppo")
#: The controlled study's questions (``hyperparams/metaworld.yml``), each a paired comparison of
#: two arms that differ in one thing: (question, row, column). Holm's correction runs over the
#: ones a report has runs for; MTPPO, a reference arm, is in the all-pairs table only.
STUDY_QUESTIONS: tuple[tuple[str, str, str], ...] = (
    ("ERP's choice of task, with laterals", "erp-bpnn", "random-bpnn"),
    ("ERP's choice of task, independent MLPs", "erp-mlp", "random-mlp"),
    ("laterals, ERP's choice", "erp-bpnn", "erp-mlp"),
    ("laterals, random choice", "random-bpnn", "random-mlp"),
    ("normalised against raw returns as ERP's signal", "erp-bpnn", "erp-bpnn-raw"),
)


def wall_time(run: Path) -> float | None:
    """Seconds a run trained: the last ``time/time_elapsed`` of each (re)start's SB3 log, summed.

    ``None`` where the logs miss iterations (a start after iteration 1, a gap between restarts):
    a run resumed from a snapshot made on another machine, whose logs stayed there, trained
    longer than its logs say.
    """
    total, found, logged = 0.0, False, 0
    for progress in sorted((run / "sb3_logs").glob("*/progress.csv")):
        with progress.open() as f:
            rows = list(csv.DictReader(f))
        if not rows or not rows[-1].get("time/time_elapsed"):
            continue
        if rows[0].get("time/iterations"):  # one row an iteration (the CLI's log_interval 1)
            if int(float(rows[0]["time/iterations"])) > logged + 1:
                return None
            logged = int(float(rows[-1]["time/iterations"]))
        total += float(rows[-1]["time/time_elapsed"])
        found = True
    return total if found else None


def evaluate_run(
    run: Path,
    episodes: int = 50,
    n_envs: int | None = None,
    overwrite: bool = False,
    actions: str = "mean",
    goals: str = "random",
) -> dict[str, Any]:
    """The Meta-World evaluation of a finished run's final model, written to its
    ``metaworld_eval.json`` (:func:`eval_file`'s: ``metaworld_eval_sampled.json`` with sampled
    actions, ``..._each_goal.json`` with one episode per goal).

    :param run: a run folder with ``final_model.zip``.
    :param episodes: episodes per task (Meta-World: 50).
    :param n_envs: copies stepped together per task (default: the largest of 10 and its divisors
        that divides ``episodes``, 10 for Meta-World's 50).
    :param overwrite: evaluate again even if the file exists.
    :param actions: ``mean`` (Meta-World's protocol) or ``sampled`` (as in training, seeded).
    :param goals: ``random`` (a goal variation drawn at each reset, Meta-World's protocol) or
        ``each`` (episode ``e`` at variation ``e`` modulo 50: one episode per goal, TOPPO's).
    """
    check_episodes(episodes)
    path = run / eval_file(actions, goals)
    n_envs = math.gcd(episodes, EVAL_COPIES) if n_envs is None else n_envs
    from sb3_erp.envs.metaworld import evaluate_success
    from sb3_erp.mt_ppo import MultiTaskPPOBase

    if path.is_file() and not overwrite:
        return json.loads(path.read_text())
    model = MultiTaskPPOBase.load(run / "final_model.zip")
    result = evaluate_success(model, n_episodes=episodes, n_envs=n_envs, deterministic=actions == "mean", goals=goals)
    rows = read_metrics(metrics_file(run))  # type: ignore[arg-type]
    result.update(
        episodes_per_task=episodes,
        wall_time_s=wall_time(run),
        timesteps=model.num_timesteps,
        iterations=len(rows),
        episodes=int(rows[-1]["episodes"]) if rows else 0,
        goals=goals,
    )
    path.write_text(json.dumps(result, indent=2))
    return result


#: Copies stepped together per task in an evaluation (fewer where they do not divide the episodes).
EVAL_COPIES = 10


def check_episodes(episodes: int) -> None:
    """Evaluation episodes per task: at least one.

    :raises ReportError: fewer.
    """
    if episodes < 1:
        raise ReportError(f"episodes per task must be at least 1, got {episodes}")


def check_actions(actions: str) -> None:
    """An evaluation's actions: one of :data:`EVAL_FILES`.

    :raises ReportError: another.
    """
    if actions not in EVAL_FILES:
        raise ReportError(f"actions must be one of {sorted(EVAL_FILES)}, got {actions!r}")


def training_share(run: Path) -> float | None:
    """The share of a run's environment steps that were training rollouts (the rest: ERP's
    evaluation of the other tasks), from its ``metrics.csv`` and ``config.yml``."""
    from sb3_erp.experiments.config import read_yaml

    rows = read_metrics(metrics_file(run))  # type: ignore[arg-type]
    if not rows or not (run / "config.yml").is_file():
        return None
    # The saved config as written (validating it would need metaworld, which records do not).
    config = read_yaml(run / "config.yml")
    if config.get("policy") == "SharedMlpPolicy":
        return 1.0  # every rollout trains
    return len(rows) * config["n_envs"] * config["n_steps"] / rows[-1]["timesteps"]


def selection_signals(rows: Sequence[dict[str, Any]], names: Sequence[str], window: int = 5) -> dict[str, dict[str, float]]:
    """Per task, from one run's ``metrics.csv`` rows: the share of main-loop iterations that
    trained it, the median of its logged ERP (the slope the selector read: of normalised returns,
    or raw ones with ``erp_returns: raw``) and the median least-squares slope of its *raw* returns
    over its last ``window`` recorded values as of each iteration, both over the main loop's
    iterations (so with ``erp_returns: raw`` the two medians are the same).

    :param rows: the run's rows (:func:`~sb3_erp.experiments.metrics.read_metrics`).
    :param names: task names.
    :param window: points per raw slope (ERP's window).
    """
    from sb3_erp.mt_ppo.task_selection import least_squares_slope

    main = [r for r in rows if r["phase"] == "main"]
    signals = {}
    for name in names:
        # At every main-loop iteration, the slope of the task's last `window` recorded raw returns
        # as of that iteration: the same points, and the same weighting, as the ERP logged there.
        recorded: list[tuple[int, float]] = []
        slopes = []
        for r in rows:
            if r.get(f"{name}/return") is not None:
                recorded.append((r["iteration"], r[f"{name}/return"]))
            if r["phase"] == "main" and len(recorded) >= window:
                xs, ys = zip(*recorded[-window:])
                slopes.append(least_squares_slope(list(xs), list(ys)))
        erps = [r[f"{name}/erp"] for r in main if r.get(f"{name}/erp") is not None]
        signals[name] = {
            "trained": float(np.mean([r["task"] == name for r in main])) if main else float("nan"),
            "median_erp": float(np.median(erps)) if erps else float("nan"),
            "median_raw_slope": float(np.median(slopes)) if slopes else float("nan"),
        }
    return signals


def signals_table(runs: dict[str, dict[int, Path]], names: Sequence[str]) -> list[str]:
    """Markdown: :func:`selection_signals` per method that chooses a task per iteration (mean over
    its seeds), one row per method and task."""
    lines = [
        "What the task choice saw (main loop; mean over seeds of each run's value): share of iterations "
        "that trained the task, median logged ERP (the slope the selector read), median 5-point slope of "
        "the raw return.",
        "",
        "| method | task | trained (%) | median ERP | median raw-return slope |",
        "|---|---|---|---|---|",
    ]
    for method, seeds in runs.items():
        rows = [read_metrics(metrics_file(run)) for run in seeds.values()]  # type: ignore[arg-type]
        if any(r["task"] == "all" for run_rows in rows for r in run_rows):
            continue  # MTPPO: every task every iteration, no choice
        chose = [run_rows for run_rows in rows if any(r["phase"] == "main" for r in run_rows)]
        if not chose:
            lines.append(f"| {method} | every task | none: its runs ended inside the jumpstart | n/a | n/a |")
            continue
        per_run = [selection_signals(run_rows, names) for run_rows in chose]
        for name in names:
            trained, erp, raw = (
                np.nanmean([p[name][key] for p in per_run]) for key in ("trained", "median_erp", "median_raw_slope")
            )
            lines.append(f"| {method} | {name} | {100 * trained:.0f} | {erp:.3g} | {raw:.3g} |")
    return lines


def _cells(by_seed: dict[int, dict[str, Any]], names: Sequence[str], bootstrap_reps: int) -> tuple[str, str]:
    """The mean over tasks, mean ± sample std over seeds, and rliable's IQM over the run x task
    success scores with its 95% stratified-bootstrap interval (percent)."""
    means = 100 * np.array([r["mean_success"] for r in by_seed.values()], dtype=np.float64)
    scores = 100 * np.array([[r["success"][n] for n in names] for r in by_seed.values()], dtype=np.float64)
    point, lo, hi = iqm_interval(scores, reps=bootstrap_reps)
    spread = f"{sample_std(means):.1f}" if len(means) > 1 else "n/a"  # one seed: no spread
    return f"{means.mean():.1f} ± {spread}", f"{point:.1f} [{lo:.1f}, {hi:.1f}]"


def comparisons(
    results: dict[str, dict[int, dict[str, Any]]], names: Sequence[str], bootstrap_reps: int = BOOTSTRAP_REPS
) -> list[str]:
    """Every pair of methods: rliable's P(row > column) over run x task success scores with its
    95% stratified-bootstrap interval, and on the seeds both ran the mean paired difference of the
    mean success over tasks with the exact two-sided sign-flip test's p (Markdown lines).

    :param results: method -> seed -> the run's evaluation (``success`` per task, ``mean_success``).
    :param names: the task names, in column order.
    :param bootstrap_reps: bootstrap replications of each interval.
    """
    methods = list(results)
    lines = [
        "P(row > column) over run x task success scores (rliable; 95% stratified-bootstrap interval; above 0.5: "
        "row better); then, on the seeds both ran, the mean paired difference of the mean success over tasks "
        "(row minus column, points) and the exact two-sided sign-flip test's p, n shared seeds.",
        "",
        "| row \\ column | " + " | ".join(methods) + " |",
        "|---" * (1 + len(methods)) + "|",
    ]

    def scores(method: str, seeds: Sequence[int] | None = None) -> np.ndarray:
        runs = [results[method][s] for s in (seeds if seeds is not None else sorted(results[method]))]
        return 100 * np.array([[r["success"][n] for n in names] for r in runs], dtype=np.float64)

    for row in methods:
        cells = []
        for column in methods:
            if row == column:
                cells.append("")
                continue
            p, lo, hi = probability_of_improvement(scores(row), scores(column), reps=bootstrap_reps)
            shared, a, b = _paired_means(results, row, column)
            paired = ""
            if shared:
                paired = f"; {np.mean(np.subtract(a, b)):+.1f}, p {paired_permutation_test(a, b):.2f} (n={len(shared)})"
            cells.append(f"{p:.2f} [{lo:.2f}, {hi:.2f}]{paired}")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return lines


def _shared_seeds(results: dict[str, dict[int, dict[str, Any]]], row: str, column: str) -> list[int]:
    """The seeds both methods ran (none for a method without runs)."""
    return sorted(set(results.get(row, {})) & set(results.get(column, {})))


def _paired_means(
    results: dict[str, dict[int, dict[str, Any]]], row: str, column: str
) -> tuple[list[int], list[float], list[float]]:
    """The seeds both methods ran and, on them, each one's mean success over tasks (percent)."""
    shared = _shared_seeds(results, row, column)
    return (
        shared,
        [100 * results[row][s]["mean_success"] for s in shared],
        [100 * results[column][s]["mean_success"] for s in shared],
    )


def planned_comparisons(
    results: dict[str, dict[int, dict[str, Any]]],
    questions: Sequence[tuple[str, str, str]] = STUDY_QUESTIONS,
) -> list[str]:
    """The study's questions as one family of paired tests (Markdown lines; none when no
    question has runs for both arms): per question, the seeds both arms ran, the mean paired
    difference of the mean success over tasks, the exact two-sided sign-flip p, the smallest p
    that test can give at that many seeds, the p after Holm's correction over the family, and
    the difference the test would detect with 80% power at the family's Bonferroni level
    (:func:`~sb3_erp.experiments.stats.detectable_difference`, from the pairs' sample std;
    "n/a" past 14 pairs or below 2).

    :param results: method -> seed -> the run's evaluation (``mean_success``).
    :param questions: ``(question, row, column)`` triples; the difference is row minus column.
    """
    rows = []
    for question, row, column in questions:
        shared, a, b = _paired_means(results, row, column)
        if not shared:
            continue
        d = np.subtract(a, b)
        rows.append((question, row, column, d, paired_permutation_test(a, b)))
    if not rows:
        return []
    adjusted = holm([r[4] for r in rows])
    level = 0.05 / len(rows)  # Bonferroni's: what Holm's correction asks of a comparison at most
    lines = [
        "Planned comparisons, one family: each pairs two arms that differ in one thing, on the seeds both ran; "
        "mean paired difference of the mean success over tasks (row minus column, points), the exact two-sided "
        "sign-flip test's p, the smallest p that test can give with n pairs, p after Holm's correction over "
        "the family (reject at 0.05 when the corrected p is at most 0.05), and the difference the test detects "
        f"with 80% power at {level:.3g} (0.05 over the family's {len(rows)}, which Holm's correction never asks more "
        "than), were the paired differences normal with their observed sample std (points; none: no difference "
        "reaches that level with n pairs).",
        "",
        "| question | row - column | n | difference | p | smallest p at n | p, Holm | 80% power at |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (question, row, column, d, p), p_holm in zip(rows, adjusted):
        n = len(d)
        detectable = detectable_difference(n, sample_std(d), alpha=level) if n <= 14 else math.nan
        shown = "none" if math.isinf(detectable) else ("n/a" if math.isnan(detectable) else f"{detectable:.1f}")
        lines.append(
            f"| {question} | {row} - {column} | {n} | {float(d.mean()):+.1f} | {p:.3f} | {smallest_sign_flip_p(n):.3f} "
            f"| {p_holm:.3f} | {shown} |"
        )
    return lines


def planned_by_task(
    results: dict[str, dict[int, dict[str, Any]]],
    names: Sequence[str],
    questions: Sequence[tuple[str, str, str]] = STUDY_QUESTIONS,
) -> list[str]:
    """Where each planned comparison's difference comes from (Markdown lines; none when no
    question has runs for both arms): per question and task, the mean paired difference of the
    task's success (row minus column, points) on the seeds both arms ran, and how many of those
    pairs the row won and lost. Descriptive, with no test: the tests are the family's, on the mean
    over tasks, which is the mean of these cells.

    :param results: method -> seed -> the run's evaluation (``success`` per task).
    :param names: the task names, in column order.
    :param questions: ``(question, row, column)`` triples, as :func:`planned_comparisons`'.
    """
    rows = []
    for question, row, column in questions:
        shared = _shared_seeds(results, row, column)
        if not shared:
            continue
        cells = []
        for name in names:
            diffs = np.array([100 * (results[row][s]["success"][name] - results[column][s]["success"][name]) for s in shared])
            mean = round(float(diffs.mean()), 1) + 0.0  # + 0.0: a rounding residue is not shown as -0.0
            cells.append(f"{mean:+.1f} ({int((diffs > 0).sum())}+/{int((diffs < 0).sum())}-)")
        rows.append(f"| {question} | {row} - {column} | {len(shared)} | " + " | ".join(cells) + " |")
    if not rows:
        return []
    return [
        "Planned comparisons task by task (descriptive): mean paired difference of each task's success (row minus "
        "column, points) on the seeds both ran, and the pairs the row won (+) and lost (-); each row's cells "
        "average to its difference above.",
        "",
        "| question | row - column | n | " + " | ".join(names) + " |",
        "|---|---|---|" + "---|" * len(names),
        *rows,
    ]


def success_curves(rows: list[dict[str, Any]], names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Timesteps and the mean over tasks of each task's latest recorded success rate (training
    rollouts and evaluations, sampled actions), from the first row where every task has one."""
    latest: dict[str, float] = {}
    xs, ys = [], []
    for row in rows:
        for name in names:
            value = row.get(f"{name}/success_rate")
            if value is not None:
                latest[name] = value
        if len(latest) == len(names):
            xs.append(row["timesteps"])
            ys.append(float(np.mean(list(latest.values()))))
    return np.array(xs), np.array(ys)


def write_metaworld_report(
    root: str | Path,
    out: str | Path | None = None,
    evaluate: bool = True,
    episodes: int = 50,
    bootstrap_reps: int = BOOTSTRAP_REPS,
    pairs: Sequence[tuple[str, str]] | None = None,
    published: str | Path | Published | None = None,
    actions: str = "mean",
    goals: str = "random",
) -> str:
    """Evaluate the finished runs under ``root`` (unless done) and write ``metaworld.md`` and
    ``fig_metaworld_success.png`` into ``out``; return the Markdown.

    :param root: folder of ``<method>/seed<k>/`` runs (or records holding ``metaworld_eval.json``).
    :param out: where to write (default ``root``).
    :param evaluate: evaluate finished runs that have no ``metaworld_eval.json`` yet.
    :param episodes: evaluation episodes per task.
    :param bootstrap_reps: bootstrap replications of every interval.
    :param pairs: ``(row, column)`` methods that make the family of planned comparisons (each the
        row against the column, on the seeds both ran: mean success, task by task, steps to 50%
        and 80%); default :data:`STUDY_QUESTIONS`, the 4-task study's.
    :param published: published figures to set beside the methods' means (a file for
        :func:`~sb3_erp.experiments.published.load_published`, or its result), with the
        protocol's differences; read before any evaluation, so a bad file fails first.
    :param actions: ``mean``: Meta-World's protocol, into ``metaworld.md``; ``sampled``: the
        policies' sampled actions, as in training (each run's ``metaworld_eval_sampled.json``),
        into ``metaworld_sampled.md``: how much of a policy's success its noise carries.
    :param goals: ``random``: a goal variation drawn at each reset (Meta-World's protocol);
        ``each``: episode ``e`` at goal variation ``e`` modulo 50 (``episodes`` at most or a
        multiple of 50; 50: one episode per goal, TOPPO's protocol), each run's
        :func:`eval_file`, into ``metaworld_each_goal.md`` (``metaworld_sampled_each_goal.md``).
    """
    check_episodes(episodes)
    file = eval_file(actions, goals)
    if published is not None and not isinstance(published, Published):
        published = load_published(published)
    questions = STUDY_QUESTIONS if pairs is None else tuple((f"{r} against {c}", r, c) for r, c in pairs)
    root = Path(root)
    out = Path(out) if out is not None else root
    out.mkdir(parents=True, exist_ok=True)
    runs = find_runs(root, finished_only=True)
    runs = dict(sorted(runs.items(), key=lambda kv: ORDER.index(kv[0]) if kv[0] in ORDER else len(ORDER)))
    results: dict[str, dict[int, dict[str, Any]]] = {}
    for method, seeds in runs.items():
        for seed, run in seeds.items():
            if (run / file).is_file() or (evaluate and (run / "final_model.zip").is_file()):
                results.setdefault(method, {})[seed] = evaluate_run(run, episodes, actions=actions, goals=goals)
    if not results:
        raise ReportError(
            f"no finished, evaluated runs under {root} (a run is evaluated once it has final_model.zip; "
            f"with --no-evaluate, once it has {file})"
        )
    names = list(next(iter(next(iter(results.values())).values()))["success"])
    protocol = (
        f"Meta-World's protocol ({episodes} mean-action episodes per task)"
        if actions == "mean"
        else f"{episodes} episodes per task with actions sampled from the policy, as in training (not Meta-World's "
        "protocol, which takes the mean action)"
    )
    if goals == "each":
        protocol += ", each episode at the next of the task's goal variations in turn (one episode per goal, TOPPO's protocol)"
    lines = [
        f"Success rate (%) of the final policies, {protocol}, "
        "per method: mean over tasks, mean ± sample std (ddof 1) over seeds; IQM over run x task scores [95% "
        "stratified-bootstrap interval] (rliable).",
        "",
        "| method | seeds | " + " | ".join(names) + " | mean over tasks | mean over tasks, IQM [95% CI] | wall time (min) "
        "| steps training (%) |",
        "|---|---|" + "---|" * len(names) + "---|---|---|---|",
    ]
    for method, by_seed in results.items():
        per_task = [f"{100 * np.mean([r['success'][n] for r in by_seed.values()]):.0f}" for n in names]
        mean_cell, iqm_cell = _cells(by_seed, names, bootstrap_reps)
        walls = [r["wall_time_s"] / 60 for r in by_seed.values() if r.get("wall_time_s") is not None]
        wall = f"{np.mean(walls):.1f}" if walls else "n/a"
        if walls and len(walls) < len(by_seed):  # the others' logs miss iterations (wall_time)
            wall += f" ({len(walls)} of {len(by_seed)} seeds)"
        shares = [x for x in (training_share(runs[method][s]) for s in by_seed) if x is not None]
        share = f"{100 * np.mean(shares):.0f}" if shares else "n/a"
        lines.append(
            f"| {method} | {len(by_seed)} | " + " | ".join(per_task) + f" | {mean_cell} | {iqm_cell} | {wall} | {share} |"
        )
    if published is not None:
        means = {m: [100 * r["mean_success"] for _, r in sorted(by_seed.items())] for m, by_seed in results.items()}
        lines += ["", *published_table(means, published)]
    if len(results) > 1:
        lines += ["", *comparisons(results, names, bootstrap_reps)]
        planned = planned_comparisons(results, questions)
        if planned:
            lines += ["", *planned, "", *planned_by_task(results, names, questions)]
    evaluated = {method: {s: runs[method][s] for s in by_seed} for method, by_seed in results.items()}
    lines += ["", *threshold_table(evaluated, names)]
    paired = paired_threshold_table(evaluated, names, questions)
    if paired:
        lines += ["", *paired]
    lines += ["", *signals_table(runs, names)]
    lines += ["", "Per seed (mean success over tasks, %; steps, all tasks):", ""]
    for method, by_seed in results.items():
        cells = ", ".join(f"seed {s}: {100 * r['mean_success']:.0f} ({r['timesteps']:,})" for s, r in sorted(by_seed.items()))
        lines.append(f"- {method}: {cells}")
    text = "\n".join(lines) + "\n"
    (out / file.replace("metaworld_eval", "metaworld").replace(".json", ".md")).write_text(text)
    _plot(runs, names, out)
    return text


def _plot(runs: dict[str, dict[int, Path]], names: Sequence[str], out: Path) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for method, seeds in runs.items():
        curves = [success_curves(read_metrics(metrics_file(run)), names) for run in seeds.values()]  # type: ignore[arg-type]
        curves = [(x, y) for x, y in curves if len(x)]
        if not curves:
            continue
        grid = np.linspace(0, max(x[-1] for x, _ in curves), 200)
        ys = np.array([np.interp(grid, x, y, left=np.nan, right=np.nan) for x, y in curves]) * 100
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, std = np.nanmean(ys, axis=0), np.nanstd(ys, axis=0)
        ax.plot(grid, mean, label=f"{method} (n={len(curves)})")
        ax.fill_between(grid, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("environment steps (all tasks, training and evaluation)")
    ax.set_ylabel("success rate (%), mean over tasks")
    ax.set_title("Success rate recorded during training (sampled actions)")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, out / "fig_metaworld_success.png")
