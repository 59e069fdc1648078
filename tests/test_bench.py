import pytest

from sb3_erp.experiments.bench import bench

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness


def test_bench_reports_every_figure():
    result = bench("random-mlp", iterations=2, unfused=True)
    for key in ("seconds_per_iteration", "naive_seconds_per_iteration", "speedup", "env_steps_per_second", "peak_rss_mb"):
        assert result[key] > 0, key
    parts = sum(result[f"{k}_seconds_per_iteration"] for k in ("env", "forward", "update", "other"))
    assert abs(parts - result["seconds_per_iteration"]) < 1e-6
    # Every main-loop iteration steps 3 tasks x 8 envs x 100 steps.
    assert result["env_steps_per_second"] * result["seconds_per_iteration"] == __import__("pytest").approx(2400)
    assert result["unfused_seconds_per_iteration"] > 0


def test_bench_takes_any_shipped_task_set():
    result = bench("mtppo", iterations=2, config="hyperparams/classic_control.yml")
    assert result["config"] == "classic_control.yml" and result["speedup"] > 0
    # Every iteration steps both tasks: 2 x 8 envs x 256 steps (MTPPO trains on both, naive on one).
    assert result["env_steps_per_second"] * result["seconds_per_iteration"] == __import__("pytest").approx(4096)


def test_bench_scales_tasks_and_widths():
    result = bench("random-mlp", iterations=1, naive=False, tasks=4, width=8)
    assert (result["tasks"], result["width"]) == (4, 8)
    # 4 arms (2/3/4/2-DoF) x 8 envs x 100 steps an iteration.
    assert result["env_steps_per_second"] * result["seconds_per_iteration"] == __import__("pytest").approx(3200)


def test_bench_counts_the_fused_arithmetic():
    result = bench("erp-bpnn", iterations=1, naive=False, tasks=3, width=16)
    # 3 tasks x 16 units: the stacked layers are 48 wide; the main loop's rollouts alone hold
    # 3 x 100 steps of (2, 8, 16) @ (2, 16, 48) products.
    assert result["matmul_gflop_per_iteration"] > 3 * 100 * 2 * 2 * 8 * 16 * 48 / 1e9
    assert result["numpy_matmul_seconds_per_iteration"] > 0
    assert (
        0
        < result["fraction_of_numpy_matmul"]
        == __import__("pytest").approx(
            result["numpy_matmul_seconds_per_iteration"]
            / (result["forward_seconds_per_iteration"] + result["update_seconds_per_iteration"])
        )
    )


def test_bench_rates_the_torch_update_against_the_same_matmuls(tmp_path):
    """An update off the fused path (its options) is counted at torch's products, forward and
    backward, and timed against the same products alone; the budget's hours follow from the speed."""
    import pytest
    import yaml

    config = tmp_path / "wide.yml"
    entry = {
        "envs": ["CartPole-v1", "Acrobot-v1"],
        "n_envs": 2,
        "n_steps": 64,
        "batch_size": 64,
        "n_epochs": 2,
        "policy": "SharedMlpPolicy",
        "policy_kwargs": "dict(net_arch=[32, 32], activation_fn=nn.ReLU)",
        "n_timesteps": 256_000,
        "recompute_advantages": True,
        "jumpstart_iterations": 0,
    }
    config.write_text(yaml.safe_dump({"mtppo-wide": entry}))
    result = bench("mtppo-wide", iterations=1, naive=False, config=config, warmup=0, threads=1)
    # 2 epochs of 256 rows through two 3-layer nets (inputs 8: Acrobot's 6 and a one-hot of 2),
    # forward and backward, at least (the critic's recomputation and the heads come on top).
    macs = 8 * 32 + 32 * 32
    assert result["update_gflop_per_iteration"] > 2 * 256 * 2 * 2 * macs * 2 / 1e9
    gflop, seconds = result["update_gflop_per_iteration"], result["update_seconds_per_iteration"]
    assert result["update_gflops"] == pytest.approx(gflop / seconds)
    assert result["update_fraction_of_matmul"] == pytest.approx(
        result["update_matmul_seconds_per_iteration"] / result["update_seconds_per_iteration"]
    )
    assert 0 < result["update_fraction_of_matmul"] and result["update_matmul_gflops"] > 0
    # 1,000 iterations of 256 steps
    assert result["budget_hours"] == pytest.approx(1000 * result["seconds_per_iteration"] / 3600)
    assert result["threads"] == 1


def test_scaling_sweep_writes_table_plot_and_document_and_resumes(tmp_path, monkeypatch):
    from sb3_erp.experiments import scaling

    doc = tmp_path / "PERF.md"
    doc.write_text(f"before\n{scaling.START}\nold table\n{scaling.END}\nafter\n")
    results = scaling.sweep(
        tmp_path / "out", iterations=1, warmup=0, tasks=[3], widths=[2], methods=["random-mlp"], document=doc
    )
    assert len(results) == 1 and results[0]["seconds_per_iteration"] > 0 and results[0]["naive_seconds_per_iteration"] > 0
    assert (tmp_path / "out" / "scaling.png").stat().st_size > 0
    text = doc.read_text()
    assert text.startswith("before\n") and text.endswith("after\n") and "old table" not in text
    assert "| random-mlp | 3 | 2 |" in text
    # Resumed: a finished cell is not run again.
    monkeypatch.setattr(scaling, "run_cell", lambda *a, **k: (_ for _ in ()).throw(AssertionError("rerun")))
    assert len(scaling.sweep(tmp_path / "out", tasks=[3], widths=[2], methods=["random-mlp"])) == 1


def test_scaling_leaves_out_bpnn_cells_too_large_to_run():
    cells = __import__("sb3_erp.experiments.scaling", fromlist=["cells"]).cells()
    assert ("erp-bpnn", 50, 64) in cells and ("erp-bpnn", 30, 256) not in cells and ("random-mlp", 50, 256) in cells


def test_naive_mtppo_is_one_stock_ppo_over_every_task():
    """The stock composition MTPPO is measured against: padded observations with a one-hot id,
    each task reading its own action columns, terminal observations in the same layout."""
    import numpy as np
    from stable_baselines3 import PPO

    from sb3_erp.envs import make_reacher_tasks
    from sb3_erp.experiments.config import load_config
    from sb3_erp.experiments.naive import NaiveMTPPO, TaskConcatVecEnv

    arms = make_reacher_tasks(n_envs=2, seed=0, dofs=(2, 4), vectorized=False)
    joint = TaskConcatVecEnv(arms)
    assert joint.num_envs == 4 and joint.observation_space.shape == (16 + 2,) and joint.action_space.shape == (4,)
    obs = joint.reset()
    np.testing.assert_array_equal(obs[:, 16:], [[1, 0], [1, 0], [0, 1], [0, 1]])
    for _ in range(50):  # to the end of the 50-step episodes
        obs, _, dones, infos = joint.step(np.full((4, 4), 0.5, dtype=np.float32))
    assert dones.all()
    assert all(
        info["terminal_observation"].shape == (18,) and info["terminal_observation"][16 + (i >= 2)] == 1
        for i, info in enumerate(infos)
    )
    # Each arm's control cost (sum of a^2) counts its own columns only: 2 or 4 of 0.25.
    assert infos[0]["reward_ctrl"] == -0.5 and infos[2]["reward_ctrl"] == -1.0

    config = load_config("hyperparams/classic_control.yml", "mtppo", {"n_envs": 2, "n_steps": 16, "batch_size": 32})
    naive = NaiveMTPPO(config)
    assert isinstance(naive.model, PPO) and naive.env.num_envs == 4
    naive.iteration()
    assert naive.model.num_timesteps == 2 * 2 * 16  # both tasks' envs, one rollout each


def test_naive_composition_evaluates_as_often_as_the_config_says():
    """With eval_every, the naive loop evaluates the other tasks as MultiTaskPPO does (every k-th
    iteration, the first included), so bench compares the same work."""
    from sb3_erp.experiments.config import DEFAULT_CONFIG, load_config
    from sb3_erp.experiments.naive import NaiveMultiTask

    small = {"n_envs": 2, "n_steps": 50, "batch_size": 50, "n_epochs": 1, "eval_every": 3}
    config = load_config(DEFAULT_CONFIG, "erp-bpnn", small)
    naive = NaiveMultiTask(config=config)
    steps = []
    for _ in range(4):
        before = naive.steps
        naive.iteration()
        steps.append(naive.steps - before)
    assert steps == [300, 100, 100, 300]  # 2 envs x 50 steps trained, 2 more tasks x 100 evaluated
