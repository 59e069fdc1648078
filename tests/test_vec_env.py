import numpy as np
import pytest
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_erp.common.multitask.vec_env import FastRunningMeanStd, FastVecNormalize, VecCheckFinite, fast_statistics
from sb3_erp.envs import make_reacher_tasks


@pytest.mark.parametrize(("shape", "dtype"), [((16,), np.float64), ((), np.float64), ((3,), np.float32)])
def test_fast_running_mean_std_is_sb3s_bit_for_bit(shape, dtype):
    rng = np.random.default_rng(0)
    sb3, fast = RunningMeanStd(shape=shape), FastRunningMeanStd(shape=shape)
    for _ in range(500):
        batch = (rng.normal(size=(8, *shape)) * rng.uniform(0.01, 100) + rng.uniform(-5, 5)).astype(dtype)
        sb3.update(batch.copy())
        fast.update(batch.copy())
    np.testing.assert_array_equal(sb3.mean, fast.mean)
    np.testing.assert_array_equal(sb3.var, fast.var)
    assert sb3.count == fast.count


def test_fast_statistics_keep_values():
    env = VecNormalize(make_reacher_tasks(n_envs=2, seed=0)[0])
    env.reset()
    for _ in range(3):
        env.step(np.zeros((2, 2), dtype=np.float32))
    mean, var, count = env.obs_rms.mean.copy(), env.obs_rms.var.copy(), env.obs_rms.count
    fast_statistics(env)
    assert isinstance(env.obs_rms, FastRunningMeanStd) and isinstance(env.ret_rms, FastRunningMeanStd)
    np.testing.assert_array_equal(env.obs_rms.mean, mean)
    np.testing.assert_array_equal(env.obs_rms.var, var)
    assert env.obs_rms.count == count


@pytest.mark.parametrize("kwargs", [{}, {"norm_reward": False}, {"training": False}, {"clip_obs": 0.5, "clip_reward": 0.2}])
def test_fast_vec_normalize_is_sb3s_bit_for_bit(kwargs):
    """Observations, rewards, terminal observations and statistics, over several episodes."""
    envs = [
        cls(make_reacher_tasks(n_envs=4, seed=3, dofs=(3,))[0], gamma=0.9, **kwargs)
        for cls in (VecNormalize, FastVecNormalize)
    ]
    if kwargs.get("training") is False:  # frozen statistics that are not the initial ones
        for env in envs:
            env.obs_rms.mean, env.obs_rms.var = np.linspace(-1, 1, 16), np.linspace(0.5, 2, 16)
            env.ret_rms.var = np.float64(3.0)
    first = [env.reset() for env in envs]
    np.testing.assert_array_equal(first[0], first[1])
    rng = np.random.default_rng(0)
    terminal = 0
    for _ in range(120):  # two resets of every copy
        actions = rng.uniform(-1, 1, size=(4, 3)).astype(np.float32)
        (obs_a, rew_a, done_a, info_a), (obs_b, rew_b, done_b, info_b) = [env.step(actions) for env in envs]
        np.testing.assert_array_equal(obs_a, obs_b)
        assert obs_a.dtype == obs_b.dtype and rew_a.dtype == rew_b.dtype
        np.testing.assert_array_equal(rew_a, rew_b)
        np.testing.assert_array_equal(done_a, done_b)
        for a, b in zip(info_a, info_b):
            if "terminal_observation" in a:
                np.testing.assert_array_equal(a["terminal_observation"], b["terminal_observation"])
                terminal += 1
        np.testing.assert_array_equal(envs[0].get_original_obs(), envs[1].get_original_obs())
    assert terminal == 8
    for name in ("obs_rms", "ret_rms"):
        a, b = getattr(envs[0], name), getattr(envs[1], name)
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.var, b.var)
        assert a.count == b.count
    np.testing.assert_array_equal(envs[0].returns, envs[1].returns)


class _Broken(DummyVecEnv):
    def __init__(self, bad):
        from sb3_erp.envs import NLinkReacherEnv

        super().__init__([lambda: NLinkReacherEnv(n_links=2)])
        self.bad = bad

    def step_wait(self):
        obs, rewards, dones, infos = super().step_wait()
        obs[0, 0] = self.bad
        return obs, rewards, dones, infos


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_vec_check_finite_raises_sb3s_error(bad):
    env = VecCheckFinite(_Broken(bad), raise_exception=True)
    env.reset()
    with pytest.raises(ValueError, match=r"nan|inf"):
        env.step(np.zeros((1, 2), dtype=np.float32))


def test_vec_check_finite_checks_actions_and_ignores_inf_when_asked():
    env = VecCheckFinite(make_reacher_tasks(n_envs=1, seed=0)[0], raise_exception=True)
    env.reset()
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([[np.nan, 0.0]], dtype=np.float32))
    lenient = VecCheckFinite(_Broken(np.inf), raise_exception=True, check_inf=False)
    lenient.reset()
    lenient.step(np.zeros((1, 2), dtype=np.float32))  # inf alone is let through, as SB3 does


@pytest.mark.parametrize(("gamma", "gae_lambda"), [(0.9, 1.0), (0.99, 0.95), (0.5, 0.0)])
def test_fast_rollout_buffer_gae_is_sb3s_bit_for_bit(gamma, gae_lambda):
    import torch as th
    from gymnasium import spaces
    from stable_baselines3.common.buffers import RolloutBuffer

    from sb3_erp.common.multitask.buffers import FastRolloutBuffer

    obs_space, act_space = spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,))
    buffers = [
        cls(100, obs_space, act_space, gamma=gamma, gae_lambda=gae_lambda, n_envs=8)
        for cls in (RolloutBuffer, FastRolloutBuffer)
    ]
    rng = np.random.default_rng(1)
    for buffer in buffers:
        buffer.reset()
    for _ in range(100):
        obs, action = rng.normal(size=(8, 3)), rng.normal(size=(8, 2))
        reward, start = rng.normal(size=8) * 3, rng.random(8) < 0.1
        value, log_prob = th.from_numpy(rng.normal(size=(8, 1))), th.from_numpy(rng.normal(size=8))
        for buffer in buffers:
            buffer.add(obs, action, reward, start, value, log_prob)
    last_values, dones = th.from_numpy(rng.normal(size=(8, 1)).astype(np.float32)), rng.random(8) < 0.3
    for buffer in buffers:
        buffer.compute_returns_and_advantage(last_values, dones)
    np.testing.assert_array_equal(buffers[0].advantages, buffers[1].advantages)
    np.testing.assert_array_equal(buffers[0].returns, buffers[1].returns)
    assert buffers[1].advantages.dtype == np.float32 and np.abs(buffers[1].advantages).sum() > 0


def test_fast_dummy_vec_env_is_sb3s_but_for_the_copies():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_erp.common.multitask.vec_env import FastDummyVecEnv

    ours, ref = (make_vec_env("CartPole-v1", n_envs=3, seed=4, vec_env_cls=c) for c in (FastDummyVecEnv, DummyVecEnv))
    np.testing.assert_array_equal(ours.reset(), ref.reset())
    rng = np.random.default_rng(0)
    for _ in range(120):  # several episode ends
        actions = rng.integers(2, size=3)
        a, b = ours.step(actions), ref.step(actions)
        for x, y in zip(a[:3], b[:3]):
            np.testing.assert_array_equal(x, y)
        assert [i.keys() for i in a[3]] == [i.keys() for i in b[3]]
        for i, j in zip(a[3], b[3]):
            if "terminal_observation" in i:
                np.testing.assert_array_equal(i["terminal_observation"], j["terminal_observation"])
        a[3][0]["mine"] = 1  # the returned dicts are the caller's
        assert "mine" not in ours.buf_infos[0]
        assert not np.shares_memory(a[0], ours.buf_obs[None])  # and so are the observations
