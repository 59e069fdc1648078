"""Continual World's metrics and the lifelong sequence runner on a tiny budget."""

import math

import numpy as np
import pytest

from sb3_erp.experiments import lifelong

TINY = lifelong.TaskSequence(
    ("sb3_erp/Reacher2DoF-v0", "sb3_erp/Reacher3DoF-v0"),
    "hyperparams/reacher.yml",
    "random-bpnn",
    stage_timesteps=600,
    eval_episodes=4,
    curve_points=2,
    curve_episodes=2,
    overrides=dict(n_envs=2, n_steps=50, batch_size=50, n_epochs=1, jumpstart_iterations=2, window=2),
)


def test_continual_metrics_on_a_fixed_matrix():
    nan = math.nan
    p = np.array([[0.8, nan, nan], [0.6, 0.9, nan], [0.5, 0.7, 1.0]])
    m = lifelong.continual_metrics(p, [[0.2, 0.6], [0.5, 0.9], [1.0, 1.0]], [[0.2, 0.2], [0.5, 0.5], [0.5, 1.0]])
    assert m["average_performance"] == pytest.approx((0.5 + 0.7 + 1.0) / 3)
    assert m["forgetting_per_task"] == pytest.approx([0.3, 0.2]) and m["forgetting"] == pytest.approx(0.25)
    # (AUC - AUC_ref) / (1 - AUC_ref): (0.4 - 0.2) / 0.8, (0.7 - 0.5) / 0.5, (1 - 0.75) / 0.25
    assert m["forward_transfer_per_task"] == pytest.approx([0.25, 0.4, 1.0])
    assert m["forward_transfer"] == pytest.approx(0.55)


@pytest.mark.parametrize("method", lifelong.METHODS)
def test_every_method_runs_and_progressive_forgets_nothing(method):
    record = lifelong.run_sequence("tiny", method, 0, TINY)
    p = np.array(record["success"], dtype=float)
    assert p.shape == (2, 2) and len(record["curves"]) == 2 and all(len(c) == 2 for c in record["curves"])
    assert np.all((p[~np.isnan(p)] >= 0) & (p[~np.isnan(p)] <= 1))
    if method == "progressive":
        assert p[1, 0] == p[0, 0]  # the first task's module did not move: same evaluation
    if method == "joint":
        assert not np.isnan(p).any()


def test_records_and_report(tmp_path, monkeypatch):
    monkeypatch.setitem(lifelong.SEQUENCES, "tiny", TINY)
    written = lifelong.run("tiny", ["scratch", "progressive"], [0], tmp_path)
    assert [p.relative_to(tmp_path).as_posix() for p in written] == ["scratch/seed0.json", "progressive/seed0.json"]
    assert lifelong.run("tiny", ["scratch", "progressive"], [0], tmp_path) == []  # resumable: nothing left
    table = lifelong.report(tmp_path)
    assert "| progressive | 1 |" in table and "| scratch | 1 |" in table
