"""Meta-World's multi-task benchmarks (MT10, MT50 or any list of its tasks) as SB3 VecEnvs.

An optional extra: ``pip install "sb3-erp[metaworld]"`` (metaworld 3.x pins its own MuJoCo, so it
may change the MuJoCo the rest of sb3-erp runs on; both work). Each task is built with
metaworld's own gymnasium registration, ``gym.make("Meta-World/MT1", env_name=..., seed=...)``:
its 50 goal variations are drawn with the benchmark seed, a new one is picked at every reset (as
in the MT benchmarks), episodes are truncated at 500 steps, nothing terminates on success.

On top of it, :class:`MetaWorldTask` gives what SB3 expects: ``reset(seed=...)`` seeds the task
(metaworld ignores reset seeds; the goal choice and the env's draws come from ``env.seed``), and
the last step of every episode carries SB3's ``is_success``: whether ``info["success"]`` was 1 at
*any* step of the episode, Meta-World's definition of a successful episode.

Meta-World's evaluation protocol (:func:`evaluate_success`): per task 50 episodes with the
policy's mean action, each at a drawn goal variation (or, ``goals="each"``, one episode per
variation); success rate per task and their mean.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_erp.common.multitask.vec_env import FastDummyVecEnv
from sb3_erp.envs.metaworld_build import FastUnavailable, import_metaworld, shared_benchmarks
from sb3_erp.envs.metaworld_goals import GOALS, goal_option

#: Config and ``MultiTaskPPO`` env ids of Meta-World tasks: ``Meta-World/<task>``, e.g.
#: ``Meta-World/reach-v3``; ``Meta-World/MT10`` (or MT25, MT50) stands for its tasks.
PREFIX = "Meta-World/"
BENCHMARKS = ("MT10", "MT25", "MT50")


def available() -> bool:
    """Whether metaworld can be imported."""
    try:
        import_metaworld()
    except ImportError:
        return False
    return True


def task_names(tasks: str | Sequence[str] = "MT10") -> list[str]:
    """The Meta-World task names of ``tasks``: a benchmark (``"MT10"``, ``"MT25"``, ``"MT50"``),
    or a list of task names (``"reach-v3"``) or ids (``"Meta-World/reach-v3"``), benchmarks allowed
    among them; in benchmark order, each once. Unknown names raise ``ValueError`` naming them.

    :param tasks: a benchmark name or a list of tasks.
    """
    env_dict = import_metaworld().env_dict
    items = [tasks] if isinstance(tasks, str) else list(tasks)
    names: list[str] = []
    for item in items:
        name = item[len(PREFIX) :] if item.startswith(PREFIX) else item
        if name in BENCHMARKS:
            names.extend(getattr(env_dict, f"{name}_V3").keys())
        elif name in env_dict.ALL_V3_ENVIRONMENTS:
            names.append(name)
        else:
            import difflib

            hint = difflib.get_close_matches(name, list(env_dict.ALL_V3_ENVIRONMENTS), n=1)
            raise ValueError(
                f"{item!r} is not a Meta-World v3 task or benchmark ({', '.join(BENCHMARKS)})"
                + (f" (did you mean {hint[0]!r}?)" if hint else "")
            )
    return list(dict.fromkeys(names))


def is_metaworld_id(env_id: str) -> bool:
    """Whether ``env_id`` names a Meta-World task or benchmark (``Meta-World/...``)."""
    return env_id.startswith(PREFIX)


class MetaWorldTask(gym.Wrapper):
    """One Meta-World task env with SB3's seeding and ``is_success``.

    ``reset(seed=s)`` seeds the task with ``s`` (``env.seed``: the goal choice and the env's own
    draws); ``reset(options={"goal": g})`` puts it at goal variation ``g`` rather than a drawn
    one (:func:`~sb3_erp.envs.metaworld_goals.goal_option`). Every step's info has
    ``is_success`` set on the episode's last step (terminated or truncated): 1.0 if
    ``info["success"]`` was 1 at any step of the episode, else 0.0.

    :param env: a Meta-World env from ``gym.make("Meta-World/MT1", ...)``.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._succeeded = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self.env.unwrapped.seed(seed)
        self._succeeded = False
        if not options:
            return self.env.reset(options=options)
        tasks = self.env.get_wrapper_attr("tasks")
        goal = goal_option(options, len(tasks))
        if goal is None:
            return self.env.reset()
        # The goal variation asked for, set as RandomTaskSelectWrapper sets a drawn one, and no draw.
        self.env.unwrapped.set_task(tasks[goal])
        sampling = self.env.get_wrapper_attr("sample_tasks_on_reset")
        self.env.get_wrapper_attr("toggle_sample_tasks_on_reset")(False)
        try:
            return self.env.reset()
        finally:
            self.env.get_wrapper_attr("toggle_sample_tasks_on_reset")(sampling)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._succeeded = self._succeeded or info.get("success", 0.0) == 1.0
        if terminated or truncated:
            info["is_success"] = float(self._succeeded)
        return obs, reward, terminated, truncated, info


#: Seed of every task's 50 goal variations unless told otherwise: one fixed set per task, as a
#: benchmark's, whatever the run's seed (which varies the goal choices and the env's draws).
BENCHMARK_SEED = 0


def make_metaworld_env(name: str, seed: int | None = None, benchmark_seed: int = BENCHMARK_SEED, **kwargs: Any) -> gym.Env:
    """One copy of Meta-World task ``name``, wrapped in :class:`MetaWorldTask` and SB3's ``Monitor``.

    :param name: task name (``"reach-v3"``).
    :param seed: the copy's seed (goal choices and draws); ``None``: the benchmark seed's.
    :param benchmark_seed: seed of the task's 50 goal variations (``gym.make``'s ``seed``).
    :param kwargs: more keyword arguments of ``gym.make("Meta-World/MT1", ...)`` (e.g.
        ``reward_function_version``, ``max_episode_steps``, ``render_mode``).
    """
    with shared_benchmarks():
        env = gym.make("Meta-World/MT1", env_name=name, seed=benchmark_seed, disable_env_checker=True, **kwargs)
    env = MetaWorldTask(env)
    if seed is not None:
        env.unwrapped.seed(seed)
    return Monitor(env)


def make_metaworld_tasks(
    tasks: str | Sequence[str] = "MT10",
    n_envs: int = 8,
    seed: int | None = 0,
    benchmark_seed: int = BENCHMARK_SEED,
    vec_env_cls: type[DummyVecEnv] | None = None,
    fast: bool = True,
    **kwargs: Any,
) -> list[VecEnv]:
    """One SB3 VecEnv per Meta-World task, ready for ``MultiTaskPPO`` (observations 39 values,
    actions ``Box(-1, 1, (4,))``, 500-step episodes, ``is_success`` at every episode's end).

    Copy ``j`` of task ``k`` is seeded ``seed + k * TASK_SEED_STRIDE + j`` (``VecEnv.seed``
    re-seeds them as SB3 does); the goal variations of every task come from ``benchmark_seed``.

    By default each task is a :class:`~sb3_erp.envs.vec_metaworld.MetaWorldVecEnv`: metaworld's
    own results (observations, rewards, infos, goal draws, resets: the equality tests compare
    them bit for bit) at two to five times the speed, and its state saved in checkpoints, so a
    resumed run continues its episodes exactly. ``fast=False`` or a ``vec_env_cls`` gives
    metaworld's own envs, each copy a :func:`make_metaworld_env` in the VecEnv class; so do
    keyword arguments it does not reproduce (such as ``render_mode``), and a task it cannot build,
    each said once in a warning.

    :param tasks: ``"MT10"``, ``"MT25"``, ``"MT50"`` or a list of task names (see :func:`task_names`).
    :param n_envs: copies per task.
    :param seed: base seed of the copies (``None``: random).
    :param benchmark_seed: seed of each task's goal variations (default :data:`BENCHMARK_SEED`).
    :param vec_env_cls: an SB3 VecEnv class for metaworld's own envs (default sb3-erp's
        ``FastDummyVecEnv``); giving one means ``fast=False``.
    :param fast: :class:`~sb3_erp.envs.vec_metaworld.MetaWorldVecEnv` rather than metaworld's own envs.
    :param kwargs: keyword arguments of :func:`make_metaworld_env`.
    :return: the VecEnvs, in the order of :func:`task_names`.
    """
    from sb3_erp.envs import TASK_SEED_STRIDE
    from sb3_erp.envs.vec_metaworld import SUPPORTED_KWARGS, MetaWorldVecEnv

    names = task_names(tasks)
    if seed is None:
        seed = int(np.random.default_rng().integers(2**31))
    unsupported = sorted(set(kwargs) - set(SUPPORTED_KWARGS))
    fast = fast and vec_env_cls is None
    if fast and unsupported:
        _say_once(
            f"Meta-World tasks on metaworld's own envs ({', '.join(unsupported)} given): "
            f"MetaWorldVecEnv reproduces only {', '.join(SUPPORTED_KWARGS)}"
        )
        fast = False
    envs: list[VecEnv] = []
    for k, name in enumerate(names):
        task_seed = seed + k * TASK_SEED_STRIDE
        venv: VecEnv | None = None
        if fast:
            try:
                venv = MetaWorldVecEnv(name, [task_seed + j for j in range(n_envs)], benchmark_seed, **kwargs)
            except FastUnavailable as exc:
                _say_once(f"Meta-World task {name} on metaworld's own env: {exc}")
        if venv is None:
            fns = [
                (lambda name=name, copy_seed=task_seed + j: make_metaworld_env(name, copy_seed, benchmark_seed, **kwargs))
                for j in range(n_envs)
            ]
            venv = (vec_env_cls or FastDummyVecEnv)(fns)
        venv.seed(task_seed)
        envs.append(venv)
    return envs


@functools.cache
def _say_once(message: str) -> None:
    import warnings

    warnings.warn(message, stacklevel=3)


def evaluate_success(
    model: Any,
    tasks: Sequence[str] | None = None,
    n_episodes: int = 50,
    n_envs: int = 10,
    seed: int = 10**6,
    benchmark_seed: int = BENCHMARK_SEED,
    deterministic: bool = True,
    goals: str = "random",
    fast: bool = True,
) -> dict[str, Any]:
    """Meta-World's evaluation: ``n_episodes`` episodes per task with the policy's mean action;
    an episode succeeds if ``info["success"]`` is 1 at any step.

    :param model: a trained :class:`~sb3_erp.MultiTaskPPO` (``predict(obs, task=...)``).
    :param tasks: the tasks to evaluate, by name (default: the model's ``task_names``).
    :param n_episodes: episodes per task (Meta-World: 50).
    :param n_envs: copies stepped together per task (``n_episodes`` must be a multiple).
    :param seed: base seed of the evaluation copies (away from the training seeds).
    :param benchmark_seed: seed of the goal variations (the training envs').
    :param deterministic: the mean action (Meta-World's ``eval_action``); ``False``: actions
        sampled from the policy, as in training, the draws seeded by ``seed`` (torch's global
        generator is left as it was).
    :param goals: ``random``: each episode at a goal variation drawn at its reset, as in
        training and Meta-World's ``evaluation``; ``each``: episode ``e`` at variation ``e`` modulo
        their number, in rounds of ``n_envs`` episodes started together (``n_episodes`` at most or
        a multiple of the variations; with the MT benchmarks' 50 and 50 episodes, one episode per
        goal: TOPPO's protocol).
    :param fast: on :class:`~sb3_erp.envs.vec_metaworld.MetaWorldVecEnv` (metaworld's results,
        faster); ``False``: on metaworld's own envs (:func:`make_metaworld_tasks`'s ``fast``).
    :return: ``{"success": {task: rate}, "return": {task: mean return}, "mean_success": mean over tasks}``.
    """
    if n_episodes % n_envs:
        raise ValueError(f"n_episodes ({n_episodes}) must be a multiple of n_envs ({n_envs}): each copy runs the same number")
    if goals not in GOALS:
        raise ValueError(f"goals must be one of {list(GOALS)}, got {goals!r}")
    names = list(tasks) if tasks is not None else list(model.task_names)
    if deterministic:
        return _evaluate(model, names, n_episodes, n_envs, seed, benchmark_seed, deterministic, goals, fast)
    import torch as th

    with th.random.fork_rng():
        th.manual_seed(seed)
        return _evaluate(model, names, n_episodes, n_envs, seed, benchmark_seed, deterministic, goals, fast)


def _evaluate(
    model: Any,
    names: list[str],
    n_episodes: int,
    n_envs: int,
    seed: int,
    benchmark_seed: int,
    deterministic: bool,
    goals: str,
    fast: bool,
) -> dict[str, Any]:
    success: dict[str, float] = {}
    returns: dict[str, float] = {}
    per_env = n_episodes // n_envs
    for k, name in enumerate(names):
        venv = make_metaworld_tasks([name], n_envs=n_envs, seed=seed + k * n_envs, benchmark_seed=benchmark_seed, fast=fast)[0]
        if goals == "random":
            flat = _episodes(model, name, venv, venv.reset(), per_env, deterministic)
        else:
            n_goals = len(venv.get_attr("tasks", [0])[0])
            if n_episodes > n_goals and n_episodes % n_goals:
                venv.close()
                raise ValueError(
                    f"with goals='each', n_episodes ({n_episodes}) must be at most or a multiple of {name}'s {n_goals} goal "
                    "variations, so that each variation it covers counts the same"
                )
            flat = []
            for r in range(per_env):
                venv.set_options([{"goal": (r * n_envs + j) % n_goals} for j in range(n_envs)])
                flat += _episodes(model, name, venv, venv.reset(), 1, deterministic)
        venv.close()
        success[name] = float(np.mean([s for s, _ in flat]))
        returns[name] = float(np.mean([r for _, r in flat]))
    return {"success": success, "return": returns, "mean_success": float(np.mean(list(success.values())))}


def _episodes(model: Any, name: str, venv: VecEnv, obs: Any, per_env: int, deterministic: bool) -> list[tuple[float, float]]:
    """Step ``venv`` from ``obs`` until each copy has ended ``per_env`` episodes; their
    ``(is_success, return)``, copy by copy."""
    outcomes: list[list[tuple[float, float]]] = [[] for _ in range(venv.num_envs)]
    while min(len(o) for o in outcomes) < per_env:
        actions, _ = model.predict(obs, task=name, deterministic=deterministic)
        obs, _, dones, infos = venv.step(actions)
        for i in np.flatnonzero(dones):
            if len(outcomes[i]) < per_env:
                outcomes[i].append((infos[i]["is_success"], infos[i]["episode"]["r"]))
    return [o for env_outcomes in outcomes for o in env_outcomes]
