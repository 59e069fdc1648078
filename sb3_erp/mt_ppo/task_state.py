"""Where a task's training state lives (its slot) and the views the fused rollouts advance it through."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.vec_env import VecEnv


@dataclass
class TaskSlot:
    """One task's training state: the only place it is kept (``task_context`` lends it to SB3's attributes for a call)."""

    env: VecEnv
    rollout_buffer: RolloutBuffer
    last_obs: np.ndarray | None = None
    last_episode_starts: np.ndarray | None = None
    ep_info_buffer: deque = field(default_factory=deque)
    ep_success_buffer: deque = field(default_factory=deque)


class SlotStream:
    """A task's slot as a :class:`TaskStream`: what a fused rollout advances is the slot's."""

    def __init__(self, slot: TaskSlot, record_episodes: Callable[[list[dict[str, Any]], np.ndarray], None]) -> None:
        self.slot, self.env, self.rollout_buffer, self.record_episodes = slot, slot.env, slot.rollout_buffer, record_episodes

    @property
    def last_obs(self) -> Any:
        return self.slot.last_obs

    @last_obs.setter
    def last_obs(self, value: Any) -> None:
        self.slot.last_obs = value

    @property
    def last_episode_starts(self) -> Any:
        return self.slot.last_episode_starts

    @last_episode_starts.setter
    def last_episode_starts(self, value: Any) -> None:
        self.slot.last_episode_starts = value


class BoundStream:
    """The task in context as a :class:`TaskStream`: its state is the algorithm's SB3 attributes."""

    def __init__(self, algorithm: Any, env: VecEnv, rollout_buffer: RolloutBuffer) -> None:
        self.algorithm, self.env, self.rollout_buffer = algorithm, env, rollout_buffer
        self.record_episodes = algorithm._update_info_buffer

    @property
    def last_obs(self) -> Any:
        return self.algorithm._last_obs

    @last_obs.setter
    def last_obs(self, value: Any) -> None:
        self.algorithm._last_obs = value

    @property
    def last_episode_starts(self) -> Any:
        return self.algorithm._last_episode_starts

    @last_episode_starts.setter
    def last_episode_starts(self, value: Any) -> None:
        self.algorithm._last_episode_starts = value
