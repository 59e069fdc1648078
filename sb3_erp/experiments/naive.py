"""The naive way to build the paper's loop from stock SB3: one PPO per task on gymnasium envs,
for the paper's reachers or any shipped task set.

Each iteration trains the selected task's PPO for one rollout (``learn(n_steps * n_envs)``) and
evaluates every other task with a ``predict`` loop of the same length (at every ``eval_every``-th
iteration, the config's, as ``MultiTaskPPO`` does). It is what a user would
write without sb3-erp, and the baseline that ``sb3-erp bench`` measures against.

For MTPPO (``SharedMlpPolicy``) the stock composition is :class:`NaiveMTPPO`: one PPO over all
tasks' envs at once (:class:`TaskConcatVecEnv`), each iteration a rollout of every task and one
update on them all.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_erp.experiments.config import DEFAULT_CONFIG, TrainConfig, load_config, policy_kwargs
from sb3_erp.experiments.run import make_envs, model_kwargs


class NaiveMultiTask:
    """One stock PPO (``MlpPolicy``) per task with a config's settings: by default the paper's
    (the reachers, [2, 2, 2] tanh, rl-zoo3's Reacher hyperparameters).

    :param seed: seed of the envs and models.
    :param n_envs: copies per task (the config's when a config is given).
    :param config: a :class:`sb3_erp.experiments.config.TrainConfig` (any shipped task set); default the paper's.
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
        self.eval_every = config.eval_every
        self.steps = 0
        self.iterations = 0

    def iteration(self) -> None:
        task = int(self.rng.integers(len(self.models)))
        model = self.models[task]
        model.learn(model.n_steps * model.n_envs, reset_num_timesteps=False)
        self.steps += model.n_steps * model.n_envs
        evaluate = self.iterations % self.eval_every == 0
        self.iterations += 1
        if not evaluate:
            return
        for k, (other, env) in enumerate(zip(self.models, self.envs)):
            if k == task:
                continue
            obs = self.obs[k]
            for _ in range(other.n_steps):
                action, _ = other.predict(obs)
                obs, _, _, _ = env.step(action)
            self.obs[k] = obs
            self.steps += other.n_steps * env.num_envs


class TaskConcatVecEnv(VecEnv):
    """Every task's VecEnv as one, the way a stock-SB3 user would feed MTPPO to one ``PPO``:
    observations flattened, zero-padded to the widest task's and followed by a one-hot task id;
    one action space for all (a Box of the widest task's size, each task reading its first
    columns; or a Discrete of the largest ``n``, each task's action clipped to its own ``n``).

    :param envs: the tasks' VecEnvs (flat Box observations; all Box or all Discrete actions).
    """

    def __init__(self, envs: list[VecEnv]) -> None:
        self.envs = envs
        self.sizes = [int(np.prod(e.observation_space.shape)) for e in envs]
        self.counts = [e.num_envs for e in envs]
        self.starts = np.cumsum([0, *self.counts]).tolist()
        self.width = max(self.sizes)
        n_tasks = len(envs)
        action_spaces = [e.action_space for e in envs]
        if all(isinstance(s, spaces.Discrete) for s in action_spaces):
            action_space: spaces.Space = spaces.Discrete(max(int(s.n) for s in action_spaces))
        elif all(isinstance(s, spaces.Box) for s in action_spaces):
            dim = max(s.shape[0] for s in action_spaces)
            action_space = spaces.Box(-1.0, 1.0, (dim,), dtype=np.float32)
        else:
            raise TypeError("TaskConcatVecEnv needs all-Box or all-Discrete action spaces")
        observation_space = spaces.Box(-np.inf, np.inf, (self.width + n_tasks,), dtype=np.float32)
        self.render_mode = None
        super().__init__(sum(self.counts), observation_space, action_space)
        self._actions: np.ndarray | None = None

    def _pad(self, task: int, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
        out = np.zeros((len(obs), self.width + len(self.envs)), dtype=np.float32)
        out[:, : obs.shape[1]] = obs
        out[:, self.width + task] = 1.0
        return out

    def reset(self) -> np.ndarray:
        return np.concatenate([self._pad(k, e.reset()) for k, e in enumerate(self.envs)])

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        assert self._actions is not None
        results = []
        for k, env in enumerate(self.envs):
            part = self._actions[self.starts[k] : self.starts[k + 1]]
            space = env.action_space
            if isinstance(space, spaces.Discrete):
                part = np.minimum(part, int(space.n) - 1)
            else:
                part = part[:, : space.shape[0]]
            env.step_async(part)
        for k, env in enumerate(self.envs):
            obs, rewards, dones, infos = env.step_wait()
            for info in infos:
                if "terminal_observation" in info:
                    info["terminal_observation"] = self._pad(k, info["terminal_observation"][None])[0]
            results.append((self._pad(k, obs), rewards, dones, infos))
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        return obs, rewards, dones, [info for r in results for info in r[3]]

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self, attr_name, None) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        raise AttributeError("TaskConcatVecEnv does not set attributes per env")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        raise AttributeError("TaskConcatVecEnv has no per-env methods")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        from stable_baselines3.common.monitor import Monitor

        # Every task env is Monitor-wrapped (make_vec_env): SB3 then reads its episode infos.
        return [wrapper_class is Monitor for _ in self._get_indices(indices)]


class NaiveMTPPO:
    """MTPPO from stock SB3: one ``PPO("MlpPolicy")`` over :class:`TaskConcatVecEnv` of every
    task's gymnasium envs (one ``VecNormalize`` over all of them when the config normalises).
    Each iteration is one ``learn`` of a rollout of every task and one PPO update on them all:
    the work of one :class:`~sb3_erp.MTPPO` iteration.

    :param config: a :class:`sb3_erp.experiments.config.TrainConfig` whose policy is ``SharedMlpPolicy``.
    :param envs: the tasks' envs, if not the config's (gymnasium stacks, as a user would make them).
    """

    def __init__(self, config: TrainConfig, envs: list | None = None) -> None:
        kwargs = model_kwargs(config)
        envs = make_envs(config, vectorized=False) if envs is None else envs
        joint: VecEnv = TaskConcatVecEnv(envs)
        self.env = VecNormalize(joint, gamma=config.gamma) if config.normalize else joint
        ppo_keys = ("n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "learning_rate", "clip_range")
        ppo_keys += ("ent_coef", "vf_coef", "max_grad_norm")
        self.model = PPO(
            "MlpPolicy",
            self.env,
            policy_kwargs=policy_kwargs(config),
            seed=config.seed,
            **{key: kwargs[key] for key in ppo_keys},
        )
        self.steps = 0

    def iteration(self) -> None:
        n = self.model.n_steps * self.env.num_envs
        self.model.learn(n, reset_num_timesteps=False)
        self.steps += n
