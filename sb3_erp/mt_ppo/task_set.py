"""A multi-task model's tasks in one object: their names, spaces and input layout, their envs (as
given and as the model steps them), their training state (slots) and normalisation, and adding
one. The model owns one :class:`TaskSet`; everything it knows about a task is there."""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_normalize

from sb3_erp.common.multitask.normalization import NormalizationStatistics
from sb3_erp.common.multitask.observations import VecFlattenObservation, VecPadObservation, input_layout
from sb3_erp.common.multitask.vec_env import FastRunningMeanStd, VecCheckFinite, VecEpisodeReturn, declared_info_keys
from sb3_erp.envs import TASK_SEED_STRIDE
from sb3_erp.mt_ppo.inference import task_index
from sb3_erp.mt_ppo.task_envs import as_vec_env, below_model_wrappers, check_task_spaces, task_name
from sb3_erp.mt_ppo.task_state import TaskSlot

#: Wraps a task's env for the model: ``wrap(env, name, input_size)`` (``None``: no padding).
Wrap = Callable[[VecEnv, str, "int | None"], VecEnv]
#: A rollout buffer for a task's env on an input space: ``buffer(env, input_space)``.
MakeBuffer = Callable[[VecEnv, spaces.Space], RolloutBuffer]

#: The model attributes a saved file holds the task set under (the names files have always used).
SAVED_KEYS = (
    "task_names",
    "task_observation_spaces",
    "task_action_spaces",
    "task_observation_space",
    "observation_layout",
    "episode_info_keys",
)


@dataclass
class TaskSet:
    """A model's tasks. A model with envs has every list filled, one entry per task; a model
    loaded without envs (to ``predict``) has names, spaces, layout and the saved normalisation
    statistics, and no envs or slots.

    :param names: the tasks' names, distinct.
    :param observation_spaces: each task's own observation space (what ``predict`` takes).
    :param action_spaces: each task's action space.
    :param input_space: the shared input every task's observation is put on (the policy's).
    :param layout: where each task's flattened observation sits in the shared input (``None``:
        the tasks already share one layout).
    :param info_keys: the step-info keys recorded per episode.
    :param raw_envs: each task's env as given, below the model's wrappers.
    :param envs: each task's env as the model steps it.
    :param slots: each task's training state (made by :meth:`make_slots`).
    :param detached_normalization: each task's normalisation statistics when there are no envs.
    """

    names: list[str]
    observation_spaces: list[spaces.Space]
    action_spaces: list[spaces.Space]
    input_space: spaces.Space | None
    layout: dict[str, tuple[int, int]] | None
    info_keys: list[str]
    raw_envs: list[VecEnv] = field(default_factory=list)
    envs: list[VecEnv] = field(default_factory=list)
    slots: list[TaskSlot] = field(default_factory=list)
    detached_normalization: list[NormalizationStatistics | None] = field(default_factory=list)

    @classmethod
    def build(
        cls,
        envs: Sequence[VecEnv | str],
        n_envs: int,
        seed: int | None,
        names: Sequence[str] | None,
        info_keys: Sequence[str] | None,
        wrap: Callable[[VecEnv, str, int | None, tuple[int, int] | None], VecEnv],
        task_ids: bool,
    ) -> TaskSet:
        """A model's tasks from the envs it is given: env ids made into ``n_envs`` copies (env ``j``
        of task ``k`` seeded ``seed + k * TASK_SEED_STRIDE + j``), names checked (default: the env
        ids), spaces checked, the shared input's layout, every env wrapped for the model.

        :param envs: one env (or env id) per task.
        :param n_envs: copies of an env id.
        :param seed: the model's seed.
        :param names: the tasks' names, or ``None`` for the env ids.
        :param info_keys: step-info keys recorded per episode, or ``None`` for those the envs declare.
        :param wrap: ``wrap(env, name, input_size, task_id)``, the env as the model steps it.
        :param task_ids: a one-hot task id appended to every observation (MTPPO's network).
        """
        user_envs = [as_vec_env(e, n_envs, None if seed is None else seed + k * TASK_SEED_STRIDE) for k, e in enumerate(envs)]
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
        wrapped = [wrap(env, names[k], size, (k, n) if task_ids else None) for k, env in enumerate(user_envs)]
        return cls(
            names=names,
            observation_spaces=observation_spaces,
            action_spaces=[e.action_space for e in wrapped],
            input_space=wrapped[0].observation_space if wrapped else None,
            layout=layout,
            info_keys=keys,
            raw_envs=raw_envs,
            envs=wrapped,
        )

    @classmethod
    def detached(cls, saved: Mapping[str, Any], normalization: list[NormalizationStatistics | None]) -> TaskSet:
        """The tasks of a model loaded without envs, from the attributes a file holds (:data:`SAVED_KEYS`).

        :param saved: the saved attributes.
        :param normalization: each task's saved normalisation statistics.
        """
        input_space = saved["task_observation_space"]
        n = len(saved["task_action_spaces"])
        layout = saved.get("observation_layout")  # SB3's JSON made its pairs lists
        return cls(
            names=list(saved["task_names"]),
            # Files from before per-task observation spaces: every task observed the shared space.
            observation_spaces=list(saved.get("task_observation_spaces", [input_space] * n)),
            action_spaces=list(saved["task_action_spaces"]),
            input_space=input_space,
            layout=None if layout is None else {name: tuple(span) for name, span in layout.items()},  # type: ignore[misc]
            info_keys=list(saved.get("episode_info_keys", [])),
            detached_normalization=normalization,
        )

    def saved_attributes(self) -> dict[str, Any]:
        """The task set as the attributes a saved file holds (:data:`SAVED_KEYS`)."""
        values = (self.names, self.observation_spaces, self.action_spaces, self.input_space, self.layout, self.info_keys)
        return {key: copy.copy(value) for key, value in zip(SAVED_KEYS, values)}

    def __len__(self) -> int:
        return len(self.action_spaces)

    def index(self, task: int | str) -> int:
        """The index of ``task``, given as an index or a name.

        :param task: task index or name.
        """
        return task_index(self.names, task)

    def seed(self, seed: int) -> None:
        """Seed every task's envs and action space (task ``k`` at ``seed + k * TASK_SEED_STRIDE``).

        :param seed: the model's seed.
        """
        for k, env in enumerate(self.envs):
            env.seed(seed + k * TASK_SEED_STRIDE)
            env.action_space.seed(seed + k * TASK_SEED_STRIDE)

    def raw_env(self, task: int | str) -> VecEnv | None:
        """The env of ``task`` as given, below the model's wrappers (``None`` without envs).

        :param task: task index or name.
        """
        index = self.index(task)
        return self.raw_envs[index] if self.raw_envs else None

    def make_slots(self, buffers: Sequence[RolloutBuffer]) -> None:
        """Every task's training state afresh, its rollouts going to ``buffers`` (one per task).

        :param buffers: the tasks' rollout buffers, in task order.
        """
        self.slots = [TaskSlot(env=env, rollout_buffer=buffer) for env, buffer in zip(self.envs, buffers)]

    def normalization(self, task: int | str) -> VecNormalize | NormalizationStatistics | None:
        """The normalisation of ``task``: its env's ``VecNormalize``, the saved statistics when there
        are no envs, or ``None`` without normalisation.

        :param task: task index or name.
        """
        index = self.index(task)
        if self.envs:
            return unwrap_vec_normalize(self.envs[index])
        return self.detached_normalization[index] if self.detached_normalization else None

    def add(self, env: VecEnv, name: str, input_size: int, wrap: Wrap, buffer: MakeBuffer) -> int:
        """Add a task: its layout in the shared input (which grows at its end when its observations
        are larger, every existing task padded onto it), its env wrapped, its slot; the index.

        :param env: the new task's env as given (spaces checked).
        :param name: its name, not yet in the set.
        :param input_size: the size of the input the model's network reads.
        :param wrap: the model's env wrapping.
        :param buffer: the model's rollout buffers.
        """
        names = [*self.names, name]
        observation_spaces = [*self.observation_spaces, env.observation_space]
        layout = input_layout(names, observation_spaces)
        size = None if layout is None else max(stop for _, stop in layout.values())
        if size is not None and size > input_size:
            # Larger observations: every existing task is padded onto the larger input (its
            # modules keep reading their own first entries).
            self._grow_input(size, wrap, buffer)
        elif size is not None and self.layout is None:
            # The existing tasks filled the input; the new one is padded onto it.
            size = input_size
        wrapped = wrap(env, name, size)
        assert self.input_space is not None
        if wrapped.observation_space.shape != self.input_space.shape:
            raise ValueError(
                f"task {name!r}: its input {wrapped.observation_space.shape} is not the model's {self.input_space.shape}"
            )
        self.names = names
        self.observation_spaces = observation_spaces
        self.layout = layout if layout is None else {n: layout[n] for n in names}
        self.raw_envs.append(below_model_wrappers(env))
        self.envs.append(wrapped)
        self.action_spaces = [*self.action_spaces, wrapped.action_space]
        self.slots.append(TaskSlot(env=wrapped, rollout_buffer=buffer(wrapped, self.input_space)))
        return len(self) - 1

    def _grow_input(self, size: int, wrap: Wrap, buffer: MakeBuffer) -> None:
        """Pad every task onto an input of ``size`` values: its env wrapped anew above the user's
        env, its normalisation statistics grown (the new entries are always zero, so they
        normalise to zero), its last observations padded, its buffer made for the new size."""
        for k, (env, slot) in enumerate(zip(self.envs, self.slots)):
            below, model_normalizer = _user_env(env)
            grown = wrap(below, self.names[k], size)
            if model_normalizer is not None:
                normalizer = unwrap_vec_normalize(grown)
                assert normalizer is not None and normalizer is not model_normalizer
                normalizer.obs_rms = _grown_statistics(model_normalizer.obs_rms, size)
                normalizer.ret_rms = copy.deepcopy(model_normalizer.ret_rms)
                normalizer.returns = model_normalizer.returns.copy()
                normalizer.training = model_normalizer.training
            if isinstance(env, VecEpisodeReturn) and isinstance(grown, VecEpisodeReturn):
                grown._sums[:] = env._sums
            if slot.last_obs is not None:
                padded = np.zeros((slot.last_obs.shape[0], size), dtype=slot.last_obs.dtype)
                padded[:, : slot.last_obs.shape[1]] = slot.last_obs
                slot.last_obs = padded
            self.envs[k] = slot.env = grown
        self.input_space = self.envs[0].observation_space
        for slot in self.slots:
            slot.rollout_buffer = buffer(slot.env, self.input_space)


def _user_env(env: VecEnv) -> tuple[VecEnv, VecNormalize | None]:
    """A task's env as the user gave it (below the model's padding and finite check), and the
    normaliser the model added above it (``None`` if it added none)."""
    model_normalizer = None
    while not isinstance(env, VecCheckFinite):
        if isinstance(env, VecNormalize):
            model_normalizer = env
        env = env.venv  # type: ignore[attr-defined]
    env = env.venv
    while isinstance(env, (VecPadObservation, VecFlattenObservation)):
        env = env.venv
    return env, model_normalizer


def _grown_statistics(rms: RunningMeanStd, size: int) -> RunningMeanStd:
    """``rms`` for ``size`` entries: its own first, then mean 0 and variance 1 (entries that stay
    zero; a zero normalises to zero whatever their variance becomes)."""
    grown = RunningMeanStd(shape=(size,))
    own = rms.mean.shape[0]
    grown.mean[:own], grown.var[:own], grown.count = rms.mean, rms.var, rms.count
    return FastRunningMeanStd.like(grown)
