"""The PPO update's options (value clipping, per-task advantage normalisation, recomputed
advantages, stratified minibatches, PopArt, a LayerNorm critic) against hand computations, and
against SB3's PPO.train where they are set as SB3 sets them."""

import warnings

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer

from sb3_erp import MTPPO, MultiTaskPPO
from sb3_erp.common.multitask.buffers import FastRolloutBuffer, gae
from sb3_erp.common.policies.popart import PopArt
from sb3_erp.envs import make_reacher_tasks, make_task_vec_env
from sb3_erp.experiments.config import ConfigError, validate
from sb3_erp.mt_ppo.ppo_update import (
    TaskRollout,
    UpdateOptions,
    mixed_minibatches,
    normalize_advantages,
    recomputed_targets,
    stratified_minibatches,
    value_loss,
)
from tests.test_mt_ppo import StopAfter

VANILLA = dict(
    clip_range_vf=0.2,
    value_clip_loss="max",
    advantage_normalization="task",
    recompute_advantages=True,
    minibatch_sampling="stratified",
)


def test_value_loss_by_hand():
    values, old, returns = th.tensor([1.0, 0.0, 2.0]), th.tensor([0.5, 0.5, 2.0]), th.tensor([3.0, -1.0, 2.5])
    # clip 0.2: predictions 0.7, 0.3, 2.0
    assert value_loss(values, old, returns, None, "sb3").item() == pytest.approx((4 + 1 + 0.25) / 3)
    assert value_loss(values, old, returns, 0.2, "sb3").item() == pytest.approx((2.3**2 + 1.3**2 + 0.25) / 3)
    assert value_loss(values, old, returns, 0.2, "max").item() == pytest.approx((2.3**2 + 1.3**2 + 0.25) / 3)
    # where the clipped error is the smaller, "max" keeps the unclipped one and "sb3" the clipped
    values, old, returns = th.tensor([2.0]), th.tensor([0.0]), th.tensor([1.0])
    assert value_loss(values, old, returns, 0.2, "sb3").item() == pytest.approx(0.8**2)
    assert value_loss(values, old, returns, 0.2, "max").item() == pytest.approx(1.0)


def test_advantages_normalised_per_task_by_hand():
    adv = th.tensor([1.0, 3.0, 100.0, 300.0, 7.0])
    tasks = th.tensor([0, 0, 1, 1, 2])
    out = normalize_advantages(adv, tasks, "task")
    s = np.std([1.0, 3.0], ddof=1)
    np.testing.assert_allclose(out[:2].numpy(), [(1 - 2) / s, (3 - 2) / s], rtol=1e-5)
    np.testing.assert_allclose(out[2:4].numpy(), out[:2].numpy(), rtol=1e-5)  # scale-free per task
    assert out[4].item() == 7.0  # a task's lone sample is left as it is
    whole = normalize_advantages(adv, tasks, "minibatch")
    np.testing.assert_allclose(whole.numpy(), ((adv - adv.mean()) / (adv.std() + 1e-8)).numpy())


def test_stratified_minibatches_hold_each_tasks_share():
    tasks = np.repeat(np.arange(3), [100, 100, 50])
    np.random.seed(0)
    batches = list(stratified_minibatches(tasks, 25, 3))
    # quotas 10, 10, 5 of 25: 10 minibatches of one composition
    assert len(batches) == 10
    for batch in batches:
        assert len(batch) == 25
        assert np.bincount(tasks[batch], minlength=3).tolist() == [10, 10, 5]
    used = np.concatenate(batches)
    assert len(np.unique(used)) == len(used) == 250
    # 10 tasks of 10,000 rows in minibatches of 3,125 (TOPPO's MT10): quotas 313 x 5 and 312 x 5
    many = np.repeat(np.arange(10), 10_000)
    batches = list(stratified_minibatches(many, 3125, 10))
    assert len(batches) == 31 and all(len(b) == 3125 for b in batches)
    assert sorted(np.bincount(many[batches[0]]).tolist()) == [312] * 5 + [313] * 5
    with pytest.raises(ValueError, match="cannot hold"):
        next(stratified_minibatches(tasks, 2, 3))


def test_mixed_minibatches_are_sb3s():
    space = spaces.Box(-1, 1, (2,))
    buffer = RolloutBuffer(8, space, space, n_envs=3)
    for _ in range(8):
        buffer.add(np.random.randn(3, 2), np.random.randn(3, 2), np.zeros(3), np.zeros(3), th.zeros(3), th.zeros(3))
    buffer.observations[..., 0] = np.arange(24, dtype=np.float32).reshape(3, 8).T  # row id, env-major
    np.random.seed(5)
    theirs = [batch.observations[:, 0].numpy().astype(int).tolist() for batch in buffer.get(5)]
    np.random.seed(5)
    ours = [b.tolist() for b in mixed_minibatches(24, 5)]
    assert ours == theirs


def _short_minibatch_warnings(cls, policy, batch_size, **kwargs):
    # Task 0 has 2 envs, task 1 has 3: rollouts of 64 and 96 rows at n_steps 32, 160 jointly.
    envs = [*make_reacher_tasks(n_envs=2, seed=0, dofs=(2,)), make_task_vec_env("CartPole-v1", 3, seed=5)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cls(policy, envs, n_steps=32, batch_size=batch_size, seed=0, **kwargs)
    return [str(w.message) for w in caught if "minibatch" in str(w.message) or "mini-batch" in str(w.message)]


def test_short_minibatch_warning_counts_the_rows_the_update_samples():
    # 32 divides each task's rollout and the joint one: SB3 would not warn either.
    assert _short_minibatch_warnings(MTPPO, "SharedMlpPolicy", 32) == []
    # 40 divides the joint 160 rows MTPPO samples, not task 0's 64 that SB3's own check sees.
    assert _short_minibatch_warnings(MTPPO, "SharedMlpPolicy", 40) == []
    # 48 divides task 1's 96 rows, neither task 0's 64 nor the joint 160.
    (joint,) = _short_minibatch_warnings(MTPPO, "SharedMlpPolicy", 48)
    assert "the joint rollout of every task (160 rows)" in joint and "minibatch of 16 after 3 full ones;" in joint
    (task0,) = _short_minibatch_warnings(MultiTaskPPO, "BPNNPolicy", 48, jumpstart_iterations=1)
    assert "the rollout of task 'Reacher2DoF-v0' (64 rows)" in task0 and "minibatch of 16 after 1 full one;" in task0
    # 64 divides task 0's rollout (all SB3 checks) but not task 1's 96.
    (task1,) = _short_minibatch_warnings(MultiTaskPPO, "BPNNPolicy", 64, jumpstart_iterations=1)
    assert "the rollout of task 'CartPole-v1' (96 rows)" in task1 and "minibatch of 32 after 1 full one;" in task1
    # Stratified minibatches are never short.
    assert _short_minibatch_warnings(MTPPO, "SharedMlpPolicy", 48, minibatch_sampling="stratified") == []


@pytest.mark.parametrize(
    "options, minibatches",
    [({"fused": True}, 2), ({"fused": False}, 2), ({"minibatch_sampling": "stratified"}, 1)],
    ids=["fused", "sb3", "stratified"],
)
def test_mtppo_minibatch_may_exceed_one_tasks_rollout(options, minibatches):
    """MTPPO's update samples the joint rollout: a minibatch of 128 rows, more than task 0's 64,
    fits in the joint 160 (mixed: 128 and 32 an epoch; stratified: one, the rest sitting out)."""
    envs = [*make_reacher_tasks(n_envs=2, seed=0, dofs=(2,)), make_task_vec_env("CartPole-v1", 3, seed=5)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the short last minibatch of the mixed ones
        model = MTPPO("SharedMlpPolicy", envs, n_steps=32, batch_size=128, n_epochs=2, seed=0, **options)
    model.learn(10**9, callback=[StopAfter(1)], log_interval=None)
    trunk = next(model.policy.parameters())
    assert float(model.policy.optimizer.state[trunk]["step"]) == 2 * minibatches
    joint = r"at most the joint rollout of every task \(n_steps x the tasks' envs = 32 x 5 = 160\)"
    with pytest.raises(ValueError, match=joint):
        MTPPO("SharedMlpPolicy", envs, n_steps=32, batch_size=161)
    with pytest.raises(ValueError, match="at most a rollout of task 'Reacher2DoF-v0'"):
        MultiTaskPPO("BPNNPolicy", envs, n_steps=32, batch_size=128)


def test_config_checks_the_rows_the_update_samples():
    envs = ["sb3_erp/Reacher2DoF-v0", "sb3_erp/Reacher3DoF-v0"]
    raw = {"envs": envs, "n_timesteps": 1000, "n_steps": 32, "n_envs": 2, "batch_size": 100}
    shared = {**raw, "policy": "SharedMlpPolicy", "jumpstart_iterations": 0}
    assert validate(shared).batch_size == 100  # of 128 joint rows
    with pytest.raises(ConfigError, match="batch_size must be at most a rollout of task 'sb3_erp/Reacher2DoF-v0'"):
        validate({**raw, "policy": "BPNNPolicy"})
    with pytest.raises(ConfigError, match="batch_size must be at most the joint rollout"):
        validate({**shared, "batch_size": 129})


def _two_task_mtppo(fused=False, **kwargs):
    envs = [*make_reacher_tasks(n_envs=2, seed=0, dofs=(2,)), make_task_vec_env("CartPole-v1", 2, seed=5)]
    model = MTPPO("SharedMlpPolicy", envs, n_steps=32, batch_size=16, n_epochs=3, seed=0, fused=fused, ent_coef=0.01, **kwargs)
    model.learn(10**9, callback=[StopAfter(2)], log_interval=None)  # the last update's train/ entries stay
    return model


def _bpnn(**kwargs):
    envs = [*make_reacher_tasks(n_envs=2, seed=0, dofs=(2,)), make_task_vec_env("CartPole-v1", 2, seed=5)]
    model = MultiTaskPPO(
        "BPNNPolicy", envs, n_steps=32, batch_size=16, n_epochs=3, seed=0, fused=False, jumpstart_iterations=1, **kwargs
    )
    model.learn(10**9, callback=[StopAfter(3)], log_interval=None)
    return model


def _parameters(model):
    return [p.detach().numpy().copy() for p in model.policy.parameters()]


@pytest.mark.parametrize("build", [_two_task_mtppo, _bpnn], ids=["mtppo", "bpnn"])
def test_update_with_sb3s_settings_is_ppo_train(build):
    """With every option set as SB3 sets it (value_clip_loss "max" is inert without
    clip_range_vf), ppo_update draws the same minibatches and makes the same steps as PPO.train."""
    ours, theirs = build(value_clip_loss="max"), build()
    assert not ours.update_options.is_sb3 and theirs.update_options.is_sb3
    for a, b in zip(_parameters(ours), _parameters(theirs)):
        np.testing.assert_allclose(a, b, atol=1e-5)
    for key in ("train/value_loss", "train/policy_gradient_loss", "train/entropy_loss", "train/explained_variance"):
        assert ours.logger.name_to_value[key] == pytest.approx(theirs.logger.name_to_value[key], rel=1e-4, abs=1e-6)


@pytest.mark.parametrize(
    "option",
    [
        dict(clip_range_vf=0.05, value_clip_loss="max"),
        dict(advantage_normalization="task"),
        dict(recompute_advantages=True),
        dict(minibatch_sampling="stratified"),
        dict(policy_kwargs=dict(popart=True)),
        dict(policy_kwargs=dict(critic_layer_norm=True)),
    ],
    ids=["value-clip-max", "advantages-per-task", "recompute", "stratified", "popart", "layer-norm"],
)
def test_each_option_changes_the_update(option):
    baseline = _parameters(_two_task_mtppo(value_clip_loss="max"))
    changed = _parameters(_two_task_mtppo(**{"value_clip_loss": "max", **option}))
    if "policy_kwargs" in option and option["policy_kwargs"].get("critic_layer_norm"):
        assert len(changed) != len(baseline)  # LayerNorm's parameters, no critic biases
        return
    assert len(changed) >= len(baseline)
    assert any(not np.allclose(a, b, atol=1e-6) for a, b in zip(changed, baseline))


def test_vanilla_options_train_both_policies():
    for model in (_two_task_mtppo(**VANILLA), _bpnn(**VANILLA)):
        assert model.logger.name_to_value["train/clip_range_vf"] == 0.2
        assert np.isfinite(model.logger.name_to_value["train/value_loss"])


def test_gae_is_the_buffers():
    rng = np.random.default_rng(0)
    space = spaces.Box(-1, 1, (2,))
    buffer = FastRolloutBuffer(6, space, space, n_envs=3, gamma=0.9, gae_lambda=0.8)
    theirs = RolloutBuffer(6, space, space, n_envs=3, gamma=0.9, gae_lambda=0.8)
    for _step in range(6):
        row = (rng.normal(size=(3, 2)), rng.normal(size=(3, 2)), rng.normal(size=3), rng.random(3) < 0.3)
        values = th.as_tensor(rng.normal(size=3), dtype=th.float32)
        for b in (buffer, theirs):
            b.add(*row, values, th.zeros(3))
    last, dones = th.as_tensor(rng.normal(size=3), dtype=th.float32), np.array([True, False, False])
    buffer.compute_returns_and_advantage(last, dones)
    theirs.compute_returns_and_advantage(last, dones)
    np.testing.assert_array_equal(buffer.advantages, theirs.advantages)
    np.testing.assert_array_equal(
        gae(theirs.rewards, theirs.values, theirs.episode_starts, last.numpy(), dones, 0.9, 0.8), theirs.advantages
    )


class _Critic:
    """A critic whose value is the observation's first entry plus ``shift``."""

    def __init__(self, shift=0.0):
        self.shift = shift

    def predict_values(self, obs):
        return obs[:, :1] + self.shift


def test_recomputed_targets_replace_the_truncation_bootstrap():
    space = spaces.Box(-10, 10, (1,))
    buffer = FastRolloutBuffer(3, space, space, n_envs=1, gamma=0.5, gae_lambda=1.0)
    critic = _Critic()
    # step 1 truncates an episode whose last observation is 4: its reward holds 0.5 * V(4)
    buffer.truncations.append((1, 0, np.array([4.0], dtype=np.float32)))
    for _step, (obs, reward, start) in enumerate([(1.0, 1.0, True), (2.0, 2.0 + 0.5 * 4.0, False), (3.0, 3.0, True)]):
        buffer.add(np.array([[obs]]), np.zeros((1, 1)), np.array([reward]), np.array([start]), th.tensor([obs]), th.zeros(1))
    buffer.compute_returns_and_advantage(th.tensor([5.0]), np.array([False]))
    part = TaskRollout(0, buffer, np.array([[5.0]], dtype=np.float32), np.array([False]))
    device = th.device("cpu")
    values, advantages, bootstrap = recomputed_targets(critic, part, 0.5, 1.0, None, device)
    np.testing.assert_allclose(bootstrap, [2.0])
    np.testing.assert_allclose(advantages, buffer.advantages)  # same critic: same targets
    # a critic one higher everywhere: values +1, truncation bootstrap 0.5 * 5, last value 6
    values, advantages, _ = recomputed_targets(_Critic(1.0), part, 0.5, 1.0, bootstrap, device)
    rewards = [1.0, 2.0 + 0.5 * 5.0, 3.0]
    v = [2.0, 3.0, 4.0]
    a2 = rewards[2] + 0.5 * 6.0 - v[2]
    a1 = rewards[1] - v[1]  # the next step starts a new episode
    a0 = rewards[0] + 0.5 * v[1] - v[0] + 0.5 * a1
    np.testing.assert_allclose(advantages[:, 0], [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(values[:, 0], v)


def test_recompute_records_truncations_in_rollouts():
    envs = [make_task_vec_env("CartPole-v1", 2, seed=5), make_task_vec_env("Pendulum-v1", 2, seed=1)]
    model = MTPPO("SharedMlpPolicy", envs, n_steps=256, batch_size=64, n_epochs=2, seed=0, recompute_advantages=True)
    model.learn(10**9, callback=[StopAfter(1)])
    truncated = model.task_state(1).rollout_buffer.truncations  # Pendulum's 200-step time limit
    assert [(step, env) for step, env, _ in truncated] == [(199, 0), (199, 1)]


def test_popart_preserves_values_and_tracks_returns():
    popart = PopArt(2)
    with th.no_grad():
        popart.weight[:] = th.tensor([0.7, 1.3])
        popart.bias[:] = th.tensor([0.1, -0.2])
    v = th.linspace(-2, 2, 9)
    tasks = th.tensor([0, 1] * 4 + [1])
    rng = np.random.default_rng(0)
    seen = {0: [], 1: []}
    for scale in (1.0, 100.0):
        before = popart(v, tasks).detach().clone()
        returns = rng.normal(scale, scale, size=40)
        row_tasks = np.repeat([0, 1], 20)
        popart.update(returns, row_tasks)
        for k in (0, 1):
            seen[k] += returns[row_tasks == k].tolist()
        np.testing.assert_allclose(popart(v, tasks).detach().numpy(), before.numpy(), rtol=1e-5, atol=1e-5)
    for k in (0, 1):
        assert float(popart.mu[k]) == pytest.approx(np.mean(seen[k]))
        assert float(popart.sigma[k]) == pytest.approx(np.std(seen[k]))
    normalised = popart.normalize(th.tensor([float(popart.mu[1])]), th.tensor([1]))
    assert normalised.item() == pytest.approx(0.0, abs=1e-6)


def test_popart_and_layer_norm_critic_in_the_policy():
    model = _two_task_mtppo(policy_kwargs=dict(popart=True, critic_layer_norm=True), fused=True)
    assert "LayerNorm critic or PopArt" in (model.backend.reason or "")
    policy = model.policy
    linears = [m for m in policy.mlp_extractor.value_net if isinstance(m, th.nn.Linear)]
    norms = [m for m in policy.mlp_extractor.value_net if isinstance(m, th.nn.LayerNorm)]
    assert len(linears) == len(norms) == 2 and all(m.bias is None for m in linears)
    assert all(float(policy.popart.count[k]) == 2 * 64 for k in range(2))  # two updates of 64 rows a task
    obs = th.as_tensor(model.task_state(1).rollout_buffer.observations[:4, 0], dtype=th.float32)
    raw = policy.value_net(policy.mlp_extractor.forward_critic(obs)).flatten()
    expected = policy.popart.sigma[1] * (policy.popart.weight[1] * raw + policy.popart.bias[1]) + policy.popart.mu[1]
    np.testing.assert_allclose(policy.predict_values(obs).flatten().detach().numpy(), expected.detach().numpy(), rtol=1e-5)


def test_options_round_trip_through_save(tmp_path):
    model = _two_task_mtppo(policy_kwargs=dict(popart=True), **VANILLA)
    model.save(tmp_path / "m")
    loaded = MTPPO.load(tmp_path / "m")
    assert loaded.update_options == UpdateOptions("max", "task", True, "stratified")
    np.testing.assert_array_equal(loaded.policy.popart.mu.numpy(), model.policy.popart.mu.numpy())
    for task in (0, 1):
        obs = model.task_raw_env(task).reset()
        np.testing.assert_array_equal(
            loaded.predict(obs, task=task, deterministic=True)[0], model.predict(obs, task=task, deterministic=True)[0]
        )
    rows = th.as_tensor(model.task_state(1).rollout_buffer.observations[:5, 0], dtype=th.float32)
    np.testing.assert_array_equal(loaded.policy.predict_values(rows).detach(), model.policy.predict_values(rows).detach())
    assert loaded.clip_range_vf(1.0) == 0.2


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("value_clip_loss", "pessimistic", "value_clip_loss must be one of"),
        ("advantage_normalization", "batch", "advantage_normalization must be one of"),
        ("minibatch_sampling", "random", "minibatch_sampling must be one of"),
        ("clip_range_vf", -1.0, "clip_range_vf must be > 0"),
    ],
)
def test_config_refuses_bad_options(key, value, message):
    with pytest.raises(ConfigError, match=message):
        validate({"envs": ["CartPole-v1"], "n_timesteps": 1000, key: value})
