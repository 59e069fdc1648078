"""The ``sb3-erp`` command line."""

from __future__ import annotations

import argparse
import errno
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_erp.common.checkpoint import CheckpointError
from sb3_erp.experiments.config import DEFAULT_CONFIG, ConfigError, load_config, validate
from sb3_erp.experiments.errors import MissingExtraError, missing_harness_module
from sb3_erp.experiments.report import ReportError
from sb3_erp.experiments.run_folder import RunFolderError, has_checkpoint
from sb3_erp.experiments.stats import BOOTSTRAP_REPS

DEFAULT_METHOD = "erp-bpnn"


def _train(args: argparse.Namespace) -> int:
    import dataclasses
    import signal

    from sb3_erp.experiments.config import read_run_config
    from sb3_erp.experiments.run import BUDGETS, train, with_a_tasks_share
    from sb3_erp.experiments.run_folder import CONFIG, is_finished, metric_rows

    if args.resume:
        out = Path(args.resume)
        if not (out / CONFIG).is_file():
            raise ConfigError(f"{out}: no {CONFIG}, so not a run folder to resume")
        config = read_run_config(out / CONFIG)
        _check_resume_flags(args, out, config)
        if args.episodes is not None:
            config = dataclasses.replace(config, n_episodes=args.episodes)
        if args.timesteps is not None:
            config = dataclasses.replace(config, n_timesteps=args.timesteps)
        if args.add_task is not None:
            if args.add_task in [*config.envs, *config.added_envs]:
                raise RunFolderError(f"--add-task {args.add_task}: the run in {out} has that task already")
            if is_finished(out) and args.episodes is None and args.timesteps is None:
                # A finished run has no budget left for the new task: it gets one task's share.
                config = with_a_tasks_share(config)
                budgets = ", ".join(f"{key} {getattr(config, key):,}" for key in BUDGETS if getattr(config, key) is not None)
                print(f"the run in {out} had finished: its budget grows by one task's share for {args.add_task} ({budgets})")
            config = validate(
                {**config.to_dict(), "added_envs": [*config.added_envs, args.add_task]}, f"--add-task {args.add_task}"
            )
    else:
        if args.add_task is not None:
            raise RunFolderError("--add-task grows a run: use it with --resume DIR")
        overrides = {}
        if args.seed is not None:
            overrides["seed"] = args.seed
        if args.episodes is not None:
            overrides["n_episodes"] = args.episodes
        if args.timesteps is not None:
            overrides["n_timesteps"] = args.timesteps
        method = args.method or DEFAULT_METHOD
        config = load_config(args.config or DEFAULT_CONFIG, method, overrides)
        out = Path(args.out) if args.out else Path("runs") / method / f"seed{config.seed}"
    args.run_dir = out  # for the message of a full disk (main)
    rows_before = metric_rows(out) if args.resume and is_finished(out) else None
    model, stopped_by = train(
        config,
        out,
        progress_bar=not args.no_progress,
        verbose=args.verbose,
        resume=bool(args.resume),
        overwrite=args.overwrite,
    )
    if stopped_by is not None:
        print(
            f"sb3-erp: stopped by {signal.Signals(stopped_by).name} after iteration {model.iteration}; "
            f"checkpoint saved, continue with: sb3-erp train --resume {out}",
            file=sys.stderr,
        )
        return 128 + stopped_by
    if rows_before is not None and model.iteration == rows_before:
        print(f"the run in {out} has already finished ({model.num_episodes} episodes, {model.iteration} iterations)")
        return 0
    print(f"trained for {model.num_episodes} episodes ({model.iteration} iterations); results in {out}")
    return 0


def _check_resume_flags(args: argparse.Namespace, out: Path, config: Any) -> None:
    """With ``--resume`` the run keeps its config: a flag that would change it is an error (one
    that agrees with it is accepted, so ``reproduce`` can state what it expects)."""
    if args.overwrite:
        raise RunFolderError("--resume continues a run and --overwrite replaces it: use one of them")
    if args.out is not None and Path(args.out).resolve() != out.resolve():
        raise RunFolderError(f"--resume {out} continues the run in that folder: --out {args.out} cannot move it")
    if args.seed is not None and args.seed != config.seed:
        raise RunFolderError(
            f"--seed {args.seed} with --resume: the run in {out} has seed {config.seed}, and a resumed run keeps it "
            "(start a new run with --out DIR)"
        )
    if args.method is not None or args.config is not None:
        expected = load_config(
            args.config or DEFAULT_CONFIG,
            args.method or DEFAULT_METHOD,
            {"seed": config.seed, "n_episodes": config.n_episodes, "n_timesteps": config.n_timesteps},
        )
        changed = [k for k, v in expected.to_dict().items() if config.to_dict()[k] != v]
        if changed:
            given = " ".join(
                f"--{name} {value}" for name, value in (("method", args.method), ("config", args.config)) if value
            )
            raise RunFolderError(
                f"{given} with --resume: the run in {out} differs in {', '.join(changed)}; "
                "a resumed run keeps its own config (start a new run with --out DIR)"
            )


def _reproduce(args: argparse.Namespace) -> int:
    from sb3_erp.experiments.reproduce import reproduce

    failed = reproduce(
        args.methods,
        range(args.seeds),
        out=Path(args.out),
        jobs=args.jobs,
        config=args.config,
        episodes=args.episodes,
        records=Path(args.records) if args.records else None,
        backend=args.backend,
        address=args.address,
        cpus_per_run=args.cpus_per_run,
    )
    return 1 if failed else 0


def _report(args: argparse.Namespace) -> int:
    from sb3_erp.experiments.report import READINGS, report

    readings = READINGS if args.reading == "all" else (args.reading,)
    out = report(
        args.dir,
        args.out,
        path_episodes=args.path_episodes,
        finished_only=args.finished_only,
        evaluate_policies=args.evaluate_policies,
        readings=readings,
        baseline=args.baseline,
        evaluate_final_episodes=args.evaluate_final,
        bootstrap_reps=args.bootstrap_reps,
    )
    stem = "table1" if readings[0] == READINGS[0] else f"table1_{readings[0]}"
    if (out / f"{stem}.md").is_file():
        print((out / f"{stem}.md").read_text())
    else:
        print("these runs have no reacher metrics (final distances): no Table I")
    print(f"report written to {out}")
    return 0


def _record(args: argparse.Namespace) -> int:
    from sb3_erp.experiments.video import record

    for path in record(
        args.run, args.task, args.model, args.episodes, args.format, args.out, args.seed, args.together, args.size
    ):
        print(f"wrote {path}")
    return 0


def _tune(args: argparse.Namespace) -> int:
    from sb3_erp.experiments.tune import tune

    out = Path(args.out) if args.out else Path("runs") / "tune" / (args.study_name or args.method)
    study = tune(
        args.method,
        args.config,
        args.trials,
        out,
        episodes=args.episodes,
        jobs=args.jobs,
        storage=args.storage,
        study_name=args.study_name,
        sampler=args.sampler,
        pruner=args.pruner,
        seed=args.seed,
        report_every=args.report_every,
    )
    states = [t.state.name for t in study.trials]
    print(
        f"tune: {len(states)} trials in study {study.study_name!r}: "
        + ", ".join(f"{states.count(s)} {s.lower()}" for s in sorted(set(states)))
    )
    if (out / "best.yml").is_file():
        print(f"best: {study.best_value:.4f} (trial {study.best_trial.number}); config entry in {out / 'best.yml'}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from sb3_erp.experiments.bench import main

    return main(
        args.method,
        args.iterations,
        naive=not args.no_naive,
        unfused=args.unfused,
        config=args.config,
        tasks=args.tasks,
        width=args.width,
        batched_evaluation=args.batched_evaluation,
        warmup=args.warmup,
        lateral_sources=args.lateral_sources,
        lateral_rank=args.lateral_rank,
        threads=args.threads,
    )


def _lifelong(args: argparse.Namespace) -> int:
    import torch as th
    from threadpoolctl import threadpool_limits

    from sb3_erp.experiments import lifelong

    th.set_num_threads(1)
    threadpool_limits(1)
    out = Path(args.out) if args.out else Path("runs") / "lifelong" / args.sequence
    if args.snapshot:
        for path in lifelong.snapshot(out):
            if args.commit:
                _git_commit(path, f"Lifelong snapshot: {path.parent.name}/{path.name}, to continue on another machine")
            print(f"snapshot {path}")
        return 0
    if not args.report_only:
        seeds = args.seed if args.seed else range(args.seeds)
        on_record = _git_commit if args.commit else None
        for path in lifelong.run(args.sequence, args.methods, seeds, out, args.stage_timesteps, on_record):
            print(f"recorded {path}")
    table = lifelong.report(out)
    (out / "lifelong.md").write_text(table)
    print(table, end="")
    return 0


def _git_commit(path: Path, message: str | None = None) -> None:
    import subprocess
    import time

    from sb3_erp.experiments.lifelong import snapshot_path

    # Git runs in the record's folder: the repository holding it, wherever the code runs from.
    names = [path.name]
    snapshot = snapshot_path(path)
    if path.suffix == ".json" and not snapshot.exists():
        tracked = subprocess.run(["git", "ls-files", "--", snapshot.name], cwd=path.parent, capture_output=True, text=True)
        names += [snapshot.name] if tracked.stdout.strip() else []  # the record replaces it
    add = ["git", "add", "-A", "--", *names]
    message = message or f"Lifelong record: {path.parent.name}/{path.name}"
    commit = ["git", "commit", "-q", "-m", message, "--", *names]
    for _ in range(10):  # another sweep may hold the index lock for a moment
        if all(subprocess.run(command, cwd=path.parent).returncode == 0 for command in (add, commit)):
            return
        time.sleep(5)
    print(f"could not commit {path}", file=sys.stderr)


def _bench_envs(args: argparse.Namespace) -> int:
    from sb3_erp.experiments.bench_envs import main

    tasks = args.tasks[0] if len(args.tasks) == 1 else args.tasks
    return main(tasks, n_envs=args.n_envs, steps=args.steps, rounds=args.rounds)


def _scaling(args: argparse.Namespace) -> int:
    from sb3_erp.experiments.scaling import sweep

    sweep(
        Path(args.out),
        iterations=args.iterations,
        warmup=args.warmup,
        tasks=args.tasks,
        widths=args.widths,
        methods=args.methods,
        document=Path(args.doc) if args.doc else None,
    )
    return 0


def _metaworld(args: argparse.Namespace) -> int:
    import torch as th
    from threadpoolctl import threadpool_limits

    from sb3_erp.experiments.metaworld_report import write_metaworld_report

    # One thread, as training: small networks, and evaluations share the machine with runs.
    th.set_num_threads(1)
    threadpool_limits(1)

    print(
        write_metaworld_report(
            args.dir,
            args.out,
            evaluate=not args.no_evaluate,
            episodes=args.episodes,
            bootstrap_reps=args.bootstrap_reps,
            pairs=None if args.pair is None else [tuple(p) for p in args.pair],
            published=args.published,
            actions=args.actions,
            goals=args.goals,
        ),
        end="",
    )
    return 0


def _add_train(commands: Any) -> None:
    train = commands.add_parser("train", help="train one method with one seed")
    train.add_argument("--method", default=None, help=f"top-level entry of the config (default: {DEFAULT_METHOD})")
    train.add_argument(
        "--config", default=None, help=f"rl-zoo3-style YAML hyperparameters (default: {DEFAULT_CONFIG.name}, shipped)"
    )
    train.add_argument("--seed", type=int, default=None, help="overrides the config's seed")
    train.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episode budget across tasks (overrides n_episodes); with --resume, extends the run to this budget",
    )
    train.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="step budget across tasks (overrides n_timesteps); with --resume, extends the run to this budget",
    )
    train.add_argument("--out", default=None, help="run folder (default: runs/<method>/seed<seed>); refused if it holds a run")
    train.add_argument(
        "--resume", metavar="DIR", default=None, help="continue the run in DIR from its last checkpoint, with its own config"
    )
    train.add_argument(
        "--add-task",
        metavar="ID",
        default=None,
        help="with --resume: add the task ID to the run (its module, a jumpstart, then the main loop), recorded in its "
        "config; a finished run's budgets grow by one task's share (budget / tasks) unless --episodes/--timesteps set them",
    )
    train.add_argument("--overwrite", action="store_true", help="replace the run found in the run folder")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("-v", "--verbose", type=int, default=0, help="1: print SB3's logs every iteration")
    train.set_defaults(func=_train)


def _add_reproduce(commands: Any) -> None:
    rep = commands.add_parser("reproduce", help="every method x seed as separate processes, resumable")
    rep.add_argument("--methods", nargs="+", default=["erp-bpnn", "random-bpnn", "random-mlp"])
    rep.add_argument("--seeds", type=int, default=5, help="seeds 0 .. N-1 (default 5)")
    rep.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2: one per core here)")
    rep.add_argument("--out", default="runs/protocol", help="root folder: <out>/<method>/seed<k>")
    rep.add_argument("--config", default=str(DEFAULT_CONFIG))
    rep.add_argument("--episodes", type=int, default=None, help="episode budget of new runs (default: the config's)")
    rep.add_argument(
        "--records", default=None, help="committed run records (<method>/seed<k>/STATUS): finished ones are skipped too"
    )
    rep.add_argument("--backend", default="local", choices=["local", "ray"], help="local processes, or a Ray task per run")
    rep.add_argument("--address", default=None, help="with --backend ray: the cluster's address (default: a local instance)")
    rep.add_argument("--cpus-per-run", type=float, default=1.0, help="with --backend ray: CPUs reserved per run (default 1)")
    rep.set_defaults(func=_reproduce)


def _add_report(commands: Any) -> None:
    rpt = commands.add_parser("report", help="Table I, IQM table and Figures 4-6 from a folder of runs")
    rpt.add_argument("dir", nargs="+", help="folder(s) with <method>/seed<k>/metrics.csv (or records' metrics.csv.gz)")
    rpt.add_argument("--out", default=None, help="default: <dir>/report")
    rpt.add_argument(
        "--path-episodes", type=int, default=80_000, help="Figure 5 draws the best policies at this episode count"
    )
    rpt.add_argument("--finished-only", action="store_true", help="leave out runs without a final model")
    rpt.add_argument(
        "--evaluate-policies",
        action="store_true",
        help="re-run the best policies at 100K episodes with sampled and mean actions (policy_eval.md)",
    )
    rpt.add_argument(
        "--reading",
        default="mean-of-task-bests",
        choices=["mean-of-task-bests", "best-task", "best-of-task-mean", "all"],
        help="how Table I aggregates the tasks (default: each task's best so far, mean over tasks)",
    )
    rpt.add_argument("--baseline", default=None, help="a method to compare every other with (improvement.md)")
    rpt.add_argument(
        "--evaluate-final",
        type=int,
        default=0,
        metavar="N",
        help="evaluate the final policies, N episodes a task (final_eval.md)",
    )
    _add_bootstrap_reps(rpt)
    rpt.set_defaults(func=_report)


def _add_bootstrap_reps(parser: Any) -> None:
    parser.add_argument(
        "--bootstrap-reps",
        type=int,
        default=BOOTSTRAP_REPS,
        metavar="N",
        help=f"bootstrap replications of every interval (default {BOOTSTRAP_REPS:,}; rliable's own is 50,000)",
    )


def _add_record(commands: Any) -> None:
    rec = commands.add_parser("record", help="videos of a run's saved policies, one file per task (offscreen MuJoCo)")
    rec.add_argument("run", help="a run folder")
    rec.add_argument("--task", default="all", help="a task name, or all (default)")
    rec.add_argument("--model", default="final", choices=["final", "best"], help="final_model.zip, or each task's best")
    rec.add_argument("--episodes", type=int, default=2, help="episodes per task (default 2)")
    rec.add_argument("--format", default="mp4", choices=["mp4", "gif"])
    rec.add_argument("--out", default=None, help="folder of the files (default: <run>/videos)")
    rec.add_argument("--seed", type=int, default=12345, help="seed of the envs (goals and starts)")
    rec.add_argument("--together", action="store_true", help="one file, the tasks side by side")
    rec.add_argument("--size", type=int, default=320, help="frame size of the reachers in pixels (default 320)")
    rec.set_defaults(func=_record)


def _add_tune(commands: Any) -> None:
    tn = commands.add_parser("tune", help="Optuna over MultiTaskPPO's hyperparameters (rl-zoo3's --optimize)")
    tn.add_argument("--method", default=DEFAULT_METHOD)
    tn.add_argument("--config", default=str(DEFAULT_CONFIG))
    tn.add_argument("--trials", type=int, default=20, help="trials this call runs, shared by --jobs processes")
    tn.add_argument("--episodes", type=int, default=None, help="each trial's episode budget (default: the config's)")
    tn.add_argument("--jobs", type=int, default=1, help="processes running trials at once")
    tn.add_argument("--storage", default=None, help="Optuna storage URL or journal file (default: <out>/study.journal)")
    tn.add_argument("--study-name", default=None, help="default: the method")
    tn.add_argument("--sampler", default="tpe", choices=["tpe", "random"])
    tn.add_argument("--pruner", default="median", choices=["median", "none"])
    tn.add_argument("--seed", type=int, default=0)
    tn.add_argument("--report-every", type=int, default=20, help="iterations between intermediate values")
    tn.add_argument("--out", default=None, help="the study's folder (default: runs/tune/<study name>)")
    tn.set_defaults(func=_tune)


def _add_bench(commands: Any) -> None:
    bn = commands.add_parser("bench", help="seconds per iteration against the naive stock-SB3 loop (JSON last line)")
    bn.add_argument("--method", default="erp-bpnn")
    bn.add_argument("--config", default=str(DEFAULT_CONFIG), help="any shipped task set (default: the paper's reachers)")
    bn.add_argument("--iterations", type=int, default=50)
    bn.add_argument("--warmup", type=int, default=3, help="untimed iterations of each side first (default 3)")
    bn.add_argument("--tasks", type=int, default=None, help="that many tasks, the reacher arms cycled 2/3/4-DoF")
    bn.add_argument("--width", type=int, default=None, help="modules of WIDTH x 2 tanh units")
    bn.add_argument("--no-naive", action="store_true", help="skip the naive loop")
    bn.add_argument("--lateral-sources", type=int, default=None, help="BPNN with subset laterals: each module reads K modules")
    bn.add_argument("--lateral-rank", type=int, default=None, help="BPNN with low-rank laterals of rank R")
    bn.add_argument("--threads", type=int, default=1, help="torch's and numpy's threads (a run's `threads`; default 1)")
    bn.add_argument(
        "--batched-evaluation", action="store_true", help="our side with batched_evaluation on (the other tasks side by side)"
    )
    bn.add_argument(
        "--unfused", action="store_true", help="also time our code with SB3's own rollouts and updates (fused=False)"
    )
    bn.set_defaults(func=_bench)


def _add_bench_envs(commands: Any) -> None:
    be = commands.add_parser(
        "bench-envs", help="Meta-World steps per second: MetaWorldVecEnv against metaworld's own envs, and the physics floor"
    )
    be.add_argument("tasks", nargs="*", default=["MT10"], help="a benchmark (default MT10) or task names")
    be.add_argument("--n-envs", type=int, default=8, help="copies per task (default 8)")
    be.add_argument("--steps", type=int, default=1000, help="steps of every copy per timed round (default 1000)")
    be.add_argument("--rounds", type=int, default=5, help="alternating timed rounds of each side (default 5)")
    be.set_defaults(func=_bench_envs)


def _add_lifelong(commands: Any) -> None:
    from sb3_erp.experiments.lifelong import METHODS, SEQUENCES

    ll = commands.add_parser("lifelong", help="tasks one after another: Continual World's metrics per method (resumable)")
    ll.add_argument("sequence", choices=sorted(SEQUENCES), help="the task sequence")
    ll.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ll.add_argument("--seeds", type=int, default=5, help="seeds 0 .. N-1 (default 5)")
    ll.add_argument("--seed", type=int, action="append", default=None, help="this seed only (repeatable; instead of --seeds)")
    ll.add_argument("--commit", action="store_true", help="git-commit each record when written")
    ll.add_argument("--out", default=None, help="records' folder (default runs/lifelong/SEQUENCE): <method>/seed<k>.json")
    ll.add_argument("--stage-timesteps", type=int, default=None, help="steps per task (default: the sequence's)")
    ll.add_argument("--report-only", action="store_true", help="only the table of the records in --out")
    ll.add_argument(
        "--snapshot",
        action="store_true",
        help="pack each run in progress under --out into <method>/seed<k>.partial.tar.gz (committed with "
        "--commit) and stop: a run on another machine continues from it; pause the sweep first",
    )
    ll.set_defaults(func=_lifelong)


def _add_metaworld(commands: Any) -> None:
    mw = commands.add_parser("metaworld", help="Meta-World's 50-episode evaluation of finished runs, tables and curves")
    mw.add_argument("dir", help="folder with <method>/seed<k>/ runs (or records with metaworld_eval.json)")
    mw.add_argument("--out", default=None, help="where metaworld.md and its figure go (default: DIR)")
    mw.add_argument(
        "--episodes",
        type=int,
        default=50,
        help="evaluation episodes per task (default 50, Meta-World's; any count: 10 copies step together, or the "
        "largest number of copies that divides it)",
    )
    mw.add_argument("--no-evaluate", action="store_true", help="only read the runs' metaworld_eval.json")
    mw.add_argument(
        "--pair",
        nargs=2,
        action="append",
        metavar=("ROW", "COLUMN"),
        help="two methods to compare, paired by seed (repeat for more: one family of planned comparisons, Holm's "
        "correction over it); default: the 4-task study's questions",
    )
    mw.add_argument(
        "--actions",
        choices=["mean", "sampled"],
        default="mean",
        help="the evaluation's actions: mean (Meta-World's protocol, metaworld.md) or sampled from the policy as in "
        "training (each run's metaworld_eval_sampled.json, metaworld_sampled.md): how much success the noise carries",
    )
    mw.add_argument(
        "--goals",
        choices=["random", "each"],
        default="random",
        help="the episodes' goal variations: random, drawn at each reset (Meta-World's protocol), or each in turn "
        "(--episodes 50: one episode per goal, TOPPO's protocol; at most or a multiple of 50; each run's "
        "metaworld_eval_each_goal.json, metaworld_each_goal.md)",
    )
    mw.add_argument(
        "--published",
        default=None,
        metavar="FILE",
        help="a YAML of published figures (mean, std, seeds; the protocol's differences) to set beside each "
        "method's mean: 95%% intervals, Welch's test, inside the published spread or not "
        "(docs/results/metaworld_mt10/published.yml)",
    )
    _add_bootstrap_reps(mw)
    mw.set_defaults(func=_metaworld)


def _add_scaling(commands: Any) -> None:
    sc = commands.add_parser("scaling", help="bench over tasks x widths x methods: a table and a plot (resumable)")
    sc.add_argument("--out", default="docs/results/scaling", help="folder of scaling.jsonl/.md/.png")
    sc.add_argument("--tasks", type=int, nargs="+", default=[3, 10, 30, 50])
    sc.add_argument("--widths", type=int, nargs="+", default=[2, 64, 256])
    sc.add_argument("--methods", nargs="+", default=["erp-bpnn", "random-mlp", "mtppo"])
    sc.add_argument("--iterations", type=int, default=2, help="timed iterations per cell (default 2)")
    sc.add_argument("--warmup", type=int, default=1, help="untimed iterations per cell first (default 1)")
    sc.add_argument("--doc", default="docs/PERFORMANCE.md", help="Markdown file with scaling markers ('' for none)")
    sc.set_defaults(func=_scaling)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-erp", description="ERP-BPNN multi-task reinforcement learning on SB3")
    commands = parser.add_subparsers(dest="command", required=True)
    commands_in_order = (_add_train, _add_reproduce, _add_report, _add_record, _add_tune, _add_bench, _add_bench_envs)
    for add in (*commands_in_order, _add_lifelong, _add_metaworld, _add_scaling):
        add(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"sb3-erp: config error: {exc}", file=sys.stderr)
        return 2
    except (CheckpointError, RunFolderError, MissingExtraError, ReportError) as exc:
        print(f"sb3-erp: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        message = missing_harness_module(exc, args.command)
        if message is None:
            raise
        print(message, file=sys.stderr)
        return 2
    except OSError as exc:
        if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        # Whatever was being written, the last checkpoint is whole (checkpoints are replaced atomically).
        run = getattr(args, "run_dir", None)
        if run is None:
            then = ""
        elif has_checkpoint(run):
            then = f"; free some space, then continue with: sb3-erp train --resume {run}"
        else:  # not even the first checkpoint was written: nothing to resume
            then = f"; no checkpoint was written, so free some space and start the run again with --overwrite ({run})"
        print(f"sb3-erp: {exc.strerror or exc}{then}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
