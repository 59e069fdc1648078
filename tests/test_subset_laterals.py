"""Subset laterals (``lateral_sources=k``): each module reads the k modules before it, cyclically."""

import numpy as np
import pytest
import torch as th

from sb3_erp import MultiTaskPPO, ScriptedTaskCallback
from sb3_erp.common.policies.bpnn import BPNN
from sb3_erp.envs import make_reacher_tasks
from tests.test_fused_update import _compare, _model
from tests.test_mt_ppo import StopAfter


def _absent_blocks(policy):
    """(name, tensor view) of every lateral block that must stay zero."""
    for net_name in ("actor", "critic"):
        net = getattr(policy, net_name)
        for module in net.task_modules:
            for layer, fused in enumerate(module.fused):
                if not fused:
                    continue
                for source in range(net.n_tasks):
                    if source != module.index and source not in module.sources:
                        yield f"{net_name} {module.index}<-{source} layer {layer}", module.lateral_weight(layer, source)
                        yield f"{net_name} {module.index}<-{source} bias {layer}", module.lateral_bias(layer, source)


def test_sources_and_what_a_task_reads():
    net = BPNN(n_tasks=5, in_dim=3, hidden=[4, 4, 4], out_dims=[1] * 5, lateral_sources=1)
    assert [m.sources for m in net.task_modules] == [[4], [0], [1], [2], [3]]
    # Head <- 4 (layer 2), layer 2 of {0, 4} <- 3 (layer 1), layer 1 of {0, 3, 4} <- 2.
    assert net.reads(0) == [0, 2, 3, 4]
    assert BPNN(n_tasks=5, in_dim=3, hidden=[4], out_dims=[1] * 5, lateral_sources=2).reads(1) == [1, 0, 4]
    assert BPNN(n_tasks=5, in_dim=3, hidden=[4], out_dims=[1] * 5).reads(2) == [2, 0, 1, 3, 4]
    with pytest.raises(ValueError, match=r"lateral_sources must be in 1\.\.4"):
        BPNN(n_tasks=5, in_dim=3, hidden=[4], out_dims=[1] * 5, lateral_sources=5)


@pytest.mark.parametrize("fused", [True, False])
def test_absent_laterals_stay_zero_through_training(fused):
    envs = make_reacher_tasks(n_envs=2, seed=0, dofs=(2, 3, 4, 2))
    model = MultiTaskPPO(
        "BPNNPolicy", envs, n_steps=50, batch_size=50, n_epochs=2, seed=0, fused=fused, jumpstart_iterations=1,
        task_names=list("abcd"), policy_kwargs=dict(net_arch=[8, 8], lateral_sources=1),
    )  # fmt: skip
    model.learn(10**9, callback=[ScriptedTaskCallback([0, 1, 2, 3, 0, 1]), StopAfter(10)])
    blocks = list(_absent_blocks(model.policy))
    assert blocks
    for name, block in blocks:
        assert th.count_nonzero(block) == 0, name
    # ... while the present laterals trained.
    module = model.policy.actor.task_modules[1]
    assert th.count_nonzero(module.lateral_weight(1, 0)) > 0


def test_fused_equals_autograd_with_subset_laterals():
    # 3 tasks, one hidden layer: task 1's head reads modules 1 and 0 only.
    model = _model(policy_kwargs=dict(net_arch=[8], lateral_sources=1))
    moved = _compare(model, 1, False)
    assert "actor.task_modules.1.head_weight" in moved
    layout = model._fused_backend.update.layout(model.policy, 1)
    assert layout.weights[0].shape[2] == 2 * 8  # two modules stacked, not three


def test_subset_laterals_round_trip(tmp_path):
    model = _model(policy_kwargs=dict(net_arch=[8], lateral_sources=1), iterations=2)
    model.save(tmp_path / "m.zip")
    loaded = MultiTaskPPO.load(tmp_path / "m.zip")
    assert loaded.policy.lateral_sources == 1
    obs = np.zeros((3, 16), dtype=np.float32)
    for task in range(3):
        a, _ = model.policy.predict(obs, deterministic=True, task=task)
        b, _ = loaded.policy.predict(obs, deterministic=True, task=task)
        np.testing.assert_array_equal(a, b)


def test_subset_laterals_cut_the_fused_arithmetic():
    """At 8 tasks, one source each: a task stacks 3 modules ([16, 16]) instead of 8, so an
    iteration's matrix products shrink by well over half (counted from the shapes, not timed)."""
    from sb3_erp.experiments.bench import bench

    full = bench("erp-bpnn", iterations=1, naive=False, tasks=8, width=16, warmup=1)
    subset = bench("erp-bpnn", iterations=1, naive=False, tasks=8, width=16, warmup=1, lateral_sources=1)
    assert subset["lateral_sources"] == 1
    assert subset["matmul_gflop_per_iteration"] < 0.5 * full["matmul_gflop_per_iteration"]
