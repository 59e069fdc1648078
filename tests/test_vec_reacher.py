import numpy as np
import pytest

from sb3_erp.envs import make_reacher_tasks


def _strip_time(infos):
    out = []
    for info in infos:
        info = dict(info)
        if "episode" in info:
            info["episode"] = {k: v for k, v in info["episode"].items() if k != "t"}
        out.append(info)
    return out


def _assert_infos_equal(a, b):
    assert len(a) == len(b)
    for x, y in zip(_strip_time(a), _strip_time(b)):
        assert x.keys() == y.keys()
        for key in x:
            if isinstance(x[key], dict):
                assert x[key] == y[key], key
            else:
                np.testing.assert_array_equal(x[key], y[key], err_msg=key)


def step_both(fast, slow, actions):
    """Step a batched VecEnv and the gymnasium stack it replaces; assert the same observations,
    rewards (and dtypes), dones and infos; return the observations, dones and infos."""
    o1, r1, d1, i1 = fast.step(actions)
    o2, r2, d2, i2 = slow.step(actions)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    assert r1.dtype == r2.dtype and o1.dtype == o2.dtype
    np.testing.assert_array_equal(d1, d2)
    _assert_infos_equal(i1, i2)
    return o1, d1, i1


@pytest.mark.parametrize("dof", [2, 3, 4])
def test_vectorized_reacher_equals_gymnasium_stack(dof):
    fast = make_reacher_tasks(n_envs=3, seed=11, dofs=(dof,), vectorized=True)[0]
    slow = make_reacher_tasks(n_envs=3, seed=11, dofs=(dof,), vectorized=False)[0]
    assert fast.observation_space == slow.observation_space and fast.action_space == slow.action_space
    np.testing.assert_array_equal(fast.reset(), slow.reset())
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(130):  # two full episodes and a bit: auto-resets included
        actions = rng.uniform(-1, 1, size=(3, dof)).astype(np.float32)
        o1, r1, d1, i1 = fast.step(actions)
        o2, r2, d2, i2 = slow.step(actions)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        assert r1.dtype == r2.dtype
        np.testing.assert_array_equal(d1, d2)
        _assert_infos_equal(i1, i2)
        episodes += int(d1.sum())
    assert episodes == 6


def test_vectorized_reacher_training_is_identical():
    """The whole algorithm gives the same history on either env implementation."""
    from sb3_erp import MultiTaskPPO, ScriptedTaskCallback
    from tests.test_mt_ppo import StopAfter

    def run(vectorized):
        envs = make_reacher_tasks(n_envs=2, seed=0, vectorized=vectorized)
        model = MultiTaskPPO("BPNNPolicy", envs, jumpstart_iterations=1, n_steps=50, batch_size=50, n_epochs=1, seed=0)
        model.learn(10**9, callback=[ScriptedTaskCallback([1, 2]), StopAfter(5)])
        return model.history

    assert run(True) == run(False)
