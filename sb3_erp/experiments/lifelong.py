"""``sb3-erp lifelong``: tasks that arrive one after another, scored with Continual World's metrics.

A *sequence* is a list of tasks and a budget per task (a *stage*); each method meets the tasks
in order, one stage each, and after every stage every task is evaluated (its success rate over
deterministic episodes: Meta-World's ``is_success``, or for the reachers a final fingertip
distance of at most :data:`REACHER_SUCCESS_DISTANCE`). Methods:

- ``progressive``: a BPNN that grows by each new task (``add_task(alone=True)``: the new module
  with laterals from the old ones, the old ones frozen): forgetting is zero by construction;
- ``joint``: the same network with every task from the start (random task choice), the budget of
  all stages, evaluated at the same step counts: the multi-task reference; its main loop
  evaluates the other tasks only once, so that its budget trains as the other methods' does;
- ``scratch``: each task alone from scratch for one stage: the reference forward transfer is
  measured against;
- ``finetune``: one network (one module of the largest action space) trained on each task in
  turn: the forgetting baseline.

Continual World's metrics (Wolczyk et al. 2021; ``continualworld/results_processing/tables.py``)
from the success matrix ``p[stage, task]`` and the success curve of each task during its own
stage: average performance at the end ``mean_j p[last, j]``; forgetting
``mean_j (p[j, j] - p[last, j])`` over every task (the last one's term is 0); forward transfer
``mean_j (AUC_j - AUC_j^scratch) / (1 - AUC_j^scratch)`` with each AUC (the mean of the curve)
averaged over seeds first; 90% bootstrap intervals over seeds. Beside them, the AUC gain
``AUC_j - AUC_j^scratch`` of each seed against the same seed's scratch run: where scratch learns
a task at once, ``1 - AUC^scratch`` is a few hundredths and one curve point decides the
normalised value (undefined at ``AUC^scratch = 1``); the plain difference is in [-1, 1].
"""

from __future__ import annotations

import json
import tarfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

#: A reacher episode succeeds when its final fingertip-target distance is at most this (m), by default.
REACHER_SUCCESS_DISTANCE = 0.02


@dataclass(frozen=True)
class TaskSequence:
    """A task sequence: its tasks, the config entry its hyperparameters come from (with
    ``overrides``), the steps per task, and how it is evaluated: ``eval_episodes`` per task after
    every stage, ``curve_points`` evaluations of ``curve_episodes`` during a task's stage."""

    tasks: tuple[str, ...]
    config: str
    method: str
    stage_timesteps: int
    eval_episodes: int = 50
    curve_points: int = 10
    curve_episodes: int = 10
    success_distance: float = REACHER_SUCCESS_DISTANCE
    overrides: dict[str, Any] = field(default_factory=dict)


SEQUENCES = {
    "reachers": TaskSequence(
        ("sb3_erp/Reacher2DoF-v0", "sb3_erp/Reacher3DoF-v0", "sb3_erp/Reacher4DoF-v0"),
        "hyperparams/reacher.yml",
        "random-bpnn",
        stage_timesteps=500_000,
        # SB3's default module size: the paper's 2-unit modules reach 2 cm in ~0% of episodes
        # after 500K steps of one arm, 64 x 64 modules in 56% (2-DoF) and 24% (4-DoF, 300K).
        overrides={"policy_kwargs": "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"},
    ),
    "metaworld": TaskSequence(
        (
            "Meta-World/reach-v3",
            "Meta-World/drawer-close-v3",
            "Meta-World/button-press-topdown-v3",
            "Meta-World/window-open-v3",
        ),
        "hyperparams/metaworld.yml",
        "random-bpnn",
        stage_timesteps=500_000,
    ),
}
METHODS = ("progressive", "joint", "scratch", "finetune")


class VecPadActions(VecEnvWrapper):
    """Actions of ``size`` values of which the env uses its own first ones (one network for arms
    with different numbers of joints: the fine-tuning baseline).

    :param venv: an env with flat Box actions of at most ``size`` values in [-1, 1].
    :param size: the shared action size.
    """

    def __init__(self, venv: VecEnv, size: int) -> None:
        self.own = int(venv.action_space.shape[0])  # type: ignore[index]
        super().__init__(venv, action_space=spaces.Box(-1.0, 1.0, (size,), dtype=np.float32))

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(np.asarray(actions)[:, : self.own])

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> Any:
        return self.venv.step_wait()


def _env(task: str, n_envs: int, seed: int, pad_actions: int | None = None) -> VecEnv:
    from sb3_erp.envs import make_reacher_tasks, make_task_vec_env
    from sb3_erp.experiments.run import _REACHER_IDS

    env = (
        make_reacher_tasks(n_envs=n_envs, seed=seed, dofs=[_REACHER_IDS[task]])[0]
        if task in _REACHER_IDS
        else make_task_vec_env(task, n_envs, seed=seed)
    )
    return env if pad_actions is None else VecPadActions(env, pad_actions)


def success_rate(
    model: Any, task: int, env: VecEnv, episodes: int, success_distance: float = REACHER_SUCCESS_DISTANCE
) -> float:
    """Success over ``episodes`` deterministic episodes of ``model``'s ``task`` on ``env``: the
    env's ``is_success``, or else a final ``distance`` of at most ``success_distance``.

    :param model: a :class:`~sb3_erp.mt_ppo.MultiTaskPPO`.
    :param task: the task's index in ``model``.
    :param env: the evaluation env.
    :param episodes: episodes in all (spread over the env's copies).
    :param success_distance: for an env without ``is_success`` (the reachers), in metres.
    """
    obs = env.reset()
    per_env = -(-episodes // env.num_envs)
    outcomes: list[list[float]] = [[] for _ in range(env.num_envs)]
    while min(len(o) for o in outcomes) < per_env:
        actions, _ = model.predict(obs, task=task, deterministic=True)
        obs, _, dones, infos = env.step(actions)
        for i in np.flatnonzero(dones):
            info = infos[i]
            if "is_success" in info:
                outcomes[i].append(float(info["is_success"]))
            else:
                outcomes[i].append(float(info["distance"] <= success_distance))
    return float(np.mean([o for env_outcomes in outcomes for o in env_outcomes[:per_env]]))


# --- running a sequence -------------------------------------------------------------------------


def _learn_to(model: Any, timesteps: int) -> None:
    """Train ``model`` (random task choice among its tasks) until it has taken ``timesteps`` steps."""
    import warnings

    from sb3_erp.mt_ppo.task_selection import RandomTaskCallback

    with warnings.catch_warnings():
        # A stage is trained in curve-point chunks on purpose: a jumpstart spanning chunks continues.
        warnings.filterwarnings("ignore", message=r"learn\(\) has a budget of .* the rest of the jumpstart")
        model.learn(timesteps - model.num_timesteps, callback=RandomTaskCallback(), reset_num_timesteps=False)


class _Progress:
    """Where a method x seed run stands, kept in ``folder`` after every curve point: the success
    matrix, the finished curves, the current stage's curve so far, the stage's starting step and
    the model's checkpoint then. A killed run continues from it (exactly: the checkpoint restores
    the model, its envs and generators; evaluations use fresh envs of fixed seeds)."""

    def __init__(self, folder: Path | None, n: int) -> None:
        self.folder = folder
        self.stage, self.start = 0, 0
        self.success = np.full((n, n), np.nan)
        self.curves: list[list[float]] = []
        self.curve: list[float] = []
        self.checkpoint: str | None = None
        if folder is not None and (folder / "progress.json").is_file():
            saved = json.loads((folder / "progress.json").read_text())
            self.stage, self.start, self.curves, self.curve = saved["stage"], saved["start"], saved["curves"], saved["curve"]
            self.success = np.array(saved["success"], dtype=float)
            self.checkpoint = saved["checkpoint"]

    def save(self, model: Any) -> None:
        if self.folder is None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        previous = self.checkpoint
        self.checkpoint = f"model-{self.stage}-{len(self.curve)}.ckpt"
        model.save_checkpoint(self.folder / self.checkpoint)
        state = {
            "stage": self.stage,
            "start": self.start,
            "success": self.success.tolist(),
            "curves": self.curves,
            "curve": self.curve,
            "checkpoint": self.checkpoint,
        }
        tmp = self.folder / "progress.tmp"
        tmp.write_text(json.dumps(state))
        tmp.replace(self.folder / "progress.json")
        if previous is not None and previous != self.checkpoint:
            (self.folder / previous).unlink(missing_ok=True)


class _MethodRun:
    """One method's models on one sequence and seed: which tasks each stage's model holds, how a
    stage's model comes from the last one's, which tasks are scored after a stage."""

    def __init__(self, seq: TaskSequence, method: str, seed: int) -> None:
        from sb3_erp.experiments.config import load_config
        from sb3_erp.experiments.run import model_kwargs

        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        self.seq, self.method, self.seed = seq, method, seed
        self.overrides = {**seq.overrides, "seed": seed}
        if method == "joint":
            # Under random choice the main loop's evaluation of the other tasks informs nothing
            # and, counted in the budget, would leave joint a third of the others' training (three
            # tasks): it evaluates once, at its first main-loop iteration, so its budget trains.
            base = load_config(seq.config, seq.method, self.overrides)
            rollout = base.n_envs * base.n_steps
            self.overrides["eval_every"] = len(seq.tasks) * seq.stage_timesteps // rollout + 1
        self.config = load_config(seq.config, seq.method, self.overrides)
        self.kwargs = model_kwargs(self.config)
        self.n = len(seq.tasks)
        self.pad = None
        if method == "finetune":
            sizes = {int(_env(t, 1, 0).action_space.shape[0]) for t in seq.tasks}
            self.pad = max(sizes) if len(sizes) > 1 else None

    def env(self, k: int, n_envs: int | None = None, evaluation: bool = False) -> VecEnv:
        seed = (10**6 if evaluation else self.seed) + 10_000 * k
        return _env(self.seq.tasks[k], n_envs or self.config.n_envs, seed, self.pad)

    def success(self, model: Any, k: int, episodes: int) -> float:
        index = 0 if self.method in ("scratch", "finetune") else k
        return success_rate(model, index, self.env(k, 10, evaluation=True), episodes, self.seq.success_distance)

    def envs_at(self, s: int) -> list[VecEnv]:
        """The model's tasks during stage ``s``."""
        if self.method == "joint":
            return [self.env(k) for k in range(self.n)]
        if self.method == "progressive":
            return [self.env(k) for k in range(s + 1)]
        return [self.env(s)]

    def scored(self, s: int) -> list[int]:
        """The tasks evaluated after stage ``s``."""
        return [s] if self.method == "scratch" else list(range(self.n if self.method == "joint" else s + 1))

    def stage_model(self, s: int, previous: Any) -> Any:
        """The model stage ``s`` starts with, from the one stage ``s - 1`` ended with."""
        from sb3_erp.mt_ppo import MultiTaskPPO, MultiTaskPPOBase

        if self.method == "scratch" or previous is None:
            policy = "IndependentMlpPolicy" if self.method == "finetune" else self.config.policy
            return MultiTaskPPO(policy, self.envs_at(s), **self.kwargs)
        if self.method == "progressive":
            previous.add_task(self.env(s), alone=True)
        elif self.method == "finetune":
            import tempfile

            with tempfile.TemporaryDirectory() as tmp:
                previous.save(Path(tmp) / "model.zip")
                return MultiTaskPPOBase.load(Path(tmp) / "model.zip", envs=[self.env(s)])
        return previous


def run_sequence(
    name: str, method: str, seed: int, sequence: TaskSequence | None = None, work_dir: str | Path | None = None
) -> dict[str, Any]:
    """One method on one sequence with one seed: the success matrix, the curves, the budget.

    :param name: the sequence (a key of :data:`SEQUENCES`, unless ``sequence`` is given).
    :param method: one of :data:`METHODS`.
    :param seed: the run's seed.
    :param sequence: the sequence itself (default ``SEQUENCES[name]``).
    :param work_dir: a folder for the run's progress (a checkpoint and the results so far,
        after every curve point); a run started again with the same folder continues from it.
        ``None``: nothing kept, a killed run starts over.
    """
    from sb3_erp.mt_ppo import MultiTaskPPOBase

    seq = sequence or SEQUENCES[name]
    run = _MethodRun(seq, method, seed)
    progress = _Progress(Path(work_dir) if work_dir is not None else None, run.n)
    model = None
    if progress.folder is not None and progress.checkpoint is not None:
        # Mid-stage, the checkpoint is of this stage's model; at a stage's start, of the last one's.
        at = progress.stage if progress.curve else progress.stage - 1
        model = MultiTaskPPOBase.load_checkpoint(progress.folder / progress.checkpoint, run.envs_at(at))
    for s in range(progress.stage, run.n):
        if not progress.curve:
            model = run.stage_model(s, model)
            progress.start = model.num_timesteps
        marks = [progress.start + (i + 1) * seq.stage_timesteps // seq.curve_points for i in range(seq.curve_points)]
        for mark in marks[len(progress.curve) :]:
            _learn_to(model, mark)
            progress.curve.append(run.success(model, s, seq.curve_episodes))
            if len(progress.curve) < len(marks):
                progress.save(model)
        for k in run.scored(s):
            progress.success[s, k] = run.success(model, k, seq.eval_episodes)
        progress.curves.append(progress.curve)
        progress.stage, progress.curve = s + 1, []
        progress.save(model)
    return {
        "sequence": name,
        "method": method,
        "seed": seed,
        "tasks": list(seq.tasks),
        "stage_timesteps": seq.stage_timesteps,
        "eval_episodes": seq.eval_episodes,
        "success_distance": seq.success_distance,
        "overrides": {k: v for k, v in run.overrides.items() if k != "seed"},
        "success": progress.success.tolist(),
        "curves": progress.curves,
    }


def snapshot_path(record: Path) -> Path:
    """Where the snapshot of the run in progress for ``record`` (``<method>/seed<k>.json``) goes."""
    return record.with_suffix(".partial.tar.gz")


def snapshot(out: str | Path) -> list[Path]:
    """Pack every run in progress under ``out`` (its ``progress.json``, ``run_info.json`` and the
    checkpoint it names) into ``<method>/seed<k>.partial.tar.gz``, a file small enough to commit:
    :func:`run` on another machine, with no local ``.partial/`` folder for that run, continues
    from it, and removes it
    once the record is written. The running sweep must be paused (or stopped) while it packs, so
    that the two files agree.

    :param out: the records' folder.
    :return: the snapshots written.
    """
    written = []
    for progress in sorted(Path(out).glob("*/seed*.partial/progress.json")):
        work = progress.parent
        checkpoint = json.loads(progress.read_text())["checkpoint"]
        target = snapshot_path(work.with_suffix(".json"))
        tmp = target.with_suffix(".tmp")
        with tarfile.open(tmp, "w:gz") as tar:
            for member in ["progress.json", "run_info.json"] + ([checkpoint] if checkpoint else []):
                if (work / member).is_file():
                    tar.add(work / member, arcname=member)
        tmp.replace(target)
        written.append(target)
    return written


def run(
    name: str,
    methods: Sequence[str],
    seeds: Sequence[int],
    out: str | Path,
    stage_timesteps: int | None = None,
    on_record: Callable[[Path], Any] | None = None,
) -> list[Path]:
    """Every method x seed of sequence ``name`` not recorded yet under ``out``, one JSON record each
    (``<out>/<method>/seed<k>.json``, with the commit and versions), seed by seed. A run in
    progress keeps its checkpoint and results so far in ``<out>/<method>/seed<k>.partial/``; run
    again, it continues from there (or, with no such folder, from a :func:`snapshot` of it).

    :param name: a key of :data:`SEQUENCES`.
    :param methods: methods to run.
    :param seeds: seeds.
    :param out: the records' folder.
    :param stage_timesteps: budget per task (default the sequence's).
    :param on_record: called with each record's path once it is written (e.g. to commit it).
    """
    import dataclasses
    import shutil

    from sb3_erp.experiments.run import save_run_info

    seq = SEQUENCES[name] if stage_timesteps is None else dataclasses.replace(SEQUENCES[name], stage_timesteps=stage_timesteps)
    written = []
    for seed in seeds:  # seed by seed, so that an unfinished sweep leaves whole seeds of methods
        for method in methods:
            path = Path(out) / method / f"seed{seed}.json"
            if path.is_file():
                continue
            path.parent.mkdir(parents=True, exist_ok=True)
            work = path.with_suffix(".partial")
            snapshot = snapshot_path(path)
            if not work.exists() and snapshot.is_file():
                with tarfile.open(snapshot) as tar:
                    # The "data" filter (Python 3.10.12+) refuses links and paths out of the folder.
                    kwargs = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}
                    tar.extractall(work, **kwargs)
            started = work / "run_info.json"  # kept in the folder (and its snapshot) from the start
            if not started.is_file():
                work.mkdir(parents=True, exist_ok=True)
                save_run_info(started)
            record = run_sequence(name, method, seed, seq, work_dir=work)
            finished = path.with_suffix(".info.json")
            save_run_info(finished)
            record["run_info"] = json.loads(started.read_text())
            # The machine and code that finished it, and when (a run may continue elsewhere).
            record["finished"] = json.loads(finished.read_text())
            finished.unlink()
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(record, indent=1))
            tmp.replace(path)
            shutil.rmtree(work, ignore_errors=True)
            snapshot.unlink(missing_ok=True)
            written.append(path)
            if on_record is not None:
                on_record(path)
    return written


#: Continual World's intervals: 90% bootstrap intervals over seeds.
INTERVAL = 90
BOOTSTRAP = 2000


def forgetting_cw(performance: np.ndarray) -> float:
    """Continual World's forgetting: ``mean_j (p[j, j] - p[last, j])`` over every task ``j``, the
    last included (its term is 0), as ``continualworld/results_processing/tables.py`` averages it."""
    p = np.asarray(performance, dtype=float)
    last = p.shape[0] - 1
    return float(np.mean([p[j, j] - p[last, j] for j in range(p.shape[1])]))


def forward_transfer_cw(curves: np.ndarray, reference: np.ndarray) -> tuple[float, list[float]]:
    """Continual World's forward transfer: per task ``(AUC - AUC_ref) / (1 - AUC_ref)`` of the
    seed-averaged AUCs (a curve's mean), then the mean over tasks (those where ``AUC_ref`` is 1,
    undefined, left out); and the per-task values.

    :param curves: ``(seeds, tasks)`` AUCs of the method.
    :param reference: ``(seeds, tasks)`` AUCs of the from-scratch reference.
    """
    auc, ref = np.mean(curves, axis=0), np.mean(reference, axis=0)
    per_task = [float((a - r) / (1.0 - r)) if r < 1.0 else float("nan") for a, r in zip(auc, ref)]
    defined = [v for v in per_task if not np.isnan(v)]
    return (float(np.mean(defined)) if defined else float("nan")), per_task


def _bootstrap(values: Callable[[np.ndarray], float], n: int, rng: np.random.Generator) -> tuple[float, float]:
    """The ``INTERVAL``% percentile interval of ``values(seed indices)`` over resampled seeds."""
    draws = [values(rng.integers(0, n, n)) for _ in range(BOOTSTRAP)]
    draws = [d for d in draws if not np.isnan(d)]
    low, high = np.percentile(draws, [(100 - INTERVAL) / 2, 100 - (100 - INTERVAL) / 2])
    return float(low), float(high)


def _aucs(records: Sequence[dict[str, Any]]) -> np.ndarray:
    """``(seeds, tasks)``: each record's per-task AUC (the mean of its task's success curve)."""
    return np.array([[float(np.mean(curve)) for curve in r["curves"]] for r in records], dtype=float)


def _per_task_tables(per_task: dict[str, dict[str, list[float]]], tasks: Sequence[str] | None) -> list[str]:
    """Lines of one table per metric (``per_task[metric][method]``: one value per task)."""
    lines: list[str] = []
    titles = {
        "forward_transfer": "Forward transfer per task (Continual World's: seed-averaged AUCs; n/a where scratch's AUC is 1):",
        "auc_gain": "AUC gain over scratch per task (mean over the seed pairs):",
    }
    for key, title in titles.items():
        if not per_task[key]:
            continue
        names = tasks or [f"task {k}" for k in range(len(next(iter(per_task[key].values()))))]
        lines += ["", title, ""]
        lines.append("| method | " + " | ".join(t.split("/")[-1] for t in names) + " |")
        lines.append("|---|" + "---|" * len(names))
        for method, values in per_task[key].items():
            lines.append(f"| {method} | " + " | ".join("n/a" if np.isnan(v) else f"{v:.2f}" for v in values) + " |")
    return lines


def report(root: str | Path) -> str:
    """The table of every sequence's records under ``root``, with Continual World's metrics by
    its definitions (``continualworld/results_processing/tables.py``): per method, average
    performance (mean ± sample std over seeds), forgetting averaged over all tasks and forward
    transfer of the seed-averaged AUCs against ``scratch``'s, each with its 90% bootstrap
    interval over seeds (Continual World's); beside them the AUC gain over the same seed's
    scratch run (the plain difference, not normalised), with the exact sign-flip test of a zero
    mean; then both task by task. For ``scratch`` itself, average performance is each task's
    success at the end of its own stage.

    :param root: the folder of ``<method>/seed<k>.json`` records.
    """
    from sb3_erp.experiments.report import ReportError
    from sb3_erp.experiments.stats import paired_permutation_test, sample_std

    def spread(values: Sequence[float]) -> str:
        return f"{np.mean(values):.2f} ± {sample_std(values):.2f}" if len(values) > 1 else f"{values[0]:.2f}"

    paths = sorted(Path(root).glob("*/seed*.json"))
    if not paths:
        raise ReportError(f"no lifelong records (<method>/seed<k>.json) under {root}")
    records = [json.loads(p.read_text()) for p in paths]
    scratch = sorted((r for r in records if r["method"] == "scratch"), key=lambda r: r["seed"])
    reference = _aucs(scratch) if scratch else None
    lines = [
        f"Continual World's metrics: forgetting over all tasks, forward transfer of seed-averaged AUCs against scratch's; "
        f"[{INTERVAL}% bootstrap interval over seeds]. AUC gain: each seed's AUC minus the same seed's scratch AUC, "
        "mean over tasks, with the exact sign-flip test of a zero mean.",
        "",
        f"| method | seeds | average performance | forgetting [{INTERVAL}% CI] | forward transfer [{INTERVAL}% CI] "
        f"| AUC gain over scratch [{INTERVAL}% CI] (seed pairs) | sign-flip p |",
        "|---|---|---|---|---|---|---|",
    ]
    per_task: dict[str, dict[str, list[float]]] = {"forward_transfer": {}, "auc_gain": {}}
    rng = np.random.default_rng(0)
    for method in METHODS:
        mine = sorted((r for r in records if r["method"] == method), key=lambda r: r["seed"])
        if not mine:
            continue
        p = [np.asarray(r["success"], dtype=float) for r in mine]
        avg = [float(np.mean(np.diag(x))) if method == "scratch" else float(x[-1].mean()) for x in p]
        if method == "scratch" or reference is None:
            lines.append(f"| {method} | {len(mine)} | {spread(avg)} | n/a | n/a | n/a | n/a |")
            continue
        forgetting = np.array([forgetting_cw(x) for x in p])
        f_low, f_high = _bootstrap(lambda i, f=forgetting: float(f[i].mean()), len(forgetting), rng)
        aucs = _aucs(mine)
        transfer, transfer_per_task = forward_transfer_cw(aucs, reference)
        t_low, t_high = _bootstrap(
            lambda i, a=aucs, ref=reference: forward_transfer_cw(a[i], ref[rng.integers(0, len(ref), len(ref))])[0],
            len(aucs),
            rng,
        )
        by_seed = {r["seed"]: a for r, a in zip(scratch, reference)}
        pairs = [(a, by_seed[r["seed"]]) for r, a in zip(mine, aucs) if r["seed"] in by_seed]
        gains = np.array([np.mean(a - b) for a, b in pairs])
        g_low, g_high = _bootstrap(lambda i, g=gains: float(g[i].mean()), len(gains), rng)
        p_value = paired_permutation_test(list(gains), [0.0] * len(gains))
        lines.append(
            f"| {method} | {len(mine)} | {spread(avg)} | {forgetting.mean():.2f} [{f_low:.2f}, {f_high:.2f}] "
            f"| {transfer:.2f} [{t_low:.2f}, {t_high:.2f}] | {gains.mean():.2f} [{g_low:.2f}, {g_high:.2f}] ({len(gains)}) "
            f"| {p_value:.3f} |"
        )
        per_task["forward_transfer"][method] = transfer_per_task
        per_task["auc_gain"][method] = [float(v) for v in np.mean([a - b for a, b in pairs], axis=0)]
    lines += _per_task_tables(per_task, records[0].get("tasks"))
    return "\n".join(lines) + "\n"
