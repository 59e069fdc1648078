"""One task of a :class:`~sb3_erp.MultiTaskPPO`, as SB3's evaluation tools expect a model."""

from __future__ import annotations

import io
import pathlib
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecEnv

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm


class TaskLogger:
    """The model's logger, with SB3's ``eval/...`` keys moved to ``eval/<task>/...``, so that the
    evaluations of several tasks log to distinct tags (SB3's ``EvalCallback`` writes
    ``eval/mean_reward`` whatever it evaluates). Every other key and method is the logger's own.

    :param logger: the model's logger.
    :param task_name: the task's name.
    """

    def __init__(self, logger: Logger, task_name: str) -> None:
        self._logger = logger
        self.task_name = task_name

    def _key(self, key: str) -> str:
        return f"eval/{self.task_name}/{key[5:]}" if key.startswith("eval/") else key

    def record(self, key: str, value: Any, exclude: str | tuple[str, ...] | None = None) -> None:
        self._logger.record(self._key(key), value, exclude)

    def record_mean(self, key: str, value: Any, exclude: str | tuple[str, ...] | None = None) -> None:
        self._logger.record_mean(self._key(key), value, exclude)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._logger, name)


class TaskPolicy:
    """A view of one task of a :class:`~sb3_erp.MultiTaskPPO` with SB3's model interface for
    evaluation: ``predict`` (that task's head, in its action space), ``get_env``,
    ``get_vec_normalize_env``, ``logger``, ``num_timesteps`` and ``save``.

    ``predict`` takes **raw** observations, as the task's env returns them, and normalises them
    with the task's statistics as they are at the call (never updating them), so
    ``evaluate_policy(model.task_policy(k), env)`` and SB3's ``EvalCallback(env, ...)`` initialised
    on the view evaluate task ``k`` on an env without ``VecNormalize``, and report raw returns.
    ``get_vec_normalize_env()`` is therefore ``None`` (nothing for ``EvalCallback`` to sync), and
    ``get_env()`` is the task's env as given to the model, below the model's wrappers.

    Get one with ``model.task_policy(task)``; it follows the model (training goes on, so does
    the view).

    :param model: the multi-task model.
    :param task: task index or name.
    """

    def __init__(self, model: BaseAlgorithm, task: int | str) -> None:
        self.model = model
        self.task = model.task_index(task)
        self.task_name = model.task_names[self.task]

    def __repr__(self) -> str:
        return f"TaskPolicy(task={self.task}, name={self.task_name!r})"

    @property
    def policy(self) -> Any:
        """The model's policy (all tasks' modules)."""
        return self.model.policy

    @property
    def observation_space(self) -> spaces.Space:
        """The task's observation space (as its env returns observations)."""
        return self.model.task_observation_space

    @property
    def action_space(self) -> spaces.Space:
        """The task's action space."""
        return self.model.task_action_spaces[self.task]

    @property
    def device(self) -> th.device:
        return self.model.device

    @property
    def num_timesteps(self) -> int:
        """The model's timesteps so far (all tasks)."""
        return self.model.num_timesteps

    @property
    def logger(self) -> TaskLogger:
        """The model's logger, ``eval/`` keys under ``eval/<task>/``."""
        return TaskLogger(self.model.logger, self.task_name)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """``model.predict(..., task=this task)``: raw observations in, this task's actions out.

        :param observation: raw observation(s) of this task.
        :param state: unused (no recurrent state).
        :param episode_start: unused.
        :param deterministic: the mean action instead of a sample.
        """
        return self.model.predict(observation, state, episode_start, deterministic, task=self.task)

    def get_env(self) -> VecEnv | None:
        """The task's env as given to the model (raw observations), or ``None`` without envs."""
        return self.model.task_raw_env(self.task)

    def get_vec_normalize_env(self) -> None:
        """``None``: ``predict`` normalises raw observations itself."""
        return None

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save the whole model (every task), as ``model.save``.

        :param path: where to save.
        :param exclude: attributes not to save.
        :param include: attributes to save that would be excluded.
        """
        self.model.save(path, exclude=exclude, include=include)
