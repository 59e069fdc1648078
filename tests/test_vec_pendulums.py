import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env

from sb3_erp.envs.vectorized import make_vectorized
from tests.test_vec_reacher import _assert_infos_equal, step_both

PENDULUMS = ["InvertedDoublePendulum-v5", "InvertedPendulum-v5"]


def _compare(fast, slow, steps, rng, scale=1.0):
    assert fast.observation_space == slow.observation_space and fast.action_space == slow.action_space
    np.testing.assert_array_equal(fast.reset(), slow.reset())
    assert fast.reset_infos == slow.reset_infos
    terminated = truncated = 0
    for _ in range(steps):
        actions = (scale * rng.uniform(-1, 1, size=(fast.num_envs, 1))).astype(np.float32)
        _, d1, i1 = step_both(fast, slow, actions)
        for info, done in zip(i1, d1):
            if done:
                truncated += info["TimeLimit.truncated"]
                terminated += not info["TimeLimit.truncated"]
    return terminated, truncated


@pytest.mark.parametrize("env_id", PENDULUMS)
def test_batched_pendulum_equals_gymnasium_stack(env_id):
    """Seed for seed and action for action the same as SB3's make_vec_env stack, terminations,
    truncations and auto-resets included."""
    kwargs = {"max_episode_steps": 12}
    fast = make_vectorized(env_id, n_envs=3, seed=11, env_kwargs=kwargs)
    slow = make_vec_env(env_id, n_envs=3, seed=11, env_kwargs=kwargs)
    assert fast.max_episode_steps == 12
    terminated, truncated = _compare(fast, slow, 150, np.random.default_rng(0), scale=0.3)
    assert terminated > 0 and truncated > 0


@pytest.mark.parametrize("env_id", PENDULUMS)
def test_batched_pendulum_keeps_registered_limit_and_kwargs(env_id):
    fast = make_vectorized(env_id, n_envs=2, seed=3, env_kwargs={"reset_noise_scale": 0.05})
    slow = make_vec_env(env_id, n_envs=2, seed=3, env_kwargs={"reset_noise_scale": 0.05})
    assert fast.max_episode_steps == 1000
    _compare(fast, slow, 40, np.random.default_rng(1))


@pytest.mark.parametrize("env_id", PENDULUMS)
def test_batched_pendulum_state_round_trip(env_id):
    """A copy restored from get_state continues exactly, resets and their noise included."""
    a = make_vectorized(env_id, n_envs=2, seed=5, env_kwargs={"max_episode_steps": 10})
    a.reset()
    rng = np.random.default_rng(2)
    for _ in range(7):
        a.step(rng.uniform(-1, 1, size=(2, 1)).astype(np.float32))
    b = make_vectorized(env_id, n_envs=2, seed=99, env_kwargs={"max_episode_steps": 10})
    b.reset()
    b.set_state(a.get_state())
    for _ in range(30):
        actions = rng.uniform(-1, 1, size=(2, 1)).astype(np.float32)
        o1, r1, d1, i1 = a.step(actions)
        o2, r2, d2, i2 = b.step(actions)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        _assert_infos_equal(i1, i2)


def test_batched_pendulum_errors():
    with pytest.raises(KeyError, match="no batched VecEnv for 'MountainCar-v0'"):
        make_vectorized("MountainCar-v0", n_envs=2)
    env = make_vectorized("InvertedPendulum-v5", n_envs=2, seed=0)
    env.reset()
    with pytest.raises(ValueError, match="Action dimension mismatch"):
        env.step(np.zeros((2, 3), dtype=np.float32))
    other = make_vectorized("InvertedDoublePendulum-v5", n_envs=2, seed=0)
    with pytest.raises(ValueError, match="different task or number of envs"):
        env.set_state(other.get_state())


def test_batched_pendulums_training_is_identical():
    """The whole algorithm gives the same history on either env implementation."""
    from sb3_erp import MultiTaskPPO, ScriptedTaskCallback
    from sb3_erp.envs import make_task_vec_env
    from tests.test_mt_ppo import StopAfter

    def run(vectorized):
        envs = [make_task_vec_env(e, 2, seed=10 * k, vectorized=vectorized) for k, e in enumerate(PENDULUMS)]
        model = MultiTaskPPO(
            "BPNNPolicy", envs, jumpstart_iterations=1, n_steps=64, batch_size=64, n_epochs=1, seed=0, normalize=True
        )
        model.learn(10**9, callback=[ScriptedTaskCallback([1, 0]), StopAfter(5)])
        return model.history

    batched, stack = run(True), run(False)
    assert batched == stack
    assert len(batched) == 5


def test_pendulum_run_resumes_exactly(tmp_path):
    """SIGTERM mid-run, then --resume: the batched envs' saved state makes the resumed metrics
    byte-identical to an uninterrupted run (gymnasium-stack envs would restart their episodes)."""
    import signal
    import subprocess
    import sys

    import yaml

    from tests.test_reliability import _wait_for_rows, run, train_cmd

    base = yaml.safe_load(open("hyperparams/inverted_pendulums.yml"))
    tiny = dict(n_envs=2, n_steps=32, batch_size=32, n_epochs=1, jumpstart_iterations=2, window=2, n_timesteps=64 * 12)
    config = tmp_path / "tiny.yml"
    config.write_text(yaml.safe_dump({"erp-bpnn": {**base["erp-bpnn"], **tiny}}))
    assert run(train_cmd(config, tmp_path / "full")).returncode == 0
    proc = subprocess.Popen(train_cmd(config, tmp_path / "cut"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_rows(tmp_path / "cut" / "metrics.csv", 5, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    resumed = run(
        [sys.executable, "-m", "sb3_erp.experiments.cli", "train", "--resume", str(tmp_path / "cut"), "--no-progress"]
    )
    assert resumed.returncode == 0, resumed.stderr
    full = (tmp_path / "full" / "metrics.csv").read_bytes()
    assert len(full.splitlines()) > 6
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == full
