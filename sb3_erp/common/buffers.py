"""A rollout buffer whose advantage computation costs a fifth of SB3's, with SB3's results."""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer


class FastRolloutBuffer(RolloutBuffer):
    """SB3's ``RolloutBuffer`` with GAE computed bit for bit as SB3 computes it, in fewer numpy calls.

    SB3's backward loop makes about ten numpy calls per step on ``n_envs``-long rows; all but the
    recurrence itself are elementwise, so they are made here once on the whole buffer (the same
    operations on every element, in the same order, hence the same floats), leaving two per step.
    ``tests/test_vec_env.py`` compares it with SB3's.
    """

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        last_values_np = last_values.clone().cpu().numpy().flatten()
        next_non_terminal = np.empty_like(self.episode_starts)
        next_non_terminal[-1] = 1.0 - dones.astype(np.float32)
        next_non_terminal[:-1] = 1.0 - self.episode_starts[1:]
        next_values = np.empty_like(self.values)
        next_values[-1] = last_values_np
        next_values[:-1] = self.values[1:]
        delta = self.rewards + self.gamma * next_values * next_non_terminal - self.values
        decay = self.gamma * self.gae_lambda * next_non_terminal
        last_gae_lam: np.ndarray | int = 0
        for step in range(self.buffer_size - 1, -1, -1):
            last_gae_lam = delta[step] + decay[step] * last_gae_lam
            self.advantages[step] = last_gae_lam
        self.returns = self.advantages + self.values
