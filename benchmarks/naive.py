"""The naive way to build the paper's loop from stock SB3: one PPO per task on gymnasium envs,
for the paper's reachers or any shipped task set.

Each iteration trains the selected task's PPO for one rollout (``learn(n_steps * n_envs)``) and
evaluates every other task with a ``predict`` loop of the same length. It is what a user would
write without sb3-erp, and the baseline that ``sb3-erp bench`` measures against.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from sb3_erp.config import DEFAULT_CONFIG, TrainConfig, load_config, policy_kwargs
from sb3_erp.run import make_envs, model_kwargs


class NaiveMultiTask:
    """One stock PPO (``MlpPolicy``) per task with a config's settings: by default the paper's
    (the reachers, [2, 2, 2] tanh, rl-zoo3's Reacher hyperparameters).

    :param seed: seed of the envs and models.
    :param n_envs: copies per task (the config's when a config is given).
    :param config: a :class:`sb3_erp.config.TrainConfig` (any shipped task set); default the paper's.
    :param envs: the tasks' envs, if not the config's (gymnasium stacks, as a user would make them).
    """

    def __init__(self, seed: int = 0, n_envs: int = 8, config: TrainConfig | None = None, envs: list | None = None) -> None:
        if config is None:
            config = load_config(DEFAULT_CONFIG, "erp-bpnn", {"n_envs": n_envs, "seed": seed})
        kwargs = model_kwargs(config)
        envs = make_envs(config, vectorized=False) if envs is None else envs
        self.envs = [VecNormalize(e, gamma=config.gamma) if config.normalize else e for e in envs]
        ppo_keys = ("n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "learning_rate", "clip_range")
        ppo_keys += ("ent_coef", "vf_coef", "max_grad_norm")
        self.models = [
            PPO(
                "MlpPolicy",
                env,
                policy_kwargs=policy_kwargs(config),
                seed=config.seed + k,
                **{key: kwargs[key] for key in ppo_keys},
            )
            for k, env in enumerate(self.envs)
        ]
        self.obs = [env.reset() for env in self.envs]
        self.rng = np.random.default_rng(config.seed)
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
