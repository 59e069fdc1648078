"""Where a task's training state lives (its slot), passed to the calls that read or advance it."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.vec_env import VecEnv

#: Records a step's finished episodes, ``record(infos, dones)``, after the callbacks' ``on_step``
#: (where SB3's ``collect_rollouts`` calls ``_update_info_buffer``).
StepRecorder = Callable[[list[dict[str, Any]], np.ndarray], None]


def task_buffer(model: Any, env: VecEnv, input_space: spaces.Space | None = None) -> RolloutBuffer:
    """A rollout buffer for one task's ``env``, of ``model``'s buffer class.

    :param model: the model (buffer class, ``n_steps``, device, discount).
    :param env: the task's env as the model steps it.
    :param input_space: the observations' space (default: the model's).
    """
    return model.rollout_buffer_class(
        model.n_steps,
        model.observation_space if input_space is None else input_space,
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
    """One task's training state, the only place it is kept: the rollouts (SB3's and the fused
    ones) and the updates are given the slot and read and advance it there, as RecurrentPPO's
    are given their LSTM states; SB3's ``_last_obs``, ``rollout_buffer`` and episode buffers of the
    algorithm are not a task's.

    :param env: the task's env (the model's wrappers included).
    :param rollout_buffer: its rollout buffer.
    :param last_obs: the observations its next step acts on (SB3's ``_last_obs``).
    :param last_episode_starts: whether each env's last step began an episode.
    :param ep_info_buffer: its last episodes' ``Monitor`` infos (SB3's ``ep_info_buffer``).
    :param ep_success_buffer: its last episodes' successes (SB3's ``ep_success_buffer``).
    """

    env: VecEnv
    rollout_buffer: RolloutBuffer
    last_obs: np.ndarray | None = None
    last_episode_starts: np.ndarray | None = None
    ep_info_buffer: deque = field(default_factory=deque)
    ep_success_buffer: deque = field(default_factory=deque)
