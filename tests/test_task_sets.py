"""Any task set: observations of other sizes and kinds, every SB3 action space, success."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import (
    BernoulliDistribution,
    CategoricalDistribution,
    DiagGaussianDistribution,
    MultiCategoricalDistribution,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_erp import MultiTaskPPO, ScriptedTaskCallback
from sb3_erp.common.multitask.observations import flatten_batch
from sb3_erp.experiments.metrics import MetricsCallback, read_metrics
from tests.test_mt_ppo import StopAfter

ACTIONS = {
    "box": spaces.Box(-1, 1, (2,), dtype=np.float32),
    "discrete": spaces.Discrete(3),
    "multidiscrete": spaces.MultiDiscrete([2, 3]),
    "multibinary": spaces.MultiBinary(3),
    "dict": spaces.Dict({"a": spaces.Discrete(2)}),
}


class ToyEnv(gym.Env):
    """A 10-step task with a given action space: the reward is higher the closer a fixed function
    of the action is to a target the observation shows; ``is_success`` at the end if it got close."""

    def __init__(self, action_space="box", observation="box", size=3, success=False):
        self.action_space = ACTIONS[action_space]
        self.kind = observation
        self.size = size
        self.success = success
        if observation == "dict":
            self.observation_space = spaces.Dict(
                {"pos": spaces.Box(-1, 1, (size,), dtype=np.float32), "mode": spaces.Discrete(3)}
            )
        else:
            self.observation_space = spaces.Box(-1, 1, (size,), dtype=np.float32)

    def _obs(self):
        values = np.full(self.size, self.target, dtype=np.float32)
        return {"pos": values, "mode": int(self.t % 3)} if self.kind == "dict" else values

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.target, self.total = 0, float(self.np_random.uniform(-1, 1)), 0.0
        return self._obs(), {}

    def step(self, action):
        value = float(np.mean(np.asarray(action, dtype=np.float64)))
        reward = -abs(value - self.target)
        self.t += 1
        self.total += reward
        done = self.t >= 10
        info = {"is_success": self.total > -5.0} if (done and self.success) else {}
        return self._obs(), reward, False, done, info


class ImageEnv(ToyEnv):
    def __init__(self):
        super().__init__()
        self.observation_space = spaces.Box(0, 255, (16, 16, 3), dtype=np.uint8)


def _toy(action_space, observation="box", size=3, success=False, seed=0):
    kwargs = {"action_space": action_space, "observation": observation, "size": size, "success": success}
    return make_vec_env(ToyEnv, n_envs=2, seed=seed, env_kwargs=kwargs)


def _mixed(seed=0, **kwargs):
    envs = [
        _toy("box", size=3, seed=seed),
        make_vec_env("CartPole-v1", n_envs=2, seed=seed + 1),
        _toy("multidiscrete", observation="dict", size=2, seed=seed + 2),
        _toy("multibinary", size=5, seed=seed + 3),
    ]
    names = ["box", "cartpole", "multidiscrete", "multibinary"]
    return MultiTaskPPO("BPNNPolicy", envs, task_names=names, jumpstart_iterations=1, n_steps=20, batch_size=20, **kwargs)


def _raw_obs(model, task, n=4, seed=5):
    env = model.task_raw_env(task)
    env.seed(seed)
    obs = env.reset()
    return obs


def test_mixed_action_spaces_train_save_load_and_predict(tmp_path):
    model = _mixed(seed=0)
    dists = [type(d) for d in model.policy.action_dists]
    assert dists == [DiagGaussianDistribution, CategoricalDistribution, MultiCategoricalDistribution, BernoulliDistribution]
    model.learn(10**9, callback=[ScriptedTaskCallback([1, 2, 3, 0]), StopAfter(8)])
    assert [r["task"] for r in model.history] == [0, 1, 2, 3, 1, 2, 3, 0]
    expected = {}
    for task, space in enumerate(model.task_action_spaces):
        obs = _raw_obs(model, task)
        actions, _ = model.predict(obs, task=task, deterministic=True)
        assert all(space.contains(np.asarray(a, dtype=space.dtype)) for a in actions), (space, actions)
        expected[task] = (obs, actions)
    model.save(tmp_path / "mixed.zip")
    for loaded in (
        MultiTaskPPO.load(tmp_path / "mixed.zip"),
        MultiTaskPPO.load(tmp_path / "mixed.zip", envs=_mixed(9).tasks.raw_envs),
    ):
        for task, (obs, actions) in expected.items():
            np.testing.assert_array_equal(loaded.predict(obs, task=task, deterministic=True)[0], actions)
    # And a checkpoint continues training (envs that cannot save their state are reset).
    model.save_checkpoint(tmp_path / "mixed.ckpt")
    resumed = MultiTaskPPO.load_checkpoint(tmp_path / "mixed.ckpt", envs=_mixed(0).tasks.raw_envs)
    assert all(slot.last_obs is None for slot in map(resumed.task_state, range(resumed.n_tasks)))
    resumed.learn(10**9, callback=[ScriptedTaskCallback([2]), StopAfter(10)], reset_num_timesteps=False)
    assert [r["task"] for r in resumed.history][-2:] == [1, 2]  # the request saved with it, then the new script


def test_only_the_trained_tasks_module_moves_with_discrete_heads():
    model = _mixed(seed=1)
    model.learn(10**9, callback=[ScriptedTaskCallback([2]), StopAfter(4)])
    before = {n: p.detach().clone() for n, p in model.policy.named_parameters()}
    model.learn(10**9, callback=[ScriptedTaskCallback([2]), StopAfter(6)], reset_num_timesteps=False)
    moved = {n for n, p in model.policy.named_parameters() if not th.equal(p, before[n])}
    assert moved and all(".task_modules.2." in n for n in moved), moved


def test_padding_puts_each_task_first_and_zeros_after(tmp_path):
    model = _mixed(seed=2)
    assert model.observation_layout == {"box": (0, 3), "cartpole": (0, 4), "multidiscrete": (0, 5), "multibinary": (0, 5)}
    assert model.task_observation_space.shape == (5,)
    # What reaches every module: the task's values first, zeros after (before normalisation).
    box = model.task_envs[0].venv.venv.venv  # VecPadObservation under the finite check and normalisation
    padded = box.reset()
    assert padded.shape == (2, 5) and np.all(padded[:, 3:] == 0)
    raw = model.task_raw_env(2).reset()
    flat = flatten_batch(model.task_observation_spaces[2], raw)
    np.testing.assert_array_equal(flat[:, :3], np.eye(3)[raw["mode"]])  # Dict keys sorted: mode (one-hot), pos
    np.testing.assert_array_equal(flat[:, 3:], raw["pos"])
    one = {key: value[0] for key, value in raw.items()}
    np.testing.assert_array_equal(flat[0], spaces.flatten(model.task_observation_spaces[2], one))  # gymnasium's flatten
    # predict on raw (Dict) observations equals padding + the task's normalisation by hand.
    normalization = model.task_normalization(2)
    expected = model.policy.predict(normalization.normalize_obs(flat), task=2, deterministic=True)[0]
    np.testing.assert_array_equal(model.predict(raw, task=2, deterministic=True)[0], expected)
    # The layout is said in the log and kept in the saved model.
    model.set_logger(configure(str(tmp_path / "log"), ["log"]))
    model.learn(10**9, callback=[ScriptedTaskCallback([0]), StopAfter(1)])
    text = (tmp_path / "log" / "log.txt").read_text()
    assert "zero-padded onto one input of 5 values: box -> [0:3], cartpole -> [0:4]" in text
    assert "not the fused ones: tasks with action spaces" in text
    model.save(tmp_path / "m.zip")
    assert MultiTaskPPO.load(tmp_path / "m.zip").observation_layout == model.observation_layout


def test_success_becomes_a_per_task_success_rate(tmp_path):
    envs = [_toy("box", success=True, seed=0), _toy("discrete", success=False, seed=1)]
    model = MultiTaskPPO("BPNNPolicy", envs, task_names=["a", "b"], jumpstart_iterations=1, n_steps=20, batch_size=20)
    model.set_logger(configure(str(tmp_path / "logs"), ["csv"]))
    model.learn(10**9, callback=[ScriptedTaskCallback([0]), StopAfter(4), MetricsCallback(tmp_path / "metrics.csv")])
    rates = [r["success_rate"] for r in model.history]
    assert rates[0][0] is not None and rates[0][1] is None  # jumpstart: only the trained task
    assert all(r[0] is not None and r[1] is None for r in rates[2:])  # b's env never reports is_success
    assert all(0.0 <= r[0] <= 1.0 for r in rates if r[0] is not None)
    rows = read_metrics(tmp_path / "metrics.csv")
    assert [row["a/success_rate"] for row in rows] == [r[0] for r in rates]
    assert rows[-1]["a/best_success_rate"] == max(r[0] for r in rates if r[0] is not None)
    header = (tmp_path / "logs" / "progress.csv").read_text().splitlines()[0]
    assert "task/a/success_rate" in header


def test_runs_without_success_keep_their_columns(tmp_path):
    model = MultiTaskPPO(
        "BPNNPolicy", [_toy("box", seed=0)], task_names=["a"], jumpstart_iterations=1, n_steps=20, batch_size=20
    )
    model.learn(10**9, callback=[StopAfter(2), MetricsCallback(tmp_path / "metrics.csv")])
    assert "success" not in (tmp_path / "metrics.csv").read_text().splitlines()[0]


def test_different_observation_sizes_need_no_user_code():
    envs = ["InvertedPendulum-v5", "InvertedDoublePendulum-v5"]
    model = MultiTaskPPO("BPNNPolicy", envs, n_envs=2, jumpstart_iterations=1, n_steps=50, batch_size=50, seed=0)
    assert model.observation_layout == {"InvertedPendulum-v5": (0, 4), "InvertedDoublePendulum-v5": (0, 9)}
    model.learn(10**9, callback=StopAfter(3))
    obs = gym.make("InvertedPendulum-v5").reset(seed=0)[0]
    assert model.predict(obs, task="InvertedPendulum-v5")[0].shape == (1,)


@pytest.mark.slow
def test_erp_bpnn_learns_cartpole_and_acrobot(tmp_path):
    """The shipped discrete set: ERP-BPNN to an evaluation mean >= 450 on CartPole-v1 and >= -100
    on Acrobot-v1 (mean actions, 10 episodes each) within 300K steps (docs/RESULTS.md)."""
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_erp.experiments.config import load_config
    from sb3_erp.experiments.run import train

    config = load_config("hyperparams/classic_control.yml", "erp-bpnn", {"n_timesteps": 300_000})
    model, _ = train(config, tmp_path / "run")
    for name, threshold in (("CartPole-v1", 450), ("Acrobot-v1", -100)):
        env = make_vec_env(name, n_envs=2, seed=123)
        mean, _ = evaluate_policy(model.task_policy(name), env, n_eval_episodes=10, deterministic=True)
        assert mean >= threshold, (name, mean)


@pytest.mark.slow
def test_erp_bpnn_learns_both_inverted_pendulums(tmp_path):
    """The shipped continuous set of two observation sizes: both tasks far beyond random (random
    actions score about 4 on InvertedPendulum-v5 and about 50 on InvertedDoublePendulum-v5)."""
    from stable_baselines3.common.evaluation import evaluate_policy

    from sb3_erp.experiments.config import load_config
    from sb3_erp.experiments.run import train

    config = load_config("hyperparams/inverted_pendulums.yml", "erp-bpnn", {"n_timesteps": 400_000})
    model, _ = train(config, tmp_path / "run")
    # Measured here with seed 0: both pass, InvertedDoublePendulum at 408 (5x random is the bar).
    for name, threshold in (("InvertedPendulum-v5", 200), ("InvertedDoublePendulum-v5", 250)):
        env = make_vec_env(name, n_envs=2, seed=123)
        mean, _ = evaluate_policy(model.task_policy(name), env, n_eval_episodes=10, deterministic=True)
        assert mean >= threshold, (name, mean)
