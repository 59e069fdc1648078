"""A multi-task model's envs: each task's env as given, wrapped the way the algorithm needs it
(padding onto one input, finite checks, normalisation, task id, episode sums), and named."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_normalize

from sb3_erp.common.multitask.observations import (
    VecFlattenObservation,
    VecPadObservation,
    VecTaskId,
    check_observation_space,
    input_layout,
    needs_flattening,
)
from sb3_erp.common.multitask.vec_env import (
    FastVecNormalize,
    VecCheckFinite,
    VecEpisodeReturn,
    declared_info_keys,
    fast_statistics,
)
from sb3_erp.common.policies.bpnn_policy import check_action_space
from sb3_erp.envs import TASK_SEED_STRIDE, make_task_vec_env


class Tasks(NamedTuple):
    """A model's tasks as :func:`build_tasks` makes them."""

    #: Each task's env as given (env ids made into copies), below the model's wrappers.
    raw_envs: list[VecEnv]
    names: list[str]
    #: Each task's own observation space.
    observation_spaces: list[Any]
    #: The step-info keys recorded per episode.
    info_keys: list[str]
    #: Where each task's flattened observation sits in the shared input (``None``: one layout already).
    layout: dict[str, tuple[int, int]] | None
    #: Each task's env as the model steps it (:func:`wrap_task_env`).
    envs: list[VecEnv]


def build_tasks(
    envs: Sequence[VecEnv | str],
    n_envs: int,
    seed: int | None,
    names: Sequence[str] | None,
    info_keys: Sequence[str] | None,
    normalize: bool,
    normalize_kwargs: dict[str, Any],
    gamma: float,
    task_ids: bool,
) -> Tasks:
    """A model's tasks from the envs it is given: env ids made into ``n_envs`` copies (env ``j``
    of task ``k`` seeded ``seed + k * TASK_SEED_STRIDE + j``), names checked (default: the env
    ids), spaces checked, the shared input's layout, every env wrapped for the model.

    :param envs: one env (or env id) per task.
    :param n_envs: copies of an env id.
    :param seed: the model's seed.
    :param names: the tasks' names, or ``None`` for the env ids.
    :param info_keys: step-info keys recorded per episode, or ``None`` for those the envs declare.
    :param normalize: a ``VecNormalize`` per task.
    :param normalize_kwargs: its keyword arguments.
    :param gamma: its default discount.
    :param task_ids: a one-hot task id appended to every observation (MTPPO's network).
    """
    user_envs = [as_vec_env(env, n_envs, None if seed is None else seed + k * TASK_SEED_STRIDE) for k, env in enumerate(envs)]
    raw_envs = [below_model_wrappers(env) for env in user_envs]
    names = list(names) if names is not None else [task_name(e, k) for k, e in enumerate(user_envs)]
    if len(names) != len(user_envs) or len(set(names)) != len(names):
        raise ValueError(f"task_names must be {len(user_envs)} distinct names, got {names}")
    observation_spaces = [e.observation_space for e in user_envs]
    check_task_spaces(user_envs, names)
    keys = list(info_keys) if info_keys is not None else declared_info_keys(raw_envs)
    layout = input_layout(names, observation_spaces)
    size = None if layout is None else max(stop for _, stop in layout.values())
    n = len(user_envs)
    wrapped = [
        wrap_task_env(env, names[k], size, normalize, normalize_kwargs, gamma, (k, n) if task_ids else None)
        for k, env in enumerate(user_envs)
    ]
    return Tasks(raw_envs, names, observation_spaces, keys, layout, wrapped)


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
