"""Acting with a :class:`~sb3_erp.MultiTaskPPO`: every call that concerns one task takes the task
(an index or a name) and raw observations, normalised with that task's statistics."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_normalize

from sb3_erp.common.normalization import NormalizationStatistics, TaskNormalizers
from sb3_erp.common.observations import to_input
from sb3_erp.mt_ppo.task_policy import TaskPolicy


class TaskInference(PPO):
    """The per-task inference half of :class:`~sb3_erp.MultiTaskPPO` (one of its base classes)."""

    @property
    def n_tasks(self) -> int:
        """Number of tasks."""
        return len(self.task_action_spaces)

    @property
    def active_task(self) -> int | None:
        """The task whose :meth:`task_context` is open (its state in SB3's attributes), else ``None``."""
        return self._bound_task

    @property
    def task_envs(self) -> list[VecEnv]:
        """The tasks' environments, as wrapped by the algorithm (normalisation included); empty
        for a model loaded without envs."""
        return list(self._task_envs)

    def task_index(self, task: int | str) -> int:
        """The index of ``task``, given as an index or a name from :attr:`task_names`.

        :param task: task index or name.
        """
        if isinstance(task, str):
            if task in self.task_names:
                return self.task_names.index(task)
            raise ValueError(f"no task named {task!r}; the tasks are {self.task_names}")
        if isinstance(task, (bool, np.bool_)) or not isinstance(task, (int, np.integer)) or not 0 <= task < self.n_tasks:
            raise ValueError(f"task must be an index in 0..{self.n_tasks - 1} or a name in {self.task_names}, got {task!r}")
        return int(task)

    def task_raw_env(self, task: int | str) -> VecEnv | None:
        """The env of ``task`` as given to the model, below the model's wrappers (raw observations
        and rewards), or ``None`` for a model loaded without envs.

        :param task: task index or name.
        """
        index = self.task_index(task)
        return self._raw_envs[index] if self._raw_envs else None

    def task_normalization(self, task: int | str) -> VecNormalize | NormalizationStatistics | None:
        """The observation (and reward) normalisation of ``task``: its env's ``VecNormalize``, the
        statistics saved with the model when it has no envs, or ``None`` without normalisation.

        :param task: task index or name.
        """
        index = self.task_index(task)
        if self._task_envs:
            return unwrap_vec_normalize(self._task_envs[index])
        return self._detached_normalization[index] if self._detached_normalization else None

    def _input_size(self) -> int:
        """Values of the shared observation layout (the policy's input, less the task id if any)."""
        return self.task_observation_space.shape[0] - (self.n_tasks if self.shared else 0)

    def task_policy(self, task: int | str) -> TaskPolicy:
        """A view of ``task`` with SB3's ``predict`` signature, for ``evaluate_policy`` and
        ``EvalCallback`` (raw observations in, see :class:`~sb3_erp.mt_ppo.task_policy.TaskPolicy`).

        :param task: task index or name.
        """
        return TaskPolicy(self, task)

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        task: int | str | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The action of ``task`` for raw observations of that task.

        ``observation`` is what the task's env returns, before any normalisation (one observation
        or a batch); it is normalised with the task's statistics (:meth:`task_normalization`,
        read, never updated) and fed to the task's head. The actions are in the task's own action
        space. On a model of several tasks, ``task`` is required: there is no implied task.

        :param observation: raw observation(s) of ``task``.
        :param state: unused (no recurrent state); returned as given.
        :param episode_start: unused.
        :param deterministic: the mean action instead of a sample.
        :param task: task index or name (see :attr:`task_names`); optional for a one-task model.
        :return: the actions and ``state``.
        """
        if task is None:
            if self.n_tasks != 1:
                raise ValueError(
                    f"this model has {self.n_tasks} tasks, so predict needs task= (an index or one of {self.task_names}); "
                    "model.task_policy(task) gives a view with SB3's predict signature"
                )
            task = 0
        index = self.task_index(task)
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            return self.policy.predict(observation, state, episode_start, deterministic, task=index)  # SB3's error
        space = self.task_observation_spaces[index]
        if isinstance(space, spaces.Box):
            shape = space.shape
            observation = np.asarray(observation)
            if observation.shape[-len(shape) :] != shape or observation.ndim not in (len(shape), len(shape) + 1):
                raise ValueError(
                    f"task {self.task_names[index]!r} observes shape {shape} (or (n_envs, *{shape})), got {observation.shape}"
                )
        if self.observation_layout is not None:
            observation = to_input(space, observation, self._input_size())
        normalization = self.task_normalization(index)
        if normalization is not None:
            observation = normalization.normalize_obs(observation)  # type: ignore[assignment]
        return self.policy.predict(observation, state, episode_start, deterministic, task=index)

    def get_vec_normalize_env(self, task: int | str | None = None) -> VecNormalize | TaskNormalizers | None:  # type: ignore[override]
        """The normalisation of ``task``, or of every task.

        With ``task``, that task's ``VecNormalize``. Without, on a model of several tasks, a
        :class:`~sb3_erp.common.normalization.TaskNormalizers` of every task, whose ``save``
        writes all their statistics to one file: so SB3's ``CheckpointCallback(save_vecnormalize=True)``
        and rl-zoo3's ``SaveVecNormalizeCallback`` save every task's (the model file holds them
        too). ``None`` when nothing is normalised.

        :param task: task index or name.
        """
        if task is not None or self.n_tasks == 1:
            return self.task_normalization(0 if task is None else task)  # type: ignore[return-value]
        normalizers = [self.task_normalization(k) for k in range(self.n_tasks)]
        if all(n is None for n in normalizers):
            return None
        return TaskNormalizers(self.task_names, normalizers)
