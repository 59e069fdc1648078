import numpy as np
import pytest
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_erp.common.vec_env import FastRunningMeanStd, VecCheckFinite, fast_statistics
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
