"""Acting with a multi-task model: every call that concerns one task takes the task (an index or
a name) and raw observations, normalised with that task's statistics. The functions behind
:class:`~sb3_erp.mt_ppo.base.MultiTaskPPOBase`'s ``task_index``, ``predict`` and
``get_vec_normalize_env``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecNormalize

from sb3_erp.common.multitask.normalization import TaskNormalizers
from sb3_erp.common.multitask.observations import to_input


def task_index(names: Sequence[str], task: int | str) -> int:
    """The index of ``task``, given as an index or a name from ``names``.

    :param names: the task names, in order.
    :param task: task index or name.
    :raises ValueError: neither.
    """
    if isinstance(task, str):
        if task in names:
            return list(names).index(task)
        raise ValueError(f"no task named {task!r}; the tasks are {list(names)}")
    if isinstance(task, (bool, np.bool_)) or not isinstance(task, (int, np.integer)) or not 0 <= task < len(names):
        raise ValueError(f"task must be an index in 0..{len(names) - 1} or a name in {list(names)}, got {task!r}")
    return int(task)


def predict_task(
    model: Any,
    observation: np.ndarray | dict[str, np.ndarray],
    state: tuple[np.ndarray, ...] | None,
    episode_start: np.ndarray | None,
    deterministic: bool,
    task: int | str | None,
) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
    """``model.predict`` (see :meth:`~sb3_erp.mt_ppo.base.MultiTaskPPOBase.predict`)."""
    if task is None:
        if model.n_tasks != 1:
            raise ValueError(
                f"this model has {model.n_tasks} tasks, so predict needs task= (an index or one of {model.task_names}); "
                "model.task_policy(task) gives a view with SB3's predict signature"
            )
        task = 0
    index = model.task_index(task)
    if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
        return model.policy.predict(observation, state, episode_start, deterministic, task=index)  # SB3's error
    space = model.task_observation_spaces[index]
    if isinstance(space, spaces.Box):
        shape = space.shape
        observation = np.asarray(observation)
        if observation.shape[-len(shape) :] != shape or observation.ndim not in (len(shape), len(shape) + 1):
            raise ValueError(
                f"task {model.task_names[index]!r} observes shape {shape} (or (n_envs, *{shape})), got {observation.shape}"
            )
    if model.observation_layout is not None:
        observation = to_input(space, observation, model._input_size())
    normalization = model.task_normalization(index)
    if normalization is not None:
        observation = normalization.normalize_obs(observation)
    return model.policy.predict(observation, state, episode_start, deterministic, task=index)


def every_normalization(model: Any) -> VecNormalize | TaskNormalizers | None:
    """``model.get_vec_normalize_env()`` without a task: one task's ``VecNormalize``, or every
    task's as :class:`~sb3_erp.common.multitask.normalization.TaskNormalizers` (``None``: nothing normalised)."""
    if model.n_tasks == 1:
        return model.task_normalization(0)
    normalizers = [model.task_normalization(k) for k in range(model.n_tasks)]
    if all(n is None for n in normalizers):
        return None
    return TaskNormalizers(model.task_names, normalizers)
