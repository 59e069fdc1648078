"""The batched CartPole-v1 and Acrobot-v1 (sb3_erp.envs.vec_classic) against SB3's make_vec_env stack."""

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env

from sb3_erp import MultiTaskPPO
from sb3_erp.envs import make_task_vec_env
from sb3_erp.envs.vec_classic import CLASSIC_ENVS, AcrobotVecEnv, CartPoleVecEnv
from sb3_erp.envs.vectorized import make_vectorized
from tests.test_vec_reacher import step_both

CLASSIC = sorted(CLASSIC_ENVS)


def _compare(fast, slow, steps, rng):
    assert fast.observation_space == slow.observation_space and fast.action_space == slow.action_space
    np.testing.assert_array_equal(fast.reset(), slow.reset())
    assert fast.reset_infos == slow.reset_infos
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(steps):
        actions = rng.integers(fast.action_space.n, size=fast.num_envs)
        _, d1, i1 = step_both(fast, slow, actions)
        for info, done in zip(i1, d1):
            if done:
                ends["truncated" if info["TimeLimit.truncated"] else "terminated"] += 1
    return ends


@pytest.mark.parametrize("env_id", CLASSIC)
def test_batched_classic_equals_gymnasium_stack(env_id):
    """Seed for seed and action for action SB3's make_vec_env stack, over thousands of steps with
    terminations, truncations and auto-resets (a random Acrobot rarely swings up: a short limit
    truncates it, a biased policy terminates CartPole)."""
    kwargs = {"max_episode_steps": 40}
    fast = make_vectorized(env_id, n_envs=4, seed=11, env_kwargs=kwargs)
    slow = make_vec_env(env_id, n_envs=4, seed=11, env_kwargs=kwargs)
    assert fast.max_episode_steps == 40
    ends = _compare(fast, slow, 3000, np.random.default_rng(0))
    assert ends["truncated"] > 0 and (ends["terminated"] > 0 or env_id == "Acrobot-v1")


def test_batched_acrobot_terminations_and_registered_limit():
    """Torque with the second joint's velocity pumps energy in and Acrobot terminates: those episodes match too."""
    fast = make_vectorized("Acrobot-v1", n_envs=3, seed=2)
    slow = make_vec_env("Acrobot-v1", n_envs=3, seed=2)
    assert fast.max_episode_steps == 500
    o1 = fast.reset()
    np.testing.assert_array_equal(o1, slow.reset())
    terminated = 0
    for t in range(1500):
        actions = np.where(o1[:, 5] > 0, 2, 0) if t % 7 else np.ones(3, dtype=np.int64)
        o1, d1, i1 = step_both(fast, slow, actions)
        terminated += sum(d and not i["TimeLimit.truncated"] for d, i in zip(d1, i1))
    assert terminated > 5


def test_batched_cartpole_sutton_barto_reward():
    kwargs = {"sutton_barto_reward": True}
    _compare(
        make_vectorized("CartPole-v1", 3, seed=4, env_kwargs=kwargs),
        make_vec_env("CartPole-v1", 3, seed=4, env_kwargs=kwargs),
        300,
        np.random.default_rng(3),
    )


@pytest.mark.parametrize("env_id", CLASSIC)
def test_batched_classic_state_round_trip(env_id):
    """A copy restored from get_state continues exactly, resets and their draws included."""
    a = make_vectorized(env_id, n_envs=2, seed=5, env_kwargs={"max_episode_steps": 10})
    a.reset()
    rng = np.random.default_rng(2)
    for _ in range(7):
        a.step(rng.integers(a.action_space.n, size=2))
    b = make_vectorized(env_id, n_envs=2, seed=99, env_kwargs={"max_episode_steps": 10})
    b.reset()
    b.set_state(a.get_state())
    for _ in range(30):
        actions = rng.integers(a.action_space.n, size=2)
        o1, r1, d1, _ = a.step(actions)
        o2, r2, d2, _ = b.step(actions)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
    with pytest.raises(ValueError, match="different task or number of envs"):
        make_vectorized(env_id, n_envs=3, seed=0).set_state(a.get_state())
    other = next(e for e in CLASSIC if e != env_id)
    with pytest.raises(ValueError, match="different task or number of envs"):
        make_vectorized(other, n_envs=2, seed=0).set_state(a.get_state())


def test_batched_classic_errors_and_selection():
    env = make_vectorized("CartPole-v1", n_envs=2, seed=0)
    env.reset()
    with pytest.raises(ValueError, match=r"CartPole-v1 takes one action in 0..1 per env \(2\)"):
        env.step(np.array([0, 2]))
    env.set_options({"low": -0.01})  # gymnasium's CartPole takes it; the batched copies do not, and say so
    with pytest.raises(ValueError, match=r"CartPoleVecEnv takes no reset options, got \['low'\]"):
        env.reset()
    env.set_options({})
    env.reset()
    assert isinstance(make_task_vec_env("CartPole-v1", 2, seed=0), CartPoleVecEnv)
    assert isinstance(make_task_vec_env("Acrobot-v1", 2, seed=0), AcrobotVecEnv)
    assert not isinstance(make_task_vec_env("Acrobot-v1", 2, seed=0, vectorized=False), AcrobotVecEnv)


def test_training_on_batched_classic_envs_equals_training_on_gymnasium_envs():
    """The same seeds give the same history through either kind of env."""

    def history(vectorized):
        envs = [make_task_vec_env(e, 2, seed=7 + 10_000 * k, vectorized=vectorized) for k, e in enumerate(CLASSIC)]
        model = MultiTaskPPO("BPNNPolicy", envs, jumpstart_iterations=2, n_steps=64, batch_size=64, n_epochs=2, seed=7)
        model.learn(64 * 2 * 7)
        return [(r["task"], r["return"], r["timesteps"]) for r in model.history]

    assert history(True) == history(False)
