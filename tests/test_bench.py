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
