"""Every task's ``VecNormalize`` statistics, with or without the task's env.

A multi-task model normalises each task with that task's own statistics. They travel inside the
model file, so a model loaded without envs can still normalise raw observations for any task
(:class:`NormalizationStatistics`), and SB3's callbacks that save ``get_vec_normalize_env()``
(``CheckpointCallback(save_vecnormalize=True)``, rl-zoo3's ``SaveVecNormalizeCallback``) save all
of them at once (:class:`TaskNormalizers`) rather than whichever task happens to be active.
"""

from __future__ import annotations

import copy
import os
import pickle
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecNormalize

from sb3_erp.common.multitask.vec_env import clip_ufunc

#: VecNormalize's settings that decide how observations and rewards are normalised.
SETTINGS = ("clip_obs", "clip_reward", "epsilon", "norm_obs", "norm_reward", "gamma")
_FORMAT = "sb3_erp.TaskNormalizers"


@dataclass
class NormalizationStatistics:
    """One task's normalisation statistics and settings, detached from any env.

    :param obs_rms: running mean and variance of the observations.
    :param ret_rms: running variance of the discounted returns (reward scaling).
    :param clip_obs: bound of the normalised observations.
    :param clip_reward: bound of the scaled rewards.
    :param epsilon: added to the variances.
    :param norm_obs: whether observations are normalised.
    :param norm_reward: whether rewards are scaled.
    :param gamma: discount of the return statistics.
    """

    obs_rms: RunningMeanStd
    ret_rms: RunningMeanStd
    clip_obs: float = 10.0
    clip_reward: float = 10.0
    epsilon: float = 1e-8
    norm_obs: bool = True
    norm_reward: bool = True
    gamma: float = 0.99

    @classmethod
    def of(cls, normalizer: VecNormalize) -> NormalizationStatistics:
        """A copy of ``normalizer``'s statistics and settings.

        :param normalizer: a ``VecNormalize``.
        """
        return cls(
            copy.deepcopy(normalizer.obs_rms),  # type: ignore[arg-type]
            copy.deepcopy(normalizer.ret_rms),
            **{key: getattr(normalizer, key) for key in SETTINGS},
        )

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """``VecNormalize.normalize_obs`` with these statistics (the same float32 result).

        :param obs: raw observations.
        """
        if not self.norm_obs:
            return obs
        normalized = (np.asarray(obs) - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return clip_ufunc(normalized, -self.clip_obs, self.clip_obs, out=normalized).astype(np.float32)


class TaskNormalizers:
    """Every task's normalisation, by task: what a multi-task model's ``get_vec_normalize_env()``
    returns, so that SB3 code which saves "the" ``VecNormalize`` saves all of them.

    ``save`` writes one file; :meth:`load` reads it back. Indexing takes a task index or name and
    gives that task's ``VecNormalize`` (or :class:`NormalizationStatistics` when there is no env).

    :param task_names: the tasks, in the model's order.
    :param normalizers: one per task: a ``VecNormalize``, :class:`NormalizationStatistics`, or
        ``None`` for a task without normalisation.
    """

    def __init__(
        self, task_names: Sequence[str], normalizers: Sequence[VecNormalize | NormalizationStatistics | None]
    ) -> None:
        if len(task_names) != len(normalizers):
            raise ValueError(f"{len(task_names)} task names for {len(normalizers)} normalizers")
        self.task_names = list(task_names)
        self.normalizers = list(normalizers)

    def __len__(self) -> int:
        return len(self.normalizers)

    def __getitem__(self, task: int | str) -> VecNormalize | NormalizationStatistics | None:
        if isinstance(task, str):
            if task not in self.task_names:
                raise KeyError(f"no task {task!r}; the tasks are {self.task_names}")
            task = self.task_names.index(task)
        return self.normalizers[task]

    def statistics(self) -> list[NormalizationStatistics | None]:
        """A detached copy of every task's statistics."""
        return [
            None if n is None else n if isinstance(n, NormalizationStatistics) else NormalizationStatistics.of(n)
            for n in self.normalizers
        ]

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write every task's statistics to one pickle file.

        :param path: the file.
        """
        with open(path, "wb") as f:
            pickle.dump({"format": _FORMAT, "version": 1, "task_names": self.task_names, "statistics": self.statistics()}, f)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TaskNormalizers:
        """Read a file written by :meth:`save` (a pickle: load only trusted files).

        :param path: the file.
        """
        try:
            with open(path, "rb") as f:
                content: Any = pickle.load(f)
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
            raise ValueError(f"{path}: not a readable task normalisation file ({exc})") from None
        if not isinstance(content, dict) or content.get("format") != _FORMAT:
            hint = " (it is a single VecNormalize: use VecNormalize.load)" if isinstance(content, VecNormalize) else ""
            raise ValueError(f"{Path(path)}: not a task normalisation file written by TaskNormalizers.save{hint}")
        return cls(content["task_names"], content["statistics"])
