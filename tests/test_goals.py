"""Fixed reacher goals (the "single goal" protocol)."""

import gymnasium as gym
import numpy as np
import pytest

from sb3_erp.envs import make_reacher_tasks, reacher_id
from sb3_erp.envs.reacher import GOAL_RADIUS, single_goal
from sb3_erp.experiments.config import ConfigError, load_config, resolve_goal, validate
from sb3_erp.experiments.run import make_envs


def _targets(env, episodes: int, seed: int) -> np.ndarray:
    goals = []
    for episode in range(episodes):
        _, info = env.reset(seed=seed + episode)
        goals.append(info["target"])
        for _ in range(5):
            env.step(env.action_space.sample())
    return np.array(goals)


@pytest.mark.parametrize("dof", [2, 3, 4])
def test_fixed_goal_stays_put_across_resets_and_seeds(dof):
    env = gym.make(reacher_id(dof), goal=(0.1, -0.05))
    np.testing.assert_allclose(_targets(env, 4, seed=0), [[0.1, -0.05]] * 4)
    np.testing.assert_allclose(_targets(env, 2, seed=123), [[0.1, -0.05]] * 2)
    random_goals = _targets(gym.make(reacher_id(dof)), 4, seed=0)
    assert len({tuple(g) for g in random_goals.round(6)}) == 4, "the default still draws a goal every episode"


@pytest.mark.parametrize("vectorized", [True, False])
def test_vectorised_arms_keep_the_goal_in_every_episode(vectorized):
    envs = make_reacher_tasks(n_envs=3, seed=7, env_kwargs={"goal": (-0.12, 0.03)}, vectorized=vectorized)
    for env in envs:
        env.reset()
        for _ in range(120):  # more than two 50-step episodes: resets inside step
            obs, _, _, infos = env.step(np.stack([env.action_space.sample() for _ in range(3)]))
            for info in infos:
                np.testing.assert_allclose(info["target"], [-0.12, 0.03], atol=1e-12)
            np.testing.assert_allclose(obs[:, 8:10], [[-0.12, 0.03]] * 3)


def test_fixed_goal_keeps_the_other_reset_draws():
    fixed, free = gym.make(reacher_id(3), goal=(0.0, 0.1)), gym.make(reacher_id(3))
    o1, _ = fixed.reset(seed=5)
    o2, _ = free.reset(seed=5)
    # Same initial joint angles (cos, sin) from the same seed; only the target differs.
    np.testing.assert_array_equal(o1[:6], o2[:6])


@pytest.mark.parametrize("goal", [(0.3, 0.0), (0.15, 0.15), "x", (0.1,), (np.nan, 0.0)])
def test_bad_goals_are_refused(goal):
    with pytest.raises(ValueError, match="goal"):
        gym.make(reacher_id(2), goal=goal)


def test_single_goal_protocol_draws_one_goal_per_seed():
    goals = [single_goal(seed) for seed in range(5)]
    assert len(set(goals)) == 5
    assert all(np.hypot(*g) < GOAL_RADIUS for g in goals)
    assert single_goal(3) == single_goal(3)
    config = load_config("hyperparams/reacher_single_goal.yml", "random-mlp", {"seed": 2})
    assert resolve_goal(config) == goals[2]
    for env in make_envs(config):
        obs = env.reset()
        np.testing.assert_allclose(obs[:, 8:10], [goals[2]] * config.n_envs)


def test_goal_config_errors():
    base = load_config("hyperparams/reacher.yml", "erp-bpnn").to_dict()
    assert resolve_goal(validate(base)) is None
    assert resolve_goal(validate({**base, "goal": [0.05, 0.05]})) == (0.05, 0.05)
    with pytest.raises(ConfigError, match="goal"):
        validate({**base, "goal": [0.5, 0.0]})
    with pytest.raises(ConfigError, match="goal"):
        validate({**base, "goal": "random"})
    with pytest.raises(ConfigError, match="reachers only"):
        validate({**base, "envs": ["CartPole-v1"], "goal": "seed"})
