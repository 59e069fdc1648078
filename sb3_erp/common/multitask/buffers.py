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

    def reset(self) -> None:
        super().reset()
        #: ``(step, env, terminal observation)`` of each truncated episode of this rollout, for an
        #: update that recomputes advantages (``MultiTaskPPO(recompute_advantages=True)`` records them).
        self.truncations: list[tuple[int, int, np.ndarray]] = []

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        last_values_np = last_values.clone().cpu().numpy().flatten()
        self.advantages = gae(
            self.rewards, self.values, self.episode_starts, last_values_np, dones, self.gamma, self.gae_lambda
        )
        self.returns = self.advantages + self.values


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> np.ndarray:
    """GAE advantages of a rollout, as SB3's ``RolloutBuffer.compute_returns_and_advantage``
    computes them (bit for bit; the returns are ``advantages + values``).

    :param rewards: ``(n_steps, n_envs)`` rewards (truncations' bootstrap values included).
    :param values: ``(n_steps, n_envs)`` value estimates of the observations the steps acted on.
    :param episode_starts: ``(n_steps, n_envs)`` whether each step's observation began an episode.
    :param last_values: ``(n_envs,)`` values of the observations after the last step.
    :param dones: ``(n_envs,)`` whether the last step ended an episode.
    :param gamma: discount factor.
    :param gae_lambda: GAE's lambda.
    """
    steps = len(rewards)
    next_non_terminal = np.empty_like(episode_starts)
    next_non_terminal[-1] = 1.0 - dones.astype(np.float32)
    next_non_terminal[:-1] = 1.0 - episode_starts[1:]
    next_values = np.empty_like(values)
    next_values[-1] = last_values
    next_values[:-1] = values[1:]
    delta = rewards + gamma * next_values * next_non_terminal - values
    decay = gamma * gae_lambda * next_non_terminal
    advantages = np.empty_like(values)
    last_gae_lam: np.ndarray | int = 0
    for step in range(steps - 1, -1, -1):
        last_gae_lam = delta[step] + decay[step] * last_gae_lam
        advantages[step] = last_gae_lam
    return advantages


def record_truncations(buffer: RolloutBuffer, infos: list[dict], dones: np.ndarray) -> None:
    """Note in ``buffer`` (a :class:`FastRolloutBuffer`) the truncated episodes of the step about
    to be added at its ``pos``, with their terminal observations, as ``collect_rollouts``
    bootstraps them (SB3 #633).

    :param buffer: the rollout's buffer, before the step's row is added.
    :param infos: the step's infos.
    :param dones: the step's dones.
    """
    for i in np.asarray(dones).nonzero()[0]:
        info = infos[i]
        if info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
            buffer.truncations.append((buffer.pos, int(i), np.asarray(info["terminal_observation"], dtype=np.float32)))
