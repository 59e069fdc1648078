"""The fused PPO update against SB3's autograd ``PPO.train``, from the same state."""

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EveryNTimesteps
from stable_baselines3.common.logger import Logger

from sb3_erp import PAPER_HYPERPARAMS, ERPCallback, MultiTaskPPO, ScriptedTaskCallback
from sb3_erp.common.multitask.callbacks import locals_updater
from sb3_erp.envs import make_reacher_tasks
from sb3_erp.mt_ppo.fused.support import unsupported_reason
from tests.test_mt_ppo import StopAfter


class _Capture(Logger):
    def __init__(self):
        super().__init__(folder=None, output_formats=[])

    def record(self, key, value, exclude=None):
        super().record(key, value, exclude)


def _model(policy="BPNNPolicy", jumpstart=1, iterations=5, policy_kwargs=None, **kwargs):
    # The paper's settings (the fused path's reference configuration), at toy scale.
    settings = {**PAPER_HYPERPARAMS, "n_steps": 50, "batch_size": 25, "n_epochs": 3, **kwargs}
    settings["policy_kwargs"] = {**PAPER_HYPERPARAMS["policy_kwargs"], **(policy_kwargs or {})}
    model = MultiTaskPPO(
        policy, make_reacher_tasks(n_envs=2, seed=3), **{**settings, "jumpstart_iterations": jumpstart}, seed=3
    )
    # Train a few iterations first, so Adam holds moments of several tasks.
    model.learn(10**9, callback=[ScriptedTaskCallback([2, 0, 1, 2, 1, 0, 2]), StopAfter(iterations)])
    return model


def _update(model, task, fused, state):
    """Restore ``state`` (policy, optimizer, ``task``'s buffer, numpy RNG) and run one update of ``task``; what it produced."""
    policy_state, optimizer_state, buffer_state, rng, n_updates = copy.deepcopy(state)
    model.policy.load_state_dict(policy_state)
    model.policy.optimizer.load_state_dict(optimizer_state)
    model.task_state(task).rollout_buffer.__dict__.update(buffer_state)
    np.random.set_state(rng)
    model._n_updates = n_updates
    model.fused = fused
    model.set_logger(_Capture())
    model.train(task)
    params = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    optim = {id(p): {k: v.clone() for k, v in model.policy.optimizer.state[p].items()} for p in model.policy.parameters()}
    optim = [optim[id(p)] for p in model.policy.parameters()]
    return params, optim, dict(model.logger.name_to_value), model._n_updates, np.random.get_state()[1].copy()


def _snapshot(model, task):
    buffer = model.task_state(task).rollout_buffer
    arrays = {k: copy.deepcopy(v) for k, v in buffer.__dict__.items() if isinstance(v, np.ndarray)}
    arrays["generator_ready"] = buffer.generator_ready
    return (
        copy.deepcopy(model.policy.state_dict()),
        copy.deepcopy(model.policy.optimizer.state_dict()),
        arrays,
        np.random.get_state(),
        model._n_updates,
    )


def _compare(model, task, phase_laterals_frozen, atol=2e-6, moment_atol=1e-9):
    assert unsupported_reason(model) is None
    model.policy.set_task(task)  # as train(task) selects it: trainable_parameters below are task's
    model.policy.freeze_laterals(phase_laterals_frozen)
    state = _snapshot(model, task)
    before = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
    before_optim = copy.deepcopy(model.policy.optimizer.state_dict())
    fused = _update(model, task, True, state)
    reference = _update(model, task, False, state)
    trainable = {id(p) for p in model.policy.trainable_parameters()}
    names = {id(p): n for n, p in model.policy.named_parameters()}
    moved = set()
    for p in model.policy.parameters():
        name = names[id(p)]
        a, b = fused[0][name], reference[0][name]
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=0, atol=atol, err_msg=name)
        if id(p) not in trainable:
            # Frozen: bit for bit what it was, in both paths.
            assert th.equal(a, before[name]), name
        elif not th.equal(a, before[name]):
            moved.add(name)
    assert moved, "nothing trained"
    for i, p in enumerate(model.policy.parameters()):
        sa, sb = fused[1][i], reference[1][i]
        assert sa.keys() == sb.keys(), names[id(p)]
        for key in sa:
            np.testing.assert_allclose(
                sa[key].numpy(), sb[key].numpy(), rtol=1e-4, atol=moment_atol, err_msg=f"{names[id(p)]} {key}"
            )
        if id(p) not in trainable:
            saved = before_optim["state"].get(i)
            if saved is None:
                assert not sa
            else:
                for key in sa:
                    assert th.equal(sa[key], saved[key])
    assert fused[2].keys() == reference[2].keys()
    for key, value in reference[2].items():
        np.testing.assert_allclose(fused[2][key], value, rtol=1e-4, atol=1e-6, err_msg=key)
    assert fused[3] == reference[3]
    np.testing.assert_array_equal(fused[4], reference[4])  # the same permutations were drawn
    return moved


@pytest.mark.parametrize("policy", ["BPNNPolicy", "IndependentMlpPolicy"])
@pytest.mark.parametrize("laterals_frozen", [True, False])
def test_fused_equals_autograd(policy, laterals_frozen):
    # Frozen: mid-jumpstart (task 1 trained once, laterals never); else in the main loop.
    model = _model(policy, jumpstart=2, iterations=3) if laterals_frozen else _model(policy)
    moved = _compare(model, 1, laterals_frozen)
    assert "actor.task_modules.1.layer1_weight" in moved
    assert "log_stds.1" in moved


def test_fused_laterals_frozen_do_not_move():
    model = _model("BPNNPolicy", iterations=3)  # still in the jumpstart: laterals never trained
    model.policy.freeze_laterals(True)
    module = model.policy.actor.task_modules[2]
    before = [module.lateral_weight(layer, 0).detach().clone() for layer in (1, 2, 3)]
    own_before = module.own_weight(1).detach().clone()
    model.fused = True
    model.set_logger(_Capture())
    model.train(2)
    for layer, b in zip((1, 2, 3), before):
        assert th.equal(module.lateral_weight(layer, 0), b)
    assert not th.equal(module.own_weight(1), own_before)


@pytest.mark.parametrize(
    "settings",
    [
        dict(policy_kwargs=dict(lateral_output=False)),
        dict(batch_size=30),  # 100 samples: the last minibatch is smaller
        dict(target_kl=1e-4),  # early stop inside an epoch
        dict(normalize_advantage=False, ent_coef=0.01),
        dict(policy_kwargs=dict(net_arch=[4, 3])),
    ],
)
def test_fused_equals_autograd_settings(settings):
    policy_kwargs = settings.pop("policy_kwargs", None)
    model = _model("BPNNPolicy", policy_kwargs=policy_kwargs, **settings)
    _compare(model, 0, False)


def test_fused_equals_autograd_through_torchs_blas(monkeypatch):
    """Wide modules multiply through torch's BLAS (every product here, with the threshold at 0)."""
    from sb3_erp.mt_ppo.fused import kernels

    calls = []
    original = th.matmul
    monkeypatch.setattr(kernels, "TORCH_MATMUL_MIN", 0)
    monkeypatch.setattr(kernels.th, "matmul", lambda a, b: calls.append(1) or original(a, b))
    model = _model("BPNNPolicy")
    _compare(model, 2, False)
    calls.clear()
    _update(model, 2, True, _snapshot(model, 2))
    assert calls  # the fused update went through torch


def test_unsupported_falls_back():
    model = _model("BPNNPolicy", iterations=1, clip_range_vf=0.2)
    assert "clip_range_vf" in unsupported_reason(model)
    model.set_logger(_Capture())
    model.train(0)  # SB3's train runs
    assert "train/clip_range_vf" in model.logger.name_to_value


def _trained(policy, seed, fused, jumpstart, callback):
    envs = make_reacher_tasks(n_envs=4, seed=seed)
    settings = {**PAPER_HYPERPARAMS, "jumpstart_iterations": jumpstart, "n_steps": 50, "batch_size": 25}
    model = MultiTaskPPO(policy, envs, seed=seed, fused=fused, **settings)
    return model.learn(10**9, callback=callback)


@pytest.mark.parametrize("policy", ["BPNNPolicy", "IndependentMlpPolicy"])
def test_fused_training_run_equals_sb3(policy):
    """Fused rollouts and updates against SB3's own, through a jumpstart and a main loop chosen by ERP."""

    fused, reference = (_trained(policy, 1, f, jumpstart=2, callback=[ERPCallback(), StopAfter(10)]) for f in (True, False))
    assert [r["task"] for r in fused.history] == [r["task"] for r in reference.history]
    assert [r["phase"] for r in fused.history][-1] == "main"
    for a, b in zip(fused.history, reference.history):
        for key in ("return", "distance", "path_deviation"):
            np.testing.assert_allclose(
                np.array(a[key], dtype=float), np.array(b[key], dtype=float), rtol=1e-5, atol=1e-5, err_msg=key
            )
    for (name, a), b in zip(fused.policy.state_dict().items(), reference.policy.state_dict().values()):
        np.testing.assert_allclose(a.float().numpy(), b.float().numpy(), rtol=0, atol=1e-5, err_msg=name)
    for a, b in zip(fused.task_envs, reference.task_envs):
        # The two paths' float32 roundings move the actions, hence the observations, by ~1e-8:
        # on MuJoCo 3.3.0 (the Meta-World environment) one mean of ~0.0044 differs by 1.7e-8.
        np.testing.assert_allclose(a.obs_rms.mean, b.obs_rms.mean, rtol=1e-5, atol=1e-7)
    assert fused.num_timesteps == reference.num_timesteps


def test_fused_rollout_fills_the_buffer_like_sb3():
    """One rollout from the same state: observations, actions, rewards, values, log-probs, advantages."""
    buffers = [_trained("BPNNPolicy", 5, f, jumpstart=1, callback=[StopAfter(1)]).rollout_buffer for f in (True, False)]
    for name in ("observations", "actions", "rewards", "episode_starts", "values", "log_probs", "advantages", "returns"):
        a, b = getattr(buffers[0], name), getattr(buffers[1], name)
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=name)


def test_fused_rollout_gives_callbacks_sb3s_locals():
    """Callbacks read collect_rollouts' variables by SB3's names, with the same values."""

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.seen = []

        def _on_step(self):
            loc = self.locals
            self.seen.append(
                (
                    loc["self"] is self.model,
                    loc["env"] is self.model.env,
                    loc["rollout_buffer"] is self.model.rollout_buffer,
                    loc["n_steps"],
                    loc["n_rollout_steps"],
                    loc["obs_tensor"].numpy().copy(),
                    loc["actions"].copy(),
                    loc["clipped_actions"].copy(),
                    loc["values"].numpy().ravel().copy(),
                    loc["log_probs"].numpy().copy(),
                    loc["new_obs"].copy(),
                    loc["rewards"].copy(),
                    loc["dones"].copy(),
                    len(loc["infos"]),
                )
            )
            return True

    fused, reference = Record(), Record()
    for record, flag in ((fused, True), (reference, False)):
        _trained("BPNNPolicy", 2, flag, jumpstart=1, callback=[record, StopAfter(1)])
    assert len(fused.seen) == len(reference.seen) == 50
    for a, b in zip(fused.seen, reference.seen):
        assert a[:5] == b[:5] and a[0] and a[1] and a[2] and a[-1] == b[-1] == 4
        for x, y in zip(a[5:-1], b[5:-1]):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)


class _Seen(BaseCallback):
    """Records the step index and new observations its ``locals`` hold at each step."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def _on_step(self):
        self.seen.append((self.locals["n_steps"], self.locals["new_obs"].copy()))
        return True


@pytest.mark.parametrize("own_locals", [False, True])
def test_every_callback_of_a_tree_sees_each_steps_locals(own_locals):
    """One update of the shared dict (fast path) or SB3's walk (a callback with its own
    ``update_locals``): either way every callback, nested ones included, reads this step's values."""

    class OwnLocals(_Seen):
        def update_locals(self, locals_):
            self.locals = dict(locals_)  # a dict of its own: the shared update cannot reach it

    class Probe(_Seen):
        def _on_rollout_start(self):
            update = locals_updater(tree)
            paths.append("walk" if update == tree.update_locals else "shared" if update == tree.locals.update else "?")

    leaf, nested, last, probe = _Seen(), _Seen(), OwnLocals() if own_locals else _Seen(), Probe()
    tree = CallbackList([leaf, EveryNTimesteps(1, nested), last, probe, StopAfter(1)])
    paths = []
    model = _trained("BPNNPolicy", 2, True, jumpstart=1, callback=[tree])
    assert paths == ["walk" if own_locals else "shared"]
    buffer = model.rollout_buffer  # flattened env-major by the update: back to (step, env, obs)
    observations = buffer.observations.reshape(buffer.n_envs, buffer.buffer_size, -1).swapaxes(0, 1)
    for callback in (leaf, nested, last, probe):
        assert [n for n, _ in callback.seen] == list(range(50))
        for t, (_, new_obs) in enumerate(callback.seen[:-1]):
            np.testing.assert_array_equal(new_obs, observations[t + 1])  # step t's new_obs, stored at t + 1


def test_locals_updater_walks_callbacks_that_do_not_share_the_dict():
    """Before ``on_training_start`` every callback has a dict of its own: the full walk is kept."""
    tree = CallbackList([_Seen(), _Seen()])
    assert locals_updater(tree) == tree.update_locals
    shared = {}
    for callback in (tree, *tree.callbacks):
        callback.locals = shared
    assert locals_updater(tree) == shared.update


def test_info_buffer_matches_sb3():
    """Episodes and successes are recorded as SB3 records them, reading only the finished envs."""
    from collections import deque

    from stable_baselines3.common.base_class import BaseAlgorithm

    model = MultiTaskPPO("BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), n_steps=50, batch_size=25)
    infos = [
        {"episode": {"r": 1.0, "l": 50, "t": 0.0}, "is_success": True},
        {"is_success": False},  # success of an env that is not done: SB3 ignores it
        {"episode": {"r": 2.0, "l": 50, "t": 0.0}},
        {},
    ]
    steps = [(infos, np.array([True, False, True, False])), (infos[1:2], None), (infos[:1], None)]
    slot = model.task_state(1)
    slot.ep_info_buffer, slot.ep_success_buffer = deque(maxlen=100), deque(maxlen=100)
    episodes, successes = [], []
    record = model._step_recorder(slot, episodes, successes)
    for step_infos, dones in steps:
        record(step_infos, dones)
    ours = (list(slot.ep_info_buffer), list(slot.ep_success_buffer))
    assert model.num_episodes == 3 and episodes == ours[0] and successes == ours[1]
    model.ep_info_buffer, model.ep_success_buffer = deque(maxlen=100), deque(maxlen=100)
    for step_infos, dones in steps:
        BaseAlgorithm._update_info_buffer(model, step_infos, dones)
    assert ours == (list(model.ep_info_buffer), list(model.ep_success_buffer))
    assert [e["r"] for e in ours[0]] == [1.0, 2.0, 1.0] and ours[1] == [True]


def _discrete_model(fused=True, iterations=5, seed=3):
    from stable_baselines3.common.env_util import make_vec_env

    envs = [make_vec_env(name, n_envs=2, seed=seed + 10 * k) for k, name in enumerate(("CartPole-v1", "Acrobot-v1"))]
    model = MultiTaskPPO(
        "BPNNPolicy",
        envs,
        jumpstart_iterations=1,
        n_steps=50,
        batch_size=25,
        n_epochs=3,
        ent_coef=0.01,
        seed=seed,
        fused=fused,
        policy_kwargs=dict(net_arch=[16, 16]),
    )
    return model.learn(10**9, callback=[ScriptedTaskCallback([1, 0, 1]), StopAfter(iterations)])


@pytest.mark.parametrize("task", [0, 1])
def test_fused_equals_autograd_for_categorical_heads(task):
    model = _discrete_model()
    moved = _compare(model, task, phase_laterals_frozen=False)
    assert f"actor.task_modules.{task}.head_weight" in moved
    assert "train/std" not in _update(model, task, True, _snapshot(model, task))[2]  # no Gaussian: SB3 logs no std


def test_fused_categorical_training_equals_sb3():
    fused, reference = _discrete_model(True, iterations=8), _discrete_model(False, iterations=8)
    assert [r["task"] for r in fused.history] == [r["task"] for r in reference.history]
    for a, b in zip(fused.history, reference.history):
        np.testing.assert_allclose(np.array(a["return"], dtype=float), np.array(b["return"], dtype=float), rtol=1e-6)
    for (name, a), b in zip(fused.policy.state_dict().items(), reference.policy.state_dict().values()):
        np.testing.assert_allclose(a.float().numpy(), b.float().numpy(), rtol=0, atol=1e-5, err_msg=name)
    for name in ("actions", "log_probs", "values", "advantages"):
        np.testing.assert_allclose(
            getattr(fused.rollout_buffer, name), getattr(reference.rollout_buffer, name), rtol=1e-5, atol=1e-5, err_msg=name
        )


@pytest.mark.parametrize("batched", [False, True])
def test_layouts_over_their_budget_say_so_once(batched):
    """Task-first layouts rebuilt because they do not fit the byte budget: one warning that names
    the way out; batched evaluation's canonical layouts share their hidden layers and say nothing."""
    import warnings

    model = MultiTaskPPO(
        "BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), jumpstart_iterations=1, n_steps=50, batch_size=50,
        n_epochs=1, seed=0, batched_evaluation=batched,
    )  # fmt: skip
    model._fused_backend.update.max_layout_bytes = 1  # room for one layout at a time
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(10**9, callback=[ScriptedTaskCallback([0, 1, 2, 0, 1]), StopAfter(8)])
    budget = [w for w in caught if "exceed their byte budget" in str(w.message)]
    assert len(budget) == (0 if batched else 1)
    if not batched:
        assert "batched_evaluation=True" in str(budget[0].message)


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("batched_evaluation", [False, True])
def test_callbacks_see_the_algorithms_last_observations_advance_at_every_step(fused, batched_evaluation):
    """As in SB3's collect_rollouts, at a step's on_step the task's state (its slot, trained or
    evaluated) holds the previous step's new_obs."""

    class Watch(BaseCallback):
        def __init__(self):
            super().__init__()
            self.previous, self.seen = {}, 0

        def _on_step(self):
            env = self.locals["env"]
            task = next(k for k, e in enumerate(self.model.task_envs) if e is env)
            current = self.model.task_state(task).last_obs
            if task in self.previous and self.locals["n_steps"] > 0:
                np.testing.assert_array_equal(current, self.previous[task])
                self.seen += 1
            self.previous[task] = self.locals["new_obs"].copy()
            return True

    envs = make_reacher_tasks(n_envs=2, seed=0)
    model = MultiTaskPPO("BPNNPolicy", envs, jumpstart_iterations=1, n_steps=10, batch_size=20, seed=0, fused=fused)
    model.batched_evaluation = batched_evaluation
    watch = Watch()
    model.learn(10**9, callback=[ERPCallback(window=2), StopAfter(5), watch])
    assert watch.seen == 9 * 9  # 3 jumpstart rollouts, then 2 main iterations of 3: 10 steps each, the first skipped


@pytest.mark.parametrize(
    "policy_kwargs, laterals_frozen",
    [
        (None, False),
        (None, True),
        (dict(net_arch=[4, 3]), False),
        (dict(net_arch=[3, 4]), False),
        (dict(lateral_output=False), False),
        (dict(lateral_sources=1), False),
    ],
)
def test_fused_split_of_the_frozen_block_equals_autograd(monkeypatch, policy_kwargs, laterals_frozen):
    """With the other modules' frozen block multiplied once per update (every size, here), the
    update is still SB3's, and the split is what ran."""
    from sb3_erp.mt_ppo.fused import update

    monkeypatch.setattr(update, "SPLIT_FROZEN_MIN", 0)
    taken = []
    original = update._FlatNet.freeze_rows
    monkeypatch.setattr(update._FlatNet, "freeze_rows", lambda self, x: taken.append(original(self, x)) or taken[-1])
    model = _model("BPNNPolicy", jumpstart=2, iterations=3, policy_kwargs=policy_kwargs)
    if not laterals_frozen:
        model = _model("BPNNPolicy", policy_kwargs=policy_kwargs)
    taken.clear()
    moved = _compare(model, 1, laterals_frozen)
    assert taken and all(taken)
    assert "actor.task_modules.1.layer0_weight" in moved or "actor.task_modules.1.layer1_weight" in moved


def test_fused_split_applies_to_wide_modules_by_default():
    """Three 64 x 64 modules (a 128 x 128 frozen block): split at the default threshold, still SB3's update."""
    from sb3_erp.mt_ppo.fused import update

    model = _model("BPNNPolicy", policy_kwargs=dict(net_arch=[64, 64]))
    net = update._FlatNet(update.FusedPPOUpdate().layout(model.policy, 0), model.policy.optimizer, False)
    assert net.split is not None
    _compare(model, 0, False, atol=1e-5)


def test_fused_split_is_off_for_the_papers_modules():
    from sb3_erp.mt_ppo.fused import update

    model = _model("BPNNPolicy", iterations=1)
    assert update._frozen_split(update.FusedPPOUpdate().layout(model.policy, 0)) is None


def test_the_backend_is_chosen_once_per_learn():
    """One place decides what runs rollouts and updates, at each learn() (or the first call outside one)."""
    model = MultiTaskPPO(
        "BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), jumpstart_iterations=1, n_steps=50, batch_size=50, seed=0
    )
    backend = model.backend
    assert backend.name == "fused" and backend.reason is None and model.backend is backend
    model.fused = False
    assert model.backend is backend  # until the next learn() chooses again
    model.learn(100)
    assert model.backend.name == "sb3" and model.backend.reason == "fused=False" and not model.uses_fused_path
    model.fused = True
    model.learn(100, reset_num_timesteps=False)
    assert model.backend is backend  # the fused backend again, its layouts kept
