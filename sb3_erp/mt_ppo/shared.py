"""MTPPO's iteration (``SharedMlpPolicy``): a rollout of every task, then one PPO update on the
union of their buffers, as garage's and Meta-World's multi-task PPO baseline."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.preprocessing import get_action_dim

from sb3_erp.mt_ppo.fused.shared_update import FusedSharedUpdate
from sb3_erp.mt_ppo.ppo_update import TaskRollout, UpdateOptions
from sb3_erp.mt_ppo.record import MAIN, IterationRecord, new_record


class JointUpdate(PPO):
    """The MTPPO half of :class:`~sb3_erp.MultiTaskPPO` (one of its base classes), used when the
    policy has a one-hot task id in its input (``SharedMlpPolicy``)."""

    _fused_shared: FusedSharedUpdate
    _fused_train: Callable[..., None]
    _options_update: Callable[[list[TaskRollout]], None]
    _needs_options_update: Callable[[], bool]
    update_options: UpdateOptions

    def _run_shared_iteration(self, callback: BaseCallback) -> IterationRecord | None:
        """MTPPO's iteration: a rollout of every task, then one PPO update on all of them."""
        self._requested_task = None
        stats: list[dict[str, float | None] | None] = [None] * self.n_tasks
        for task in range(self.n_tasks):
            stats[task] = self._rollout(task, callback)
            if stats[task] is None:
                return None
        self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
        self._train_on_every_task()
        self.iteration += 1
        return new_record(self, MAIN, None, stats)  # task None: every task

    def _train_on_every_task(self) -> None:
        """One PPO update (SB3's ``PPO.train``) on the union of every task's rollout buffer.

        The buffers are concatenated into one, actions padded to the widest task's (the policy
        reads each sample's own columns, routed by its one-hot task id), so minibatches mix tasks.
        """
        if self._needs_options_update():
            self._options_update(
                [TaskRollout(k, s.rollout_buffer, s.last_obs, s.last_episode_starts) for k, s in enumerate(self._slots)]  # type: ignore[arg-type]
            )
            return
        buffers = [slot.rollout_buffer for slot in self._slots]
        width = max(get_action_dim(space) for space in self.task_action_spaces)
        rows = sum(b.buffer_size * b.n_envs for b in buffers)
        padded = spaces.Box(-np.inf, np.inf, (width,), dtype=np.float32)
        joint = RolloutBuffer(
            rows, self.observation_space, padded, device=self.device, gamma=self.gamma, gae_lambda=self.gae_lambda
        )
        start = 0
        for buffer in buffers:
            n = buffer.buffer_size * buffer.n_envs
            part = slice(start, start + n)
            joint.observations[part, 0] = buffer.observations.reshape(n, -1)
            joint.actions[part, 0, : buffer.action_dim] = buffer.actions.reshape(n, -1)
            for name in ("rewards", "returns", "episode_starts", "values", "log_probs", "advantages"):
                getattr(joint, name)[part, 0] = getattr(buffer, name).reshape(n)
            start += n
        joint.pos, joint.full = rows, True
        if self._use_fused():
            self._fused_train(self._fused_shared.train, joint)
            return
        bound = self.rollout_buffer, self.action_space
        self.rollout_buffer, self.action_space = joint, padded  # what SB3's PPO.train reads, for this call
        try:
            PPO.train(self)
        finally:
            self.rollout_buffer, self.action_space = bound
