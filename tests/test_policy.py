import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from sb3_erp import BPNNPolicy, IndependentMlpPolicy, MultiTaskPPO, ScriptedTaskCallback
from sb3_erp.common.policies.bpnn import BPNN
from sb3_erp.envs import make_reacher_tasks

OBS = spaces.Box(-np.inf, np.inf, (16,), dtype=np.float64)
ACTS = [spaces.Box(-1, 1, (d,), dtype=np.float32) for d in (2, 3, 4)]


def make_policy(policy_class=BPNNPolicy, **kwargs):
    """The paper's modules ([2, 2, 2]) unless ``net_arch`` says otherwise."""
    return policy_class(OBS, ACTS[0], lambda _: 3e-4, action_spaces=ACTS, **{"net_arch": [2, 2, 2], **kwargs})


def reference_bpnn(net: BPNN, x: th.Tensor, task: int) -> th.Tensor:
    """Eq. 1 written out loop by loop, pair by pair, from the network's own parameters."""
    mods = net.task_modules
    n = net.n_tasks
    act = net.activation
    head = len(net.hidden)
    h = [act(x @ m.own_weight(0).T + m.own_bias(0)) for m in mods]
    for layer in range(1, head):
        new_h = []
        for m in range(n):
            pre = h[m] @ mods[m].own_weight(layer).T + mods[m].own_bias(layer)
            if net.lateral:
                for t in (t for t in range(n) if t != m):
                    pre = pre + h[t] @ mods[m].lateral_weight(layer, t).T + mods[m].lateral_bias(layer, t)
            new_h.append(act(pre))
        h = new_h
    out = h[task] @ mods[task].own_weight(head).T + mods[task].own_bias(head)
    if net.lateral_output:
        for t in (t for t in range(n) if t != task):
            out = out + h[t] @ mods[task].lateral_weight(head, t).T + mods[task].lateral_bias(head, t)
    return out


@pytest.mark.parametrize("lateral", [True, False])
@pytest.mark.parametrize("lateral_output", [True, False])
@pytest.mark.parametrize("n_tasks", [1, 3, 5])
def test_bpnn_matches_loop_reference(lateral, lateral_output, n_tasks):
    th.manual_seed(0)
    net = BPNN(n_tasks, 16, [2, 3, 2], [d % 4 + 1 for d in range(n_tasks)], lateral=lateral, lateral_output=lateral_output)
    # Random biases too, so a bias that is dropped or double-counted shows.
    with th.no_grad():
        for p in net.parameters():
            p.add_(th.randn_like(p) * 0.3)
    # In float64 the only differences left are summation order: ~1e-15, far below the tolerance.
    net.double()
    x = th.randn(7, 16, dtype=th.float64)
    for task in range(n_tasks):
        th.testing.assert_close(net(x, task), reference_bpnn(net, x, task), atol=1e-6, rtol=0)


def test_first_layer_has_no_laterals_and_counts():
    net = BPNN(3, 16, [2, 2, 2], [2, 3, 4])
    module = net.task_modules[1]
    # Layer 0 is the module's own; layers 1, 2 and the head hold the own block and two laterals.
    assert module.fused == [False, True, True, True]
    assert [tuple(w.shape) for w in module.weights] == [(2, 16), (2, 6), (2, 6), (3, 6)]
    assert [tuple(b.shape) for b in module.biases] == [(2,), (3, 2), (3, 2), (3, 3)]
    with pytest.raises(ValueError, match="no lateral"):
        module.lateral_weight(0, 0)
    assert BPNN(3, 16, [2, 2, 2], [2, 3, 4], lateral=False).task_modules[0].fused == [False] * 4
    assert BPNN(3, 16, [2, 2, 2], [2, 3, 4], lateral_output=False).task_modules[0].fused == [False, True, True, False]


@pytest.mark.parametrize("policy_class", [BPNNPolicy, IndependentMlpPolicy])
def test_output_shapes_per_task(policy_class):
    policy = make_policy(policy_class)
    obs = np.random.default_rng(0).normal(size=(5, 16))
    with pytest.raises(ValueError, match="3 tasks: pass task="):
        policy.predict(obs)
    for task, space in enumerate(ACTS):
        # predict takes the task explicitly, whatever the training loop's selected task.
        actions, _ = policy.predict(obs, task=task)
        assert actions.shape == (5, *space.shape)
        assert np.all(actions >= -1) and np.all(actions <= 1)
        assert policy.predict(obs[0], task=task)[0].shape == space.shape
        policy.set_task(task)
        a, v, logp = policy(th.as_tensor(obs, dtype=th.float32))
        assert a.shape == (5, space.shape[0]) and v.shape == (5, 1) and logp.shape == (5,)
        assert policy.log_std.shape == space.shape


def _perturb_own(policy: BPNNPolicy, task: int) -> None:
    module = policy.actor.task_modules[task]
    with th.no_grad():
        for layer in range(len(module.weights)):
            module.own_weight(layer).add_(th.randn_like(module.own_weight(layer)))
            module.own_bias(layer).add_(th.randn_like(module.own_bias(layer)))


@pytest.mark.parametrize("source, target", [(0, 2), (2, 0), (1, 0)])
def test_laterals_transfer_both_ways(source, target):
    th.manual_seed(0)
    obs = th.randn(11, 16)
    policy = make_policy()
    policy.set_task(target)
    before = policy.get_distribution(obs).distribution.mean.clone()
    _perturb_own(policy, source)
    after = policy.get_distribution(obs).distribution.mean
    assert not th.allclose(before, after)

    independent = make_policy(IndependentMlpPolicy)
    independent.set_task(target)
    before = independent.get_distribution(obs).distribution.mean.clone()
    _perturb_own(independent, source)
    assert th.equal(before, independent.get_distribution(obs).distribution.mean)


def test_freezing_sets_requires_grad_exactly():
    policy = make_policy()
    for task in range(3):
        policy.set_task(task)
        for frozen_laterals in (True, False):
            policy.freeze_laterals(frozen_laterals)
            trainable = {id(p) for p in policy.parameters() if p.requires_grad}
            expected = {id(p) for net in (policy.actor, policy.critic) for p in net.task_modules[task].parameters()}
            expected.add(id(policy.log_stds[task]))
            assert trainable == expected
            # Frozen laterals: the gradient reaches the own blocks only.
            policy.optimizer.zero_grad()
            values, log_prob, _ = policy.evaluate_actions(th.randn(4, 16), th.zeros(4, task + 2))
            (values.sum() + log_prob.sum()).backward()
            module = policy.critic.task_modules[task]
            for layer in (1, 2, 3):
                grad = module.weights[layer].grad
                assert grad[:, module._block(layer, task)].abs().sum() > 0
                laterals = [grad[:, module._block(layer, t)] for t in range(3) if t != task]
                assert all(bool((g == 0).all()) for g in laterals) == frozen_laterals


def test_trained_laterals_cannot_be_frozen_again():
    policy = make_policy()
    policy.set_task(0)
    policy.freeze_laterals(False)
    values, _, _ = policy.evaluate_actions(th.randn(4, 16), th.zeros(4, 2))
    values.sum().backward()
    policy.optimizer.step()
    with pytest.raises(RuntimeError, match="have been trained"):
        policy.freeze_laterals(True)
    with pytest.raises(ValueError, match="weight decay"):
        make_policy(optimizer_kwargs={"weight_decay": 1e-4}).freeze_laterals(True)


def _snapshot(model: MultiTaskPPO) -> tuple[dict[str, th.Tensor], dict[str, dict]]:
    params = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    index = {id(p): name for name, p in model.policy.named_parameters()}
    state = {
        index[id(p)]: {k: v.clone() if th.is_tensor(v) else v for k, v in s.items()}
        for p, s in model.policy.optimizer.state.items()
    }
    return params, state


def _expected_trainable(model: MultiTaskPPO, task: int) -> set[str]:
    index = {id(p): name for name, p in model.policy.named_parameters()}
    names = {index[id(p)] for net in (model.policy.actor, model.policy.critic) for p in net.task_modules[task].parameters()}
    names.add(index[id(model.policy.log_stds[task])])
    return names


def _lateral_entries(model: MultiTaskPPO, task: int) -> dict[str, th.Tensor]:
    """The lateral blocks of ``task``'s modules, by parameter name (cloned)."""
    out = {}
    for prefix, net in (("actor", model.policy.actor), ("critic", model.policy.critic)):
        module = net.task_modules[task]
        for layer, fused in enumerate(module.fused):
            if fused:
                for source in range(net.n_tasks):
                    if source != task:
                        out[f"{prefix}.{layer}.{source}.w"] = module.lateral_weight(layer, source).detach().clone()
                        out[f"{prefix}.{layer}.{source}.b"] = module.lateral_bias(layer, source).detach().clone()
    return out


class _Recorder(ScriptedTaskCallback):
    """Scripted task choice that also checks, after every iteration, which parameters moved."""

    def __init__(self, tasks):
        super().__init__(tasks)
        self.checked = 0
        self.before = None

    def _on_rollout_start(self) -> None:
        if self.before is None:
            self.before = _snapshot(self.model)
            self.laterals_before = {t: _lateral_entries(self.model, t) for t in range(self.model.n_tasks)}

    def _on_iteration_end(self, record):
        params, state = _snapshot(self.model)
        old_params, old_state = self.before
        allowed = _expected_trainable(self.model, record["task"])
        for name, value in params.items():
            if name in allowed:
                continue
            assert th.equal(value, old_params[name]), f"iteration {record['iteration']}: frozen {name} moved"
            assert (name in state) == (name in old_state), f"optimizer state appeared for frozen {name}"
            if name in state:
                for k in state[name]:
                    assert th.equal(th.as_tensor(state[name][k]), th.as_tensor(old_state[name][k])), f"Adam {k} of {name}"
        moved = {name for name in allowed if not th.equal(params[name], old_params[name])}
        assert any("layer0_weight" in n for n in moved)  # the own layers always train
        laterals_after = _lateral_entries(self.model, record["task"])
        laterals_moved = [k for k, v in laterals_after.items() if not th.equal(v, self.laterals_before[record["task"]][k])]
        if record["phase"] == "main":
            assert laterals_moved, "laterals into the trained module must train in the main loop"
        else:
            assert not laterals_moved, f"frozen laterals moved in the jumpstart: {laterals_moved}"
        self.before = (params, state)
        self.laterals_before = {t: _lateral_entries(self.model, t) for t in range(self.model.n_tasks)}
        self.checked += 1
        return super()._on_iteration_end(record)


def test_ppo_update_changes_only_the_selected_task():
    envs = make_reacher_tasks(n_envs=2, seed=0)
    model = MultiTaskPPO(
        "BPNNPolicy", envs, jumpstart_iterations=1, n_steps=50, batch_size=50, n_epochs=2, learning_rate=1e-2, seed=0
    )
    recorder = _Recorder([2, 0, 0, 1, 2, 1])
    model.learn(total_timesteps=10**9, callback=[recorder, _stop_after(9)])
    assert recorder.checked == 9
    assert [r["task"] for r in model.history] == [0, 1, 2, 2, 0, 0, 1, 2, 1]


def _stop_after(iterations):
    from sb3_erp import MultiTaskCallback

    class Stop(MultiTaskCallback):
        def _on_iteration_end(self, record):
            return record["iteration"] < iterations

    return Stop()


@pytest.mark.parametrize("policy", ["BPNNPolicy", "IndependentMlpPolicy"])
def test_save_load_predict_roundtrip(tmp_path, policy):
    envs = make_reacher_tasks(n_envs=2, seed=0)
    model = MultiTaskPPO(policy, envs, jumpstart_iterations=1, n_steps=50, batch_size=50, n_epochs=1, seed=1)
    model.learn(total_timesteps=10**9, callback=[ScriptedTaskCallback([1]), _stop_after(4)])
    obs = np.random.default_rng(0).normal(size=(6, 16))
    expected = [model.predict(obs, deterministic=True, task=task)[0] for task in range(3)]
    model.save(tmp_path / "model.zip")
    loaded = MultiTaskPPO.load(tmp_path / "model.zip", envs=make_reacher_tasks(n_envs=2, seed=0))
    # Freezing follows the task the policy trains: on task 1, only task 1's parameters are trainable.
    loaded.policy.set_task(1)
    assert {n for n, p in loaded.policy.named_parameters() if p.requires_grad} == _expected_trainable(loaded, 1)
    for task in range(3):
        actions = loaded.predict(obs, deterministic=True, task=task)[0]
        assert actions.shape == (6, task + 2)
        np.testing.assert_array_equal(actions, expected[task])
    # Policy-level round trip with SB3's get_parameters / set_parameters (the networks only:
    # the fresh model's normalisation statistics are its own).
    fresh = MultiTaskPPO(policy, make_reacher_tasks(n_envs=2, seed=0), seed=5)
    fresh.set_parameters(model.get_parameters())
    for task in range(3):
        np.testing.assert_array_equal(
            fresh.policy.predict(obs, deterministic=True, task=task)[0],
            model.policy.predict(obs, deterministic=True, task=task)[0],
        )


def test_policy_rejects_bad_spaces():
    with pytest.raises(TypeError, match=r"task 0: action space Dict.* is not supported"):
        space = spaces.Dict({"a": spaces.Discrete(3)})
        BPNNPolicy(OBS, space, lambda _: 1e-3, action_spaces=[space])
    with pytest.raises(ValueError, match="not the space of task 0"):
        BPNNPolicy(OBS, ACTS[1], lambda _: 1e-3, action_spaces=ACTS)
    with pytest.raises(NotImplementedError, match="gSDE"):
        make_policy(use_sde=True)


@pytest.mark.parametrize("policy_class", [BPNNPolicy, IndependentMlpPolicy])
def test_sb3_methods_take_the_task_as_an_argument(policy_class):
    """Naming the task gives what selecting it would, and selects nothing."""
    th.manual_seed(0)
    obs = th.randn(7, 16)
    policy = make_policy(policy_class)
    policy.set_task(0)
    for task in range(3):
        with th.no_grad():
            named = (
                policy.get_distribution(obs, task=task).distribution.mean,
                policy.predict_values(obs, task=task),
                policy.forward(obs, deterministic=True, task=task)[0],
            )
        assert policy.active_task == 0
        policy.set_task(task)
        with th.no_grad():
            selected = (
                policy.get_distribution(obs).distribution.mean,
                policy.predict_values(obs),
                policy.forward(obs, deterministic=True)[0],
            )
        policy.set_task(0)
        assert named[2].shape == (7, task + 2)
        for a, b in zip(named, selected):
            assert th.equal(a, b)
    with pytest.raises(ValueError, match=r"task must be an index in 0\.\.2"):
        policy.predict_values(obs, task=3)


@pytest.mark.parametrize("fused", [True, False])
def test_collect_rollouts_advances_only_the_named_tasks_state(fused):
    """A rollout of one task, named by the call, fills that task's buffer from its own last
    observations and advances them; no other task's state moves, and SB3's attributes are no task's."""
    model = MultiTaskPPO(
        "BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), n_steps=10, batch_size=20, jumpstart_iterations=1,
        seed=0, fused=fused,
    )  # fmt: skip
    model.learn(60)  # one jumpstart iteration per task: every task's env has run
    assert model._last_obs is None
    before = [(model.task_state(k).last_obs.copy(), len(model.task_state(k).ep_info_buffer)) for k in range(3)]
    start = before[2][0]
    seen = []

    class Steps(BaseCallback):
        def _on_step(self):
            seen.append((self.locals["env"] is self.model.task_envs[2], self.locals["rollout_buffer"]))
            return True

    callback = Steps()
    callback.init_callback(model)
    episodes = []
    assert model.collect_rollouts("Reacher4DoF-v0", callback, 3, episodes=episodes)
    buffer = model.task_state(2).rollout_buffer
    assert len(seen) == 3 and all(env and b is buffer for env, b in seen)
    assert buffer.pos == 3 and buffer.observations.shape[-1] == 16
    np.testing.assert_array_equal(buffer.observations[0], start)  # the rollout starts where the task stood
    assert not np.array_equal(model.task_state(2).last_obs, start)  # and advances it
    for k in (0, 1):
        np.testing.assert_array_equal(model.task_state(k).last_obs, before[k][0])
        assert len(model.task_state(k).ep_info_buffer) == before[k][1]
    assert model._last_obs is None and episodes == []  # 3 steps finish no 50-step episode
    with pytest.raises(ValueError):
        model.collect_rollouts("no-such-task", callback, 3)


@pytest.mark.parametrize(
    "old, name, new",
    [
        ("sb3_erp.common.policies", "BPNNPolicy", "sb3_erp.common.policies.bpnn_policy"),
        ("sb3_erp.common.shared_policy", "SharedMlpPolicy", "sb3_erp.common.policies.shared_policy"),
        ("sb3_erp.common.buffers", "FastRolloutBuffer", "sb3_erp.common.multitask.buffers"),
        ("sb3_erp.common.record", "IterationRecord", "sb3_erp.common.multitask.record"),
        ("sb3_erp.common.vec_env", "FastRunningMeanStd", "sb3_erp.common.multitask.vec_env"),
    ],
)
def test_files_of_earlier_versions_find_their_classes(old, name, new):
    """Model files and checkpoints pickle classes by module path: the paths earlier versions saved load the classes."""
    import importlib
    import pickle

    assert pickle.loads(f"c{old}\n{name}\n.".encode()) is getattr(importlib.import_module(new), name)
