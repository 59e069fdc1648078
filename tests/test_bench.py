from sb3_erp.bench import bench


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
