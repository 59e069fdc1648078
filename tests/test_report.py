"""Table I's readings and the probability of improvement, on small hand-made metrics."""

import csv
import gzip
import shutil

import numpy as np
import pytest

from sb3_erp.experiments.metrics import MetricRows, read_metrics
from sb3_erp.experiments.report import find_runs, report, score_matrix, value_at

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness


def _record(iteration, episodes, phase, task, returns, distances, deviations):
    return {
        "iteration": iteration,
        "episodes": episodes,
        "timesteps": episodes * 50,
        "phase": phase,
        "task": task,
        "return": returns,
        "distance": distances,
        "path_deviation": deviations,
        "erp": [None, None],
    }


RECORDS = [
    _record(1, 10, "jumpstart", 0, [-10.0, None], [0.10, None], [0.20, None]),
    _record(2, 20, "jumpstart", 1, [None, -8.0], [None, 0.30], [None, 0.40]),
    _record(3, 30, "main", 0, [-6.0, -9.0], [0.05, 0.20], [0.10, 0.30]),
    _record(4, 40, "main", 1, [-7.0, -5.0], [0.08, 0.04], [0.25, 0.05]),
]


@pytest.fixture
def rows(tmp_path):
    maker = MetricRows(["A", "B"])
    path = tmp_path / "metrics.csv"
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=maker.columns)
        writer.writeheader()
        writer.writerows(maker.row(r) for r in RECORDS)
    return read_metrics(path)


def test_mean_of_task_bests(rows):
    assert value_at(rows, 40, "return", "mean-of-task-bests") == pytest.approx((-6.0 - 5.0) / 2)
    assert value_at(rows, 40, "distance", "mean-of-task-bests") == pytest.approx((0.05 + 0.04) / 2)
    assert value_at(rows, 40, "path_deviation", "mean-of-task-bests") == pytest.approx((0.10 + 0.05) / 2)
    assert value_at(rows, 35, "return") == value_at(rows, 40, "return")  # the first row reaching 35 is row 4
    assert value_at(rows, 50, "return") is None


def test_best_task(rows):
    assert value_at(rows, 40, "return", "best-task") == pytest.approx(-5.0)
    assert value_at(rows, 40, "distance", "best-task") == pytest.approx(0.04)
    assert value_at(rows, 30, "distance", "best-task") == pytest.approx(0.05)  # B's best by then: 0.20


def test_best_of_task_mean(rows):
    # Only main-loop rows have every task: (-6 - 9) / 2 = -7.5, then (-7 - 5) / 2 = -6.
    assert value_at(rows, 30, "return", "best-of-task-mean") == pytest.approx(-7.5)
    assert value_at(rows, 40, "return", "best-of-task-mean") == pytest.approx(-6.0)
    assert value_at(rows, 40, "distance", "best-of-task-mean") == pytest.approx((0.08 + 0.04) / 2)
    assert value_at(rows, 40, "path_deviation", "best-of-task-mean") == pytest.approx((0.25 + 0.05) / 2)
    assert value_at(rows, 20, "return", "best-of-task-mean") is None
    with pytest.raises(ValueError, match="reading"):
        value_at(rows, 40, "return", "median")


def test_score_matrix_is_runs_by_tasks_at_the_paper_scale(rows):
    """rliable's input: each run's per-task best so far at the threshold, in cm for distances."""
    metrics = {("m", 0): rows, ("m", 1): rows}
    np.testing.assert_allclose(score_matrix(metrics, "m", [0, 1], 40, "distance"), [[5.0, 4.0], [5.0, 4.0]])
    np.testing.assert_allclose(score_matrix(metrics, "m", [0], 30, "return"), [[-6.0, -8.0]])
    assert score_matrix(metrics, "m", [0, 1], 50, "return").shape == (0, 0)


def test_report_reads_records_from_several_folders(tmp_path):
    # Two committed records (gzipped metrics), in two folders, as the ablations are reported.
    for method, root in (("erp-bpnn", "a"), ("random-bpnn", "b")):
        for seed in (0, 1):
            dest = tmp_path / root / method / f"seed{seed}"
            dest.mkdir(parents=True)
            shutil.copy(f"docs/results/runs/{method}/seed{seed}/metrics.csv.gz", dest)
            (dest / "STATUS").write_text("finished\n")
    assert list(find_runs(tmp_path / "a", finished_only=True)) == ["erp-bpnn"]
    out = report(
        [tmp_path / "a", tmp_path / "b"], tmp_path / "out", readings=("best-task",), baseline="random-bpnn", bootstrap_reps=200
    )
    assert (out / "table1_best-task.md").read_text().startswith("Reading: best-task.")
    gap = (out / "paper_gap.md").read_text()
    assert "| best-task | " in gap and " of 8 |" in gap  # 2 methods with a paper column x 4 thresholds
    improvement = (out / "improvement.md").read_text()
    assert "| Episodic Return | 100,000 | " in improvement and "random-bpnn" in improvement
    assert "(n=2 vs 2); paired " in improvement and "(2 seeds)" in improvement  # rliable's P, then the paired test
    with gzip.open(tmp_path / "a" / "erp-bpnn" / "seed0" / "metrics.csv.gz", "rt") as f:
        assert f.readline().startswith("iteration,episodes")
    with pytest.raises(ValueError, match="more than one"):
        report([tmp_path / "a", tmp_path / "a"], tmp_path / "out2")


def test_selection_signals_on_rows_with_known_slopes():
    from sb3_erp.experiments.metaworld_report import selection_signals

    rows = []
    for it in range(1, 21):  # 4 jumpstart iterations, then a trained 3 times in 4, b every 4th
        phase = "jumpstart" if it <= 4 else "main"
        task = "b" if it % 4 == 0 else "a"
        rows.append(
            {
                "iteration": it,
                "phase": phase,
                "task": task,
                "a/return": 2.0 * it,  # recorded every iteration
                "b/return": -1.0 * it if it % 2 == 0 else None,  # every other one
                "a/erp": 0.5 if phase == "main" else None,
                "b/erp": -0.25 if phase == "main" else None,
            }
        )
    signals = selection_signals(rows, ["a", "b"], window=3)
    assert signals["a"]["trained"] == 12 / 16 and signals["b"]["trained"] == 4 / 16
    assert signals["a"]["median_raw_slope"] == 2.0 and signals["b"]["median_raw_slope"] == -1.0
    assert signals["a"]["median_erp"] == 0.5 and signals["b"]["median_erp"] == -0.25


def test_report_on_incomplete_runs_says_what_it_left_out(tmp_path):
    """A run whose metrics.csv holds only its header, and a seed folder without one, are left out
    with a warning naming them; with nothing left, one clear error (not a plotting traceback)."""
    from sb3_erp.experiments.report import ReportError

    good = tmp_path / "runs" / "erp-bpnn" / "seed0"
    good.mkdir(parents=True)
    shutil.copy("docs/results/runs/erp-bpnn/seed0/metrics.csv.gz", good)
    header = gzip.open(good / "metrics.csv.gz", "rt").readline()
    empty = tmp_path / "runs" / "erp-bpnn" / "seed1"
    empty.mkdir()
    (empty / "metrics.csv").write_text(header)
    (tmp_path / "runs" / "erp-bpnn" / "seed2").mkdir()
    with pytest.warns(UserWarning) as caught:
        out = report(tmp_path / "runs", tmp_path / "out", bootstrap_reps=50)
    messages = " ".join(str(w.message) for w in caught)
    assert "no metrics.csv (runs that never started)" in messages and "seed2" in messages
    assert "holds no iteration yet" in messages and "seed1" in messages
    assert "(n=1)" in (out / "table1.md").read_text()  # the one run with rows
    only_empty = tmp_path / "empty" / "mtppo" / "seed0"
    only_empty.mkdir(parents=True)
    (only_empty / "metrics.csv").write_text(header)
    with pytest.warns(UserWarning), pytest.raises(ReportError, match="has finished an iteration yet"):
        report(tmp_path / "empty", tmp_path / "out2")
