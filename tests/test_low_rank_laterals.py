"""Low-rank laterals (``lateral_rank=r``): the laterals into a layer as one map ``A B`` of rank r."""

import numpy as np
import pytest
import torch as th

from sb3_erp import ERPCallback, MultiTaskPPO, ScriptedTaskCallback
from sb3_erp.common.policies.bpnn import BPNN
from sb3_erp.envs import make_reacher_tasks
from sb3_erp.mt_ppo.fused.kernels import Factored
from tests.test_fused_update import _compare
from tests.test_fused_update import _model as _fused_model
from tests.test_mt_ppo import StopAfter
from tests.test_policy import _Recorder, _stop_after, reference_bpnn


def _masked_blocks(net: BPNN):
    """(name, view) of every entry of ``B`` that must stay zero: its own block and absent sources'."""
    for module in net.task_modules:
        for layer, down in enumerate(module.downs):
            if down is None:
                continue
            for source in range(net.n_tasks):
                if source == module.index or source not in module.sources:
                    yield f"{module.index}<-{source} layer {layer}", down[:, module._block(layer, source)]


@pytest.mark.parametrize("lateral_output", [True, False])
@pytest.mark.parametrize("n_tasks, sources", [(3, None), (5, None), (5, 2)])
def test_low_rank_forward_is_eq1_with_factored_laterals(lateral_output, n_tasks, sources):
    th.manual_seed(0)
    net = BPNN(n_tasks, 16, [3, 4, 3], [d % 4 + 1 for d in range(n_tasks)], lateral_output=lateral_output,
               lateral_sources=sources, lateral_rank=2)  # fmt: skip
    with th.no_grad():
        for p in net.parameters():
            p.add_(th.randn_like(p) * 0.3)
        for _, block in _masked_blocks(net):
            block.zero_()
    net.double()
    x = th.randn(7, 16, dtype=th.float64)
    for task in range(n_tasks):
        # reference_bpnn sums U^(m:t) = A B^(m:t) pair by pair; the network projects once per layer.
        th.testing.assert_close(net(x, task), reference_bpnn(net, x, task), atol=1e-6, rtol=0)


def test_shapes_rank_and_initial_scale():
    full = BPNN(6, 10, [64, 64], [3] * 6)
    low = BPNN(6, 10, [64, 64], [3] * 6, lateral_rank=4)
    module = low.task_modules[2]
    assert module.weights[1].shape == (64, 64)  # the own W alone
    assert module.downs[1].shape == (4, 6 * 64) and module.ups[1].shape == (64, 4)
    assert module.downs[0] is None  # the first layer has no laterals
    assert module.downs[2].shape == (4, 6 * 64) and module.ups[2].shape == (3, 4)  # the head's
    stacked = th.cat([module.lateral_weight(1, s) for s in module.sources], dim=1)
    assert th.linalg.matrix_rank(stacked) == 4
    # The r singular values of A B are the lateral gain, sqrt(2).
    np.testing.assert_allclose(th.linalg.svdvals(stacked)[:4].detach().numpy(), np.sqrt(2), rtol=1e-5)
    for name, block in _masked_blocks(low):
        assert th.count_nonzero(block) == 0, name
    n_full = sum(p.numel() for p in full.parameters())
    n_low = sum(p.numel() for p in low.parameters())
    assert n_low < 0.35 * n_full  # the own layers (6 x 64 x 64 each) now dominate
    assert th.count_nonzero(BPNN(3, 4, [8, 8], [1] * 3, lateral_rank=2, lateral_gain=0).task_modules[0].ups[1]) == 0


def test_rank_validation():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="lateral_rank must be a positive integer"):
            BPNN(3, 4, [8], [1] * 3, lateral_rank=bad)
    with pytest.raises(ValueError, match="needs lateral=True"):
        BPNN(3, 4, [8], [1] * 3, lateral=False, lateral_rank=2)


def test_gradients_and_frozen_laterals():
    net = BPNN(3, 5, [4, 4], [2] * 3, lateral_rank=2)
    x = th.randn(6, 5)
    for frozen in (False, True):
        net.freeze_laterals(frozen)
        net.zero_grad()
        net(x, 1).sum().backward()
        module = net.task_modules[1]
        assert module.weights[1].grad.abs().sum() > 0
        for p in (module.downs[1], module.ups[1], module.downs[2], module.ups[2]):
            assert (p.grad.abs().sum() == 0) == frozen
        for m in net.task_modules:
            if m.downs[1].grad is not None:
                assert th.count_nonzero(m.downs[1].grad[:, m._block(1, m.index)]) == 0  # the own block of B
        # Task 1's output reads the other modules' hidden layers (laterals included), not their heads.
        other = net.task_modules[0]
        assert other.weights[1].grad.abs().sum() > 0 and (other.ups[1].grad.abs().sum() > 0) != frozen
        assert other.ups[2].grad is None or th.count_nonzero(other.ups[2].grad) == 0


def test_trained_low_rank_laterals_cannot_be_frozen_again():
    net = BPNN(3, 5, [4, 4], [2] * 3, lateral_rank=1)
    optimizer = th.optim.Adam(net.parameters())
    net.freeze_laterals(True, optimizer)  # nothing trained yet
    net.freeze_laterals(False)
    net(th.randn(6, 5), 0).sum().backward()
    optimizer.step()
    with pytest.raises(RuntimeError, match="have been trained"):
        net.freeze_laterals(True, optimizer)


def _model(fused=True, **kwargs):
    return MultiTaskPPO(
        "BPNNPolicy", make_reacher_tasks(n_envs=2, seed=0), jumpstart_iterations=1, n_steps=50, batch_size=50,
        n_epochs=2, seed=0, fused=fused, policy_kwargs=dict(net_arch=[8, 8], lateral_rank=2), **kwargs,
    )  # fmt: skip


def test_ppo_update_changes_only_the_selected_task():
    model = _model(learning_rate=1e-2)
    recorder = _Recorder([2, 0, 0, 1, 2, 1])
    model.learn(total_timesteps=10**9, callback=[recorder, _stop_after(9)])
    assert recorder.checked == 9
    for net in (model.policy.actor, model.policy.critic):
        for name, block in _masked_blocks(net):
            assert th.count_nonzero(block) == 0, name


@pytest.mark.parametrize(
    "kwargs",
    [dict(net_arch=[8, 8], lateral_rank=2), dict(net_arch=[8], lateral_rank=3, lateral_sources=1),
     dict(net_arch=[8, 8], lateral_rank=2, lateral_output=False)],
)  # fmt: skip
@pytest.mark.parametrize("laterals_frozen", [True, False])
@pytest.mark.parametrize("canonical", [False, True])
def test_fused_update_equals_autograd(kwargs, laterals_frozen, canonical):
    # Frozen: mid-jumpstart (task 1 trained once, laterals never); else in the main loop.
    steps = dict(jumpstart=2, iterations=3) if laterals_frozen else {}
    model = _fused_model(policy_kwargs=kwargs, **steps)
    model.batched_evaluation = canonical  # modules stacked in task order
    # Moments to 1e-8 absolute: an entry that sums to ~3e-5 from terms of ~1e-2 (a head bias)
    # differs by a few float32 ulps of its terms between the two summation orders.
    moved = _compare(model, 1, laterals_frozen, moment_atol=1e-8)
    assert "actor.task_modules.1.layer0_weight" in moved and "log_stds.1" in moved
    factors = {n for n in moved if n.endswith(("_down", "_up"))}
    assert bool(factors) != laterals_frozen
    assert isinstance(model._fused_backend.update.layout(model.policy, 1, canonical).weights[1], Factored)


def test_fused_training_run_equals_sb3():
    """Fused rollouts and updates against SB3's own with low-rank laterals: a jumpstart, then ERP."""

    def run(fused):
        model = MultiTaskPPO(
            "BPNNPolicy", make_reacher_tasks(n_envs=4, seed=1), jumpstart_iterations=2, n_steps=50, batch_size=25,
            seed=1, fused=fused, policy_kwargs=dict(net_arch=[8, 8], lateral_rank=2),
        )  # fmt: skip
        return model.learn(10**9, callback=[ERPCallback(), StopAfter(10)])

    fused, reference = run(True), run(False)
    assert fused.uses_fused_path and not reference.uses_fused_path
    assert [r["task"] for r in fused.history] == [r["task"] for r in reference.history]
    assert fused.history[-1]["phase"] == "main"
    for a, b in zip(fused.history, reference.history):
        np.testing.assert_allclose(np.array(a["return"], float), np.array(b["return"], float), rtol=1e-5, atol=1e-5)
    for (name, a), b in zip(fused.policy.state_dict().items(), reference.policy.state_dict().values()):
        np.testing.assert_allclose(a.float().numpy(), b.float().numpy(), rtol=0, atol=1e-5, err_msg=name)


def test_batched_evaluation_is_the_sequential_one():
    def run(batched):
        model = MultiTaskPPO(
            "BPNNPolicy", make_reacher_tasks(n_envs=3, seed=7), jumpstart_iterations=1, n_steps=50, batch_size=50,
            n_epochs=2, seed=7, batched_evaluation=batched, policy_kwargs=dict(net_arch=[8, 8], lateral_rank=2),
        )  # fmt: skip
        return model.learn(10**9, callback=[ERPCallback(), StopAfter(8)])

    batched, sequential = run(True), run(False)
    assert batched._batches_evaluation()
    assert [r["task"] for r in batched.history] == [r["task"] for r in sequential.history]
    for a, b in zip(batched.history, sequential.history):
        np.testing.assert_allclose(np.array(a["return"], float), np.array(b["return"], float), rtol=1e-4, atol=1e-4)


def test_low_rank_cuts_the_fused_arithmetic(monkeypatch):
    """8 tasks of 32 units, rank 4: an iteration's matrix products (counted from the shapes, not
    timed) fall to well under half of full laterals' computed whole, which is what the factoring
    alone saves, and stay under full laterals' with the update's frozen block computed once
    (which applies to full laterals only)."""
    import sys

    from sb3_erp.experiments.bench import bench
    from sb3_erp.mt_ppo.fused import update

    def gflop(**kwargs):
        result = bench("erp-bpnn", iterations=1, naive=False, tasks=8, width=32, warmup=1, **kwargs)
        return result, result["matmul_gflop_per_iteration"]

    _, split = gflop()
    monkeypatch.setattr(update, "SPLIT_FROZEN_MIN", sys.maxsize)
    _, whole = gflop()
    low, low_gflop = gflop(lateral_rank=4)
    assert low["lateral_rank"] == 4
    assert low_gflop < 0.5 * whole and low_gflop < split < whole


def test_low_rank_round_trip(tmp_path):
    model = _model()
    model.learn(10**9, callback=[ScriptedTaskCallback([1, 2]), StopAfter(5)])
    model.save(tmp_path / "m.zip")
    loaded = MultiTaskPPO.load(tmp_path / "m.zip")
    assert loaded.policy.lateral_rank == 2
    obs = np.random.default_rng(0).normal(size=(5, 16))
    for task in range(3):
        np.testing.assert_array_equal(
            model.predict(obs, deterministic=True, task=task)[0], loaded.predict(obs, deterministic=True, task=task)[0]
        )
