"""Where a task's training state lives (its slot) and the views the fused rollouts advance it through."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize


def task_buffer(model: Any, env: VecEnv) -> RolloutBuffer:
    """A rollout buffer for one task's ``env`` on ``model``'s input, of the model's buffer class."""
    return model.rollout_buffer_class(
        model.n_steps,
        model.observation_space,
        env.action_space,
        device=model.device,
        gamma=model.gamma,
        gae_lambda=model.gae_lambda,
        n_envs=env.num_envs,
        **model.rollout_buffer_kwargs,
    )


def reset_slots(slots: list[TaskSlot], start_over: bool, window: int) -> None:
    """What SB3's ``_setup_learn`` does for its env, for each task in ``slots``: reset its env
    when starting over or when never reset, and its episode buffers (of ``window`` episodes)."""
    for slot in slots:
        if start_over or slot.last_obs is None:
            slot.last_obs = slot.env.reset()
            slot.last_episode_starts = np.ones((slot.env.num_envs,), dtype=bool)
        if start_over or not slot.ep_info_buffer.maxlen:
            slot.ep_info_buffer = deque(maxlen=window)
            slot.ep_success_buffer = deque(maxlen=window)


@dataclass
class TaskSlot:
    """One task's training state: the only place it is kept (``task_context`` lends it to SB3's attributes for a call)."""

    env: VecEnv
    rollout_buffer: RolloutBuffer
    last_obs: np.ndarray | None = None
    last_episode_starts: np.ndarray | None = None
    ep_info_buffer: deque = field(default_factory=deque)
    ep_success_buffer: deque = field(default_factory=deque)


class StateView:
    """A :class:`~sb3_erp.mt_ppo.fused.rollout.TaskStream` whose last observations and episode
    starts are two attributes of where the task's state is kept, so that what a fused rollout
    advances is there at every step.

    :param owner: the holder of the state (a :class:`TaskSlot`, or the algorithm for the task in context).
    :param obs_attr: the owner's attribute of the last observations.
    :param starts_attr: the owner's attribute of the last episode starts.
    :param env: the task's env.
    :param rollout_buffer: the task's buffer.
    :param record_episodes: records a step's finished episodes for the task.
    """

    def __init__(
        self,
        owner: Any,
        obs_attr: str,
        starts_attr: str,
        env: VecEnv,
        rollout_buffer: RolloutBuffer,
        record_episodes: Callable[[list[dict[str, Any]], np.ndarray], None],
    ) -> None:
        self._owner, self._obs_attr, self._starts_attr = owner, obs_attr, starts_attr
        self.env, self.rollout_buffer, self.record_episodes = env, rollout_buffer, record_episodes

    @classmethod
    def of_slot(cls, slot: TaskSlot, record_episodes: Callable[[list[dict[str, Any]], np.ndarray], None]) -> StateView:
        """An evaluated task's view: its slot."""
        return cls(slot, "last_obs", "last_episode_starts", slot.env, slot.rollout_buffer, record_episodes)

    @classmethod
    def of_algorithm(cls, algorithm: Any, env: VecEnv, rollout_buffer: RolloutBuffer) -> StateView:
        """The task in context's view: the algorithm's SB3 attributes."""
        return cls(algorithm, "_last_obs", "_last_episode_starts", env, rollout_buffer, algorithm._update_info_buffer)

    @property
    def last_obs(self) -> Any:
        return getattr(self._owner, self._obs_attr)

    @last_obs.setter
    def last_obs(self, value: Any) -> None:
        setattr(self._owner, self._obs_attr, value)

    @property
    def last_episode_starts(self) -> Any:
        return getattr(self._owner, self._starts_attr)

    @last_episode_starts.setter
    def last_episode_starts(self, value: Any) -> None:
        setattr(self._owner, self._starts_attr, value)


@contextmanager
def lend_slot(model: Any, index: int) -> Iterator[None]:
    """Lend task ``index``'s slot to ``model``'s SB3 attributes (``env``, ``n_envs``,
    ``action_space``, ``rollout_buffer``, ``_last_obs``, episode buffers) and select its head;
    take back what the calls inside advanced (see ``task_context``)."""
    if model._bound_task is not None:
        raise RuntimeError(f"task {model._bound_task}'s context is open: task contexts do not nest")
    slot = model._slots[index]
    model._bound_task = index
    model.env, model._vec_normalize_env = slot.env, unwrap_vec_normalize(slot.env)
    model.rollout_buffer = slot.rollout_buffer
    model._last_obs, model._last_episode_starts = slot.last_obs, slot.last_episode_starts
    model.ep_info_buffer, model.ep_success_buffer = slot.ep_info_buffer, slot.ep_success_buffer
    model.action_space, model.n_envs = slot.env.action_space, slot.env.num_envs
    model.policy.set_task(index)
    try:
        yield
    finally:
        slot.last_obs, slot.last_episode_starts = model._last_obs, model._last_episode_starts
        slot.ep_info_buffer, slot.ep_success_buffer = model.ep_info_buffer, model.ep_success_buffer
        model._bound_task = None
