"""The naive way to build the paper's loop from stock SB3: one PPO per task on gymnasium envs.

Each iteration trains the selected task's PPO for one rollout (``learn(n_steps * n_envs)``) and
evaluates every other task with a ``predict`` loop of the same length. It is what a user would
write without sb3-erp, and the baseline that ``sb3-erp bench`` measures against.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from sb3_erp.envs import make_reacher_tasks


class NaiveMultiTask:
    """One stock PPO (``MlpPolicy`` [2, 2, 2], tanh) per reacher, with the paper's PPO settings.

    :param seed: seed of the envs and models.
    :param n_envs: copies per task.
    """

    def __init__(self, seed: int = 0, n_envs: int = 8) -> None:
        self.envs = [VecNormalize(e, gamma=0.9) for e in make_reacher_tasks(n_envs=n_envs, seed=seed, vectorized=False)]
        self.models = [
            PPO(
                "MlpPolicy",
                env,
                n_steps=100,
                batch_size=32,
                n_epochs=5,
                gamma=0.9,
                gae_lambda=1.0,
                learning_rate=1.04019e-4,
                clip_range=0.3,
                ent_coef=7.52585e-08,
                vf_coef=0.950368,
                max_grad_norm=0.9,
                policy_kwargs=dict(net_arch=[2, 2, 2], activation_fn=th.nn.Tanh),
                seed=seed + k,
            )
            for k, env in enumerate(self.envs)
        ]
        self.obs = [env.reset() for env in self.envs]
        self.rng = np.random.default_rng(seed)
        self.steps = 0

    def iteration(self) -> None:
        task = int(self.rng.integers(len(self.models)))
        model = self.models[task]
        model.learn(model.n_steps * model.n_envs, reset_num_timesteps=False)
        self.steps += model.n_steps * model.n_envs
        for k, (other, env) in enumerate(zip(self.models, self.envs)):
            if k == task:
                continue
            obs = self.obs[k]
            for _ in range(other.n_steps):
                action, _ = other.predict(obs)
                obs, _, _, _ = env.step(action)
            self.obs[k] = obs
            self.steps += other.n_steps * env.num_envs
