"""MTPPO: SharedMlpPolicy, one network for every task, one update on every task's rollouts."""

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from sb3_erp import MTPPO, MultiTaskPPO, StopTrainingOnEpisodes
from sb3_erp.common.policies.shared_policy import SharedMlpPolicy
from sb3_erp.envs import make_reacher_tasks
from tests.test_mt_ppo import StopAfter
from tests.test_task_sets import _toy


def _model(seed=0, **kwargs):
    envs = [_toy("box", size=3, seed=seed), _toy("discrete", size=4, seed=seed + 1), _toy("box", size=2, seed=seed + 2)]
    return MTPPO("SharedMlpPolicy", envs, task_names=["a", "b", "c"], n_steps=20, batch_size=20, seed=seed, **kwargs)


def test_one_network_heads_per_action_space_and_task_ids():
    model = _model()
    policy = model.policy
    assert isinstance(policy, SharedMlpPolicy) and model.jumpstart_iterations == 0
    assert policy.head_of_task == [0, 1, 0]  # a and c act in the same Box: one head
    assert model.task_observation_space.shape == (4 + 3,)  # padded to 4, then the one-hot id
    obs = model.task_envs[1].reset()
    np.testing.assert_array_equal(obs[:, -3:], [[0, 1, 0]] * 2)


def test_every_iteration_updates_once_on_every_tasks_rollout(monkeypatch):
    from sb3_erp.mt_ppo.fused.shared_update import FusedSharedUpdate

    model = _model()
    seen = []
    original, original_fused = PPO.train, FusedSharedUpdate.train

    def note(buffer):
        ids = buffer.observations[:, 0, -3:]
        seen.append((buffer.buffer_size, ids.sum(axis=0).tolist()))

    def spy(self):
        note(self.rollout_buffer)
        original(self)

    def spy_fused(self, policy, buffer, *args, **kwargs):
        note(buffer)
        return original_fused(self, policy, buffer, *args, **kwargs)

    # SB3's update, or the fused one (the default) that computes the same.
    monkeypatch.setattr(PPO, "train", spy)
    monkeypatch.setattr(FusedSharedUpdate, "train", spy_fused)
    model.learn(10**9, callback=StopAfter(3))
    assert seen == [(120, [40.0, 40.0, 40.0])] * 3  # 3 tasks x 20 steps x 2 envs, one update each
    record = model.history[-1]
    assert record["task"] is None and record["phase"] == "main"
    assert all(v is not None for v in record["return"])
    assert [r["episodes"] for r in model.history] == [12, 24, 36]  # 4 episodes per task per iteration


def test_each_tasks_gradient_reaches_only_its_head():
    model = _model()
    model.learn(10**9, callback=StopAfter(1))
    policy = model.policy
    buffer = model.task_state(1).rollout_buffer  # task b: the discrete head
    obs = th.as_tensor(buffer.observations.reshape(-1, 7), dtype=th.float32)
    actions = th.as_tensor(buffer.actions.reshape(-1, 1), dtype=th.float32)
    policy.optimizer.zero_grad()
    values, log_prob, entropy = policy.evaluate_actions(obs, actions)
    (log_prob.sum() + values.sum() + entropy.sum()).backward()
    assert policy.action_nets[0].weight.grad is None or not policy.action_nets[0].weight.grad.any()
    assert policy.action_nets[1].weight.grad.abs().sum() > 0
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.mlp_extractor.parameters())


def test_mixed_minibatches_are_routed_to_each_tasks_head():
    model = _model()
    model.learn(10**9, callback=StopAfter(1))
    policy = model.policy
    parts = []
    for k in range(3):
        buffer = model.task_state(k).rollout_buffer
        obs = th.as_tensor(buffer.observations.reshape(-1, 7)[:6], dtype=th.float32)
        acts = th.as_tensor(buffer.actions.reshape(-1, buffer.action_dim)[:6], dtype=th.float32)
        policy.set_task(k)
        expected = policy.get_distribution(obs).log_prob(acts[:, 0].long() if k == 1 else acts)
        padded = th.zeros(6, 2)  # the widest task's actions (Box(2))
        padded[:, : acts.shape[1]] = acts
        parts.append((obs, padded, expected))
    obs = th.cat([p[0] for p in parts])
    actions = th.cat([p[1] for p in parts])
    _, log_prob, _ = policy.evaluate_actions(obs, actions)
    th.testing.assert_close(log_prob, th.cat([p[2] for p in parts]))


def test_predict_save_load_per_task(tmp_path):
    model = _model()
    model.learn(10**9, callback=StopTrainingOnEpisodes(30))
    model.save(tmp_path / "mtppo.zip")
    loaded = MTPPO.load(tmp_path / "mtppo.zip")
    for task, space in enumerate(model.task_action_spaces):
        obs = model.task_raw_env(task).reset()
        actions = model.predict(obs, task=task, deterministic=True)[0]
        assert all(space.contains(np.asarray(a, dtype=space.dtype)) for a in actions)
        np.testing.assert_array_equal(loaded.predict(obs, task=task, deterministic=True)[0], actions)


def test_mtppo_is_its_own_class_and_the_old_spelling_builds_it(tmp_path):
    """MTPPO and MultiTaskPPO share one base and no other sb3_erp class; each refuses the other's
    policies with an error naming the other; ``MultiTaskPPO("SharedMlpPolicy", ...)`` still builds
    an MTPPO that trains as one built directly, and warns; files load as the class that saved them."""
    from sb3_erp.mt_ppo import MultiTaskPPOBase

    assert issubclass(MTPPO, MultiTaskPPOBase) and issubclass(MultiTaskPPO, MultiTaskPPOBase)
    assert not issubclass(MTPPO, MultiTaskPPO) and not issubclass(MultiTaskPPO, MTPPO)
    with pytest.raises(TypeError, match=r"sb3_erp\.MultiTaskPPO"):
        MTPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0))

    class Mine(MultiTaskPPO):
        pass

    with pytest.raises(TypeError, match=r"sb3_erp\.MTPPO"):  # only MultiTaskPPO itself keeps the old spelling
        Mine(SharedMlpPolicy, make_reacher_tasks(n_envs=2, seed=0))
    direct = _model(seed=3)
    direct.learn(10**9, callback=StopAfter(2))  # before the next model is built: the same global draws
    with pytest.warns(DeprecationWarning, match=r"sb3_erp.MTPPO now"):
        envs = [_toy("box", size=3, seed=3), _toy("discrete", size=4, seed=4), _toy("box", size=2, seed=5)]
        old = MultiTaskPPO(
            "SharedMlpPolicy", envs, task_names=["a", "b", "c"], n_steps=20, batch_size=20, seed=3, jumpstart_iterations=0
        )
    assert type(old) is MTPPO
    old.learn(10**9, callback=StopAfter(2))
    for a, b in zip(direct.policy.parameters(), old.policy.parameters()):
        assert th.equal(a, b)
    with pytest.raises(ValueError, match="jumpstart_iterations must be 0"), pytest.warns(DeprecationWarning):
        MultiTaskPPO("SharedMlpPolicy", envs, jumpstart_iterations=5)
    with pytest.raises(TypeError, match="eval_every does not apply"), pytest.warns(DeprecationWarning):
        MultiTaskPPO("SharedMlpPolicy", envs, eval_every=3)
    direct.save(tmp_path / "mtppo.zip")
    bpnn = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), n_steps=8, batch_size=8)
    bpnn.save(tmp_path / "bpnn.zip")
    assert type(MultiTaskPPOBase.load(tmp_path / "mtppo.zip")) is MTPPO
    assert type(MultiTaskPPOBase.load(tmp_path / "bpnn.zip")) is MultiTaskPPO
    with pytest.warns(DeprecationWarning):
        assert type(MultiTaskPPO.load(tmp_path / "mtppo.zip")) is MTPPO
    with pytest.raises(TypeError, match=r"sb3_erp\.MultiTaskPPO"):
        MTPPO.load(tmp_path / "bpnn.zip")


def test_checkpoint_with_env_ids_continues_with_as_many_copies(tmp_path):
    model = MTPPO("SharedMlpPolicy", ["CartPole-v1", "Acrobot-v1"], n_envs=2, n_steps=32, batch_size=32, seed=0)
    model.learn(10**9, callback=StopAfter(2))
    model.save_checkpoint(tmp_path / "c.ckpt")
    resumed = MTPPO.load_checkpoint(tmp_path / "c.ckpt", envs=["CartPole-v1", "Acrobot-v1"])
    assert [env.num_envs for env in resumed.task_envs] == [2, 2]
    resumed.learn(10**9, callback=StopAfter(4), reset_num_timesteps=False)
    assert [r["iteration"] for r in resumed.history] == [1, 2, 3, 4] and resumed.shared


@pytest.mark.parametrize("fused", [True, False])
def test_every_task_continues_from_the_observation_its_env_last_gave(fused):
    """After the joint update every task's next rollout starts where its env stands (the last
    task's slot once kept the observation from before its rollout)."""
    model = MTPPO("SharedMlpPolicy", make_reacher_tasks(n_envs=2, seed=0), n_steps=20, batch_size=40, seed=0, fused=fused)
    last = {}
    for k, env in enumerate(model.task_envs):

        def step_wait(original=env.step_wait, k=k):
            out = original()
            last[k] = out[0].copy()
            return out

        env.step_wait = step_wait
    model.learn(10**9, callback=StopAfter(2))
    for k, slot in enumerate(map(model.task_state, range(model.n_tasks))):
        np.testing.assert_array_equal(slot.last_obs, last[k], err_msg=f"task {k}")


def _per_task_std_model(seed=0, **kwargs):
    from stable_baselines3.common.env_util import make_vec_env

    envs = [_toy("box", size=3, seed=seed), _toy("box", size=3, seed=seed + 1), make_vec_env("Pendulum-v1", 2, seed=seed + 2)]
    return MTPPO(
        "SharedMlpPolicy", envs, task_names=["a", "b", "c"], n_steps=20, batch_size=20, seed=seed,
        policy_kwargs=dict(log_std_per_task=True), **kwargs,
    )  # fmt: skip


def test_log_std_per_task_gives_each_task_its_own_noise():
    """a and b share a head (equal action spaces) but not a log-std; each row's log-probability
    is its task's Gaussian, by hand; only a task's own rows move its log-std."""
    model = _per_task_std_model()
    policy = model.policy
    assert policy.head_of_task == [0, 0, 1] and [p.shape[0] for p in policy.log_stds] == [2, 2, 1]
    assert len(_model().policy.log_stds) == 2  # by default one a head: a and c share it there
    with th.no_grad():
        for p, value in zip(policy.log_stds, (-1.0, 0.5, -0.3)):
            p.fill_(value)
    model.learn(10**9, callback=StopAfter(1))
    rows = [(k, model.task_state(k).rollout_buffer) for k in range(3)]
    obs = th.cat([th.as_tensor(b.observations.reshape(-1, 6)[:5]) for _, b in rows])
    actions = th.zeros(15, 2)  # the widest task's actions (Box(2))
    for i, (_, b) in enumerate(rows):
        acts = th.as_tensor(b.actions.reshape(-1, b.action_dim)[:5])
        actions[5 * i : 5 * i + 5, : acts.shape[1]] = acts
    _, log_prob, entropy = policy.evaluate_actions(obs, actions)
    with th.no_grad():
        latent = policy.mlp_extractor.forward_actor(obs)
        expected = []
        for i, (k, _) in enumerate(rows):
            head = policy.head_of_task[k]
            mean = policy.action_nets[head](latent[5 * i : 5 * i + 5])
            normal = th.distributions.Normal(mean, policy.log_stds[k].exp())
            expected.append(normal.log_prob(actions[5 * i : 5 * i + 5, : mean.shape[1]]).sum(dim=1))
    th.testing.assert_close(log_prob, th.cat(expected))
    assert len(set(entropy[::5].tolist())) == 3  # three tasks' noise, three entropies
    # The rollouts drew with each task's own noise: with nothing learnt (learning rate 0), the
    # log-probabilities the buffers hold are the update's.
    still = _per_task_std_model(learning_rate=0.0)
    with th.no_grad():
        for p, value in zip(still.policy.log_stds, (-1.0, 0.5, -0.3)):
            p.fill_(value)
    still.learn(10**9, callback=StopAfter(1))
    for k in range(3):
        b = still.task_state(k).rollout_buffer
        acts = th.zeros(b.buffer_size * b.n_envs, 2)
        acts[:, : b.action_dim] = th.as_tensor(b.actions.reshape(-1, b.action_dim))
        _, replayed, _ = still.policy.evaluate_actions(th.as_tensor(b.observations.reshape(-1, 6)), acts)
        th.testing.assert_close(replayed, th.as_tensor(b.log_probs.reshape(-1)), rtol=1e-4, atol=1e-4)
    policy.optimizer.zero_grad()
    log_prob[:5].sum().backward()  # task a's rows only
    assert policy.log_stds[0].grad.abs().sum() > 0
    assert all(p.grad is None or not p.grad.any() for p in policy.log_stds[1:])


def test_log_std_per_task_trains_apart_predicts_and_round_trips(tmp_path):
    from sb3_erp.mt_ppo.fused import shared_update

    model = _per_task_std_model()
    assert "per-task log-stds" in shared_update.unsupported_reason(model)
    model.learn(10**9, callback=StopAfter(3))
    policy = model.policy
    assert not th.equal(policy.log_stds[0], policy.log_stds[1])  # the same head, noise learnt apart
    with th.no_grad():
        policy.log_stds[1].fill_(-20.0)
    obs = model.task_raw_env(1).reset()
    sampled, mean = model.predict(obs, task=1)[0], model.predict(obs, task=1, deterministic=True)[0]
    np.testing.assert_allclose(sampled, mean, atol=1e-6)  # task b's own noise, near none
    assert not np.allclose(model.predict(obs, task=0)[0], model.predict(obs, task=0, deterministic=True)[0])
    model.save(tmp_path / "m.zip")
    loaded = MTPPO.load(tmp_path / "m.zip")
    assert loaded.policy.log_std_per_task and all(th.equal(a, b) for a, b in zip(loaded.policy.log_stds, policy.log_stds))
    for task in range(3):
        obs = model.task_raw_env(task).reset()
        np.testing.assert_array_equal(
            loaded.predict(obs, task=task, deterministic=True)[0], model.predict(obs, task=task, deterministic=True)[0]
        )
    with pytest.raises(ValueError, match=r"log_std_per_task needs Gaussian heads.*Discrete"):
        _model(policy_kwargs=dict(log_std_per_task=True))
