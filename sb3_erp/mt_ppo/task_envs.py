"""A task's env as a multi-task model steps it: made from an env id, wrapped the way the algorithm
needs it (padding onto one input, finite checks, normalisation, task id, episode sums), named,
its spaces checked (:class:`~sb3_erp.mt_ppo.task_set.TaskSet` holds them)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_normalize

from sb3_erp.common.multitask.observations import (
    VecFlattenObservation,
    VecPadObservation,
    VecTaskId,
    check_observation_space,
    needs_flattening,
)
from sb3_erp.common.multitask.vec_env import FastVecNormalize, VecCheckFinite, VecEpisodeReturn, fast_statistics
from sb3_erp.common.policies.bpnn_policy import check_action_space
from sb3_erp.envs import make_task_vec_env


def below_model_wrappers(env: VecEnv) -> VecEnv:
    """The env under the wrappers the model adds (episode sums, normalisation, finite checks)."""
    while isinstance(
        env, (VecEpisodeReturn, VecNormalize, VecCheckFinite, VecPadObservation, VecFlattenObservation, VecTaskId)
    ):
        env = env.venv
    return env


def as_vec_env(env: VecEnv | str, n_envs: int, seed: int | None) -> VecEnv:
    """A task's env as a VecEnv: env ids become ``n_envs`` Monitor-wrapped copies."""
    if isinstance(env, str):
        return make_task_vec_env(env, n_envs, seed=seed)
    if not isinstance(env, VecEnv):
        raise TypeError(f"each task must be a VecEnv or an env id, got {type(env).__name__}")
    return env


def layout_description(layout: dict[str, tuple[int, int]], size: int) -> str:
    """The input layout, said once in the log."""
    parts = ", ".join(f"{name} -> [{start}:{stop}]" for name, (start, stop) in layout.items())
    return f"observations flattened and zero-padded onto one input of {size} values: {parts}"


def task_name(env: VecEnv, index: int) -> str:
    try:
        spec = env.get_attr("spec", indices=[0])[0]
    except (AttributeError, IndexError):
        spec = None
    if spec is None:
        return f"task{index}"
    # One registration for many tasks (Meta-World's "Meta-World/MT1"): the task is its env_name.
    return str(spec.kwargs.get("env_name") or spec.id.split("/")[-1])


def wrap_task_env(
    env: VecEnv,
    name: str,
    size: int | None,
    normalize: bool,
    normalize_kwargs: dict[str, Any],
    gamma: float,
    task_id: tuple[int, int] | None,
) -> VecEnv:
    """``env`` as the algorithm steps it.

    :param env: the task's env as given.
    :param name: the task's name (for error messages).
    :param size: the shared input's size when observations are padded onto it, else ``None``.
    :param normalize: add a ``VecNormalize`` unless the env has one.
    :param normalize_kwargs: its keyword arguments (``gamma`` defaults to ``gamma``).
    :param gamma: the discount factor.
    :param task_id: ``(task, n_tasks)`` to append a one-hot task id (MTPPO), else ``None``.
    """
    if size is not None:  # onto the shared input layout
        if needs_flattening(env.observation_space):
            env = VecFlattenObservation(env)
        env = VecPadObservation(env, size)
    # NaN or inf from an env is an error at the step it appears, never silent corruption.
    env = VecCheckFinite(env, raise_exception=True, task=name)
    if normalize and unwrap_vec_normalize(env) is None:
        env = FastVecNormalize(env, **{"gamma": gamma, **normalize_kwargs})
    elif (normalizer := unwrap_vec_normalize(env)) is not None:
        fast_statistics(normalizer)
    if task_id is not None:  # after normalisation, so the id stays exact zeros and ones
        env = VecTaskId(env, *task_id)
    return VecEpisodeReturn(env)


def check_task_spaces(envs: Sequence[VecEnv], names: Sequence[str]) -> None:
    """Every task's observation and action spaces are ones the policies support (errors name the task).

    :param envs: the tasks' envs as given.
    :param names: their names.
    """
    for k, (env, name) in enumerate(zip(envs, names)):
        check_observation_space(env.observation_space, f"{k} ({name})")
        check_action_space(env.action_space, f"{k} ({name})")
