"""``sb3-erp lifelong``: tasks that arrive one after another, scored with Continual World's metrics.

A *sequence* is a list of tasks and a budget per task (a *stage*); each method meets the tasks
in order, one stage each, and after every stage every task is evaluated (its success rate over
deterministic episodes: Meta-World's ``is_success``, or for the reachers a final fingertip
distance of at most :data:`REACHER_SUCCESS_DISTANCE`). Methods:

- ``progressive``: a BPNN that grows by each new task (``add_task(alone=True)``: the new module
  with laterals from the old ones, the old ones frozen): forgetting is zero by construction;
- ``joint``: the same network with every task from the start (random task choice), the budget of
  all stages, evaluated at the same step counts: the multi-task reference;
- ``scratch``: each task alone from scratch for one stage: the reference forward transfer is
  measured against;
- ``finetune``: one network (one module of the largest action space) trained on each task in
  turn: the forgetting baseline.

Continual World's metrics (Wolczyk et al. 2021) from the success matrix ``p[stage, task]`` and
the success curve of each task during its own stage: average performance at the end
``mean_j p[last, j]``; forgetting ``mean_{j < last} (p[j, j] - p[last, j])``; forward transfer
``(AUC_j - AUC_j^scratch) / (1 - AUC_j^scratch)``, AUC the mean of the curve.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

#: A reacher episode succeeds when its final fingertip-target distance is at most this (m).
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
    overrides: dict[str, Any] = field(default_factory=dict)


SEQUENCES = {
    "reachers": TaskSequence(
        ("sb3_erp/Reacher2DoF-v0", "sb3_erp/Reacher3DoF-v0", "sb3_erp/Reacher4DoF-v0"),
        "hyperparams/reacher.yml",
        "random-bpnn",
        stage_timesteps=1_000_000,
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


def success_rate(model: Any, task: int, env: VecEnv, episodes: int) -> float:
    """Success over ``episodes`` deterministic episodes of ``model``'s ``task`` on ``env``."""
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
                outcomes[i].append(float(info["distance"] <= REACHER_SUCCESS_DISTANCE))
    return float(np.mean([o for env_outcomes in outcomes for o in env_outcomes[:per_env]]))


def continual_metrics(
    performance: np.ndarray, curves: Sequence[Sequence[float]], scratch_curves: Sequence[Sequence[float]]
) -> dict[str, Any]:
    """Continual World's metrics.

    :param performance: ``p[stage, task]``, success of every task after every stage.
    :param curves: each task's success curve during its own stage.
    :param scratch_curves: the same for the from-scratch reference.
    """
    p = np.asarray(performance, dtype=float)
    last = p.shape[0] - 1
    forgetting = [float(p[j, j] - p[last, j]) for j in range(last)]
    transfer = []
    for curve, reference in zip(curves, scratch_curves):
        auc, ref = float(np.mean(curve)), float(np.mean(reference))
        transfer.append((auc - ref) / (1.0 - ref) if ref < 1.0 else float("nan"))
    return {
        "average_performance": float(p[last].mean()),
        "forgetting": float(np.mean(forgetting)) if forgetting else 0.0,
        "forgetting_per_task": forgetting,
        "forward_transfer": float(np.nanmean(transfer)) if transfer else float("nan"),
        "forward_transfer_per_task": transfer,
    }


# --- running a sequence -------------------------------------------------------------------------


class _Curve:
    """Success of the stage's task at ``points`` evenly spaced step counts of the stage."""

    def __init__(self, start: int, stage: int, points: int) -> None:
        self.marks = [start + (i + 1) * stage // points for i in range(points)]
        self.values: list[float] = []


def _curve_callback(curve: _Curve, evaluate: Any) -> Any:
    from sb3_erp.common.callbacks import MultiTaskCallback

    class CurveCallback(MultiTaskCallback):
        def _on_iteration_end(self, record: Any) -> bool:
            while len(curve.values) < len(curve.marks) and self.model.num_timesteps >= curve.marks[len(curve.values)]:
                curve.values.append(evaluate(self.model))
            return True

    return CurveCallback()


def _learn_stage(model: Any, stage: int, points: int, evaluate: Any) -> list[float]:
    from sb3_erp.mt_ppo.task_selection import RandomTaskCallback

    curve = _Curve(model.num_timesteps, stage, points)
    model.learn(stage, callback=[RandomTaskCallback(), _curve_callback(curve, evaluate)], reset_num_timesteps=False)
    while len(curve.values) < points:  # a stage that ended between marks
        curve.values.append(evaluate(model))
    return curve.values


def run_sequence(name: str, method: str, seed: int, sequence: TaskSequence | None = None) -> dict[str, Any]:
    """One method on one sequence with one seed: the success matrix, the curves, the budget.

    :param name: the sequence (a key of :data:`SEQUENCES`, unless ``sequence`` is given).
    :param method: one of :data:`METHODS`.
    :param seed: the run's seed.
    :param sequence: the sequence itself (default ``SEQUENCES[name]``).
    """
    from sb3_erp.experiments.config import load_config
    from sb3_erp.experiments.run import model_kwargs
    from sb3_erp.mt_ppo import MultiTaskPPO

    seq = sequence or SEQUENCES[name]
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    config = load_config(seq.config, seq.method, {**seq.overrides, "seed": seed})
    kwargs = model_kwargs(config)
    tasks, n = list(seq.tasks), len(seq.tasks)
    pad = None
    if method == "finetune":
        sizes = {int(_env(t, 1, 0).action_space.shape[0]) for t in tasks}
        pad = max(sizes) if len(sizes) > 1 else None

    def env(k: int, n_envs: int = config.n_envs, evaluation: bool = False) -> VecEnv:
        return _env(tasks[k], n_envs, (10**6 if evaluation else seed) + 10_000 * k, pad)

    def success(model: Any, k: int, index: int) -> float:
        return success_rate(model, index, env(k, 10, evaluation=True), seq.eval_episodes)

    def stage(model: Any, k: int, index: int) -> list[float]:
        """One stage of ``model`` on task ``k`` (its ``index`` in the model), with its curve."""
        return _learn_stage(
            model,
            seq.stage_timesteps,
            seq.curve_points,
            lambda m: success_rate(m, index, env(k, 10, evaluation=True), seq.curve_episodes),
        )

    p = np.full((n, n), np.nan)
    curves: list[list[float]] = []
    if method == "joint":
        model = MultiTaskPPO(config.policy, [env(k) for k in range(n)], **kwargs)
        for s in range(n):
            curves.append(stage(model, s, s))
            p[s] = [success(model, k, k) for k in range(n)]
    elif method == "scratch":
        for s in range(n):
            model = MultiTaskPPO(config.policy, [env(s)], **kwargs)
            curves.append(stage(model, s, 0))
            p[s, s] = success(model, s, 0)
    elif method == "progressive":
        model = MultiTaskPPO(config.policy, [env(0)], **kwargs)
        for s in range(n):
            if s:
                model.add_task(env(s), alone=True)
            curves.append(stage(model, s, s))
            p[s, : s + 1] = [success(model, k, k) for k in range(s + 1)]
    else:  # finetune: one module, each task in turn
        import tempfile

        model = MultiTaskPPO("IndependentMlpPolicy", [env(0)], **kwargs)
        for s in range(n):
            if s:
                with tempfile.TemporaryDirectory() as tmp:
                    model.save(Path(tmp) / "model.zip")
                    model = MultiTaskPPO.load(Path(tmp) / "model.zip", envs=[env(s)])
            curves.append(stage(model, s, 0))
            p[s, : s + 1] = [success(model, k, 0) for k in range(s + 1)]
    return {
        "sequence": name,
        "method": method,
        "seed": seed,
        "tasks": tasks,
        "stage_timesteps": seq.stage_timesteps,
        "eval_episodes": seq.eval_episodes,
        "success": p.tolist(),
        "curves": curves,
    }


def run(
    name: str, methods: Sequence[str], seeds: Sequence[int], out: str | Path, stage_timesteps: int | None = None
) -> list[Path]:
    """Every method x seed of sequence ``name`` not recorded yet under ``out``, one JSON record each
    (``<out>/<method>/seed<k>.json``, with the commit and versions).

    :param name: a key of :data:`SEQUENCES`.
    :param methods: methods to run.
    :param seeds: seeds.
    :param out: the records' folder.
    :param stage_timesteps: budget per task (default the sequence's).
    """
    import dataclasses

    from sb3_erp.experiments.run import save_run_info

    seq = SEQUENCES[name] if stage_timesteps is None else dataclasses.replace(SEQUENCES[name], stage_timesteps=stage_timesteps)
    written = []
    for method in methods:
        for seed in seeds:
            path = Path(out) / method / f"seed{seed}.json"
            if path.is_file():
                continue
            path.parent.mkdir(parents=True, exist_ok=True)
            record = run_sequence(name, method, seed, seq)
            info = path.with_suffix(".info.json")
            save_run_info(info)
            record["run_info"] = json.loads(info.read_text())
            info.unlink()
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(record, indent=1))
            tmp.replace(path)
            written.append(path)
    return written


def report(root: str | Path) -> str:
    """The table of every sequence's records under ``root``: per method, average performance and
    forgetting (mean ± sample std over seeds) and forward transfer against the same seed's
    scratch runs (mean [95% bootstrap interval over seeds])."""
    from sb3_erp.experiments.stats import sample_std

    records = [json.loads(p.read_text()) for p in sorted(Path(root).glob("*/seed*.json"))]
    scratch = {r["seed"]: r for r in records if r["method"] == "scratch"}
    lines = [
        "| method | seeds | average performance | forgetting | forward transfer [95% CI] |",
        "|---|---|---|---|---|",
    ]
    for method in METHODS:
        mine = [r for r in records if r["method"] == method]
        if not mine:
            continue
        metrics = [
            continual_metrics(np.asarray(r["success"]), r["curves"], scratch[r["seed"]]["curves"])
            for r in mine
            if r["seed"] in scratch
        ]
        if not metrics:
            continue
        avg = [m["average_performance"] for m in metrics]
        forg = [m["forgetting"] for m in metrics]
        ft = np.array([m["forward_transfer"] for m in metrics])
        rng = np.random.default_rng(0)
        boot = [float(np.nanmean(rng.choice(ft, len(ft)))) for _ in range(2000)]
        low, high = np.nanpercentile(boot, [2.5, 97.5])
        lines.append(
            f"| {method} | {len(metrics)} | {np.mean(avg):.2f} ± {sample_std(avg):.2f} "
            f"| {np.mean(forg):.2f} ± {sample_std(forg):.2f} | {np.nanmean(ft):.2f} [{low:.2f}, {high:.2f}] |"
        )
    return "\n".join(lines) + "\n"
