"""SB3's own loops as a backend of the multi-task algorithms: SB3's ``collect_rollouts`` on one
task's slot, and SB3's ``PPO.train`` on a given buffer.

SB3's ``OnPolicyAlgorithm.collect_rollouts`` reads and advances the algorithm's ``_last_obs``
and ``_last_episode_starts`` and records episodes into its ``ep_info_buffer``; a multi-task
algorithm keeps those per task (:class:`~sb3_erp.mt_ppo.task_state.TaskSlot`), so this loop is
SB3's with the slot in their place (as sb3-contrib's ``RecurrentPPO`` runs SB3's loop with its
LSTM states passed explicitly). The other backend, :class:`~sb3_erp.mt_ppo.fused.engine.FusedBackend`,
is the same loops with the policy's forward, backward and Adam in numpy; the algorithm chooses
one of the two once per ``learn()`` (:func:`choose_backend`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import obs_as_tensor

from sb3_erp.mt_ppo.task_state import StepRecorder, TaskSlot

if TYPE_CHECKING:
    from stable_baselines3 import PPO

    from sb3_erp.mt_ppo.fused.engine import FusedBackend


class Backend(Protocol):
    """What runs a multi-task algorithm's rollouts and updates (:class:`SB3Backend` or
    :class:`~sb3_erp.mt_ppo.fused.engine.FusedBackend`)."""

    #: ``"sb3"`` or ``"fused"``.
    name: str
    #: Why SB3's loops run and not the fused ones (``None`` for the fused backend).
    reason: str | None

    def collect(
        self, algorithm: Any, slot: TaskSlot, record: StepRecorder, callback: BaseCallback, n_rollout_steps: int
    ) -> bool:
        """One rollout of ``slot``'s task (see :func:`collect_task_rollout`)."""

    def train(self, algorithm: Any, rollout_buffer: RolloutBuffer, action_space: spaces.Space) -> None:
        """One PPO update of the task the policy selected on ``rollout_buffer``."""

    def train_joint(self, algorithm: Any, rollout_buffer: RolloutBuffer, action_space: spaces.Space) -> None:
        """One PPO update of a shared network on the joint ``rollout_buffer`` (MTPPO)."""


class SB3Backend:
    """SB3's loops: :func:`collect_task_rollout` and SB3's own ``PPO.train``.

    :param reason: why the algorithm runs these and not the fused ones (``"fused=False"``, or what
        of its policy or training the fused ones do not reproduce).
    """

    name = "sb3"

    def __init__(self, reason: str) -> None:
        self.reason = reason

    def collect(
        self, algorithm: Any, slot: TaskSlot, record: StepRecorder, callback: BaseCallback, n_rollout_steps: int
    ) -> bool:
        """:func:`collect_task_rollout`.

        :param algorithm: the algorithm.
        :param slot: the task's state.
        :param record: records each step's finished episodes.
        :param callback: the callbacks.
        :param n_rollout_steps: steps per env.
        """
        return collect_task_rollout(algorithm, slot, record, callback, n_rollout_steps)

    def train(self, algorithm: Any, rollout_buffer: RolloutBuffer, action_space: spaces.Space) -> None:
        """SB3's own ``PPO.train`` on ``rollout_buffer``: it takes no arguments and reads the
        buffer and the action space from the algorithm, so those two are set for this call only
        (the one place a task's buffer sits in an SB3 attribute).

        :param algorithm: the algorithm.
        :param rollout_buffer: the buffer to train on.
        :param action_space: its actions' space.
        """
        from stable_baselines3 import PPO

        own = algorithm.rollout_buffer, algorithm.action_space
        algorithm.rollout_buffer, algorithm.action_space = rollout_buffer, action_space
        try:
            PPO.train(algorithm)
        finally:
            algorithm.rollout_buffer, algorithm.action_space = own

    train_joint = train


def choose_backend(algorithm: Any, fused: FusedBackend, reason: str | None) -> Backend:
    """The backend of ``algorithm``'s next rollouts and updates: ``fused`` unless the algorithm
    asked for SB3's (``fused=False``) or ``reason`` says why the fused one cannot run them (then
    the log says so), set to the layouts the algorithm's evaluation needs.

    :param algorithm: the algorithm.
    :param fused: its fused backend (layouts cached across calls).
    :param reason: why the fused backend cannot run this policy, or ``None``.
    """
    if not algorithm.fused:
        return SB3Backend("fused=False")
    if reason is not None:
        algorithm.logger.log(f"{type(algorithm).__name__}: SB3's rollouts and updates, not the fused ones: {reason}")
        return SB3Backend(reason)
    fused.canonical = bool(getattr(algorithm, "batched_evaluation", False))
    return fused


def collect_task_rollout(
    algorithm: PPO, slot: TaskSlot, record: StepRecorder, callback: BaseCallback, n_rollout_steps: int
) -> bool:
    """``OnPolicyAlgorithm.collect_rollouts`` on ``slot``: ``n_rollout_steps`` steps of its env
    into its rollout buffer with ``algorithm``'s policy (on the task it selected), advancing the
    slot's last observations and episode starts.

    :param algorithm: the algorithm (what callbacks see as ``self``; its ``num_timesteps`` counts the steps).
    :param slot: the task's state.
    :param record: records each step's finished episodes.
    :param callback: the callbacks, called as SB3 calls them.
    :param n_rollout_steps: steps per env.
    :return: ``False`` if a callback stopped the rollout.
    """
    assert slot.last_obs is not None, "No previous observation was provided"
    policy, env, rollout_buffer = algorithm.policy, slot.env, slot.rollout_buffer
    action_space = env.action_space
    policy.set_training_mode(False)
    n_steps = 0
    rollout_buffer.reset()
    if algorithm.use_sde:
        policy.reset_noise(env.num_envs)
    callback.on_rollout_start()
    new_obs = dones = None
    while n_steps < n_rollout_steps:
        if algorithm.use_sde and algorithm.sde_sample_freq > 0 and n_steps % algorithm.sde_sample_freq == 0:
            policy.reset_noise(env.num_envs)
        with th.no_grad():
            obs_tensor = obs_as_tensor(slot.last_obs, algorithm.device)  # type: ignore[arg-type]
            actions, values, log_probs = policy(obs_tensor)
        actions = actions.cpu().numpy()
        clipped_actions = actions
        if isinstance(action_space, spaces.Box):
            if policy.squash_output:
                clipped_actions = policy.unscale_action(clipped_actions)
            else:
                clipped_actions = np.clip(actions, action_space.low, action_space.high)
        new_obs, rewards, dones, infos = env.step(clipped_actions)
        algorithm.num_timesteps += env.num_envs
        callback.update_locals({**locals(), "self": algorithm})
        if not callback.on_step():
            return False
        record(infos, dones)
        n_steps += 1
        if isinstance(action_space, spaces.Discrete):
            actions = actions.reshape(-1, 1)
        for idx, done in enumerate(dones):  # timeouts bootstrap with the value function (SB3 #633)
            if done and infos[idx].get("terminal_observation") is not None and infos[idx].get("TimeLimit.truncated", False):
                terminal_obs = policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                with th.no_grad():
                    terminal_value = policy.predict_values(terminal_obs)[0]  # type: ignore[arg-type]
                rewards[idx] += algorithm.gamma * terminal_value
        rollout_buffer.add(slot.last_obs, actions, rewards, slot.last_episode_starts, values, log_probs)  # type: ignore[arg-type]
        slot.last_obs, slot.last_episode_starts = new_obs, dones
    with th.no_grad():
        values = policy.predict_values(obs_as_tensor(new_obs, algorithm.device))  # type: ignore[arg-type]
    rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)  # type: ignore[arg-type]
    callback.update_locals({**locals(), "self": algorithm})
    callback.on_rollout_end()
    return True
