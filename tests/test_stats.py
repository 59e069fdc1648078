"""The reports' statistics against values worked out by hand."""

import math

import numpy as np
import pytest

from sb3_erp.experiments.stats import (
    detectable_difference,
    holm,
    improvement_probability,
    iqm,
    iqm_interval,
    paired_permutation_test,
    probability_of_improvement,
    sample_std,
    sign_test,
    smallest_sign_flip_p,
)

# The command line and the harness behind it (pytest -m harness; -m 'not slow and not harness': the library).
pytestmark = pytest.mark.harness


def test_sample_std_is_ddof_1():
    assert sample_std([1.0, 2.0, 3.0, 4.0]) == pytest.approx(math.sqrt(5 / 3))  # population std: sqrt(5/4)
    assert math.isnan(sample_std([1.0]))


def test_iqm_is_the_mean_of_the_middle_half_of_all_scores():
    # 2 runs x 4 tasks: sorted 1..8, the middle half is 3, 4, 5, 6.
    scores = np.array([[1.0, 8.0, 3.0, 6.0], [2.0, 7.0, 4.0, 5.0]])
    assert iqm(scores) == pytest.approx(4.5)
    point, low, high = iqm_interval(scores, reps=500)
    assert point == pytest.approx(4.5) and low <= point <= high


def test_probability_of_improvement():
    x = np.array([[3.0], [4.0], [5.0]])
    y = np.array([[1.0], [2.0], [3.5]])
    # Pairs (x_i > y_j): 3 > 1, 2; 4 > all; 5 > all: 8 of 9.
    point, low, high = probability_of_improvement(x, y, reps=500)
    assert point == pytest.approx(8 / 9) and low <= point <= high <= 1.0
    assert probability_of_improvement(y, y, reps=50)[0] == 0.5


@pytest.mark.parametrize("runs", [(3, 3), (2, 5), (10, 10)])
def test_improvement_probability_is_rliables(runs):
    from rliable import library, metrics

    from sb3_erp.experiments.stats import _bootstrap

    rng = np.random.default_rng(runs[0] * 7 + runs[1])
    # Success rates of 50 episodes (many ties), one task whose columns are the same scores and one
    # where they are equal as sets but in another order.
    x = rng.integers(0, 51, size=(runs[0], 6)) / 50
    y = rng.integers(0, 51, size=(runs[1], 6)) / 50
    x[:, 0] = 1.0
    y[:, 0] = 1.0
    if runs[0] == runs[1]:
        y[:, 1] = x[:, 1]
        y[:, 2] = x[::-1, 2]
    assert improvement_probability(x, y) == metrics.probability_of_improvement(x, y)
    assert improvement_probability(y, x) == metrics.probability_of_improvement(y, x)
    # The same bootstrap with rliable's metric gives the same interval, bit for bit.
    ours = probability_of_improvement(x, y, reps=200, seed=3)
    points, intervals = _bootstrap(library, {"x,y": (x, y)}, metrics.probability_of_improvement, reps=200, seed=3)
    assert ours == (float(points["x,y"]), *map(float, np.ravel(intervals["x,y"])))


def test_intervals_depend_on_the_seed_only():
    # rliable resamples from numpy's global generator: without the seeding in stats, a second
    # call (or any draw before it) gave another interval for the same scores.
    rng = np.random.default_rng(1)
    x, y = rng.uniform(size=(3, 4)), rng.uniform(size=(3, 4))
    iqm_first, poi_first = iqm_interval(x, reps=300), probability_of_improvement(x, y, reps=300)
    np.random.seed(5)
    np.random.uniform(size=7)
    before = np.random.get_state()[1].copy()
    assert iqm_interval(x, reps=300) == iqm_first
    assert probability_of_improvement(x, y, reps=300) == poi_first
    assert np.array_equal(np.random.get_state()[1], before), "the caller's global generator moved"
    assert iqm_interval(x, reps=300, seed=1) != iqm_first


@pytest.mark.parametrize("reps", [0, -5, 2.5, True])
def test_bootstrap_replications_must_be_a_positive_integer(reps):
    with pytest.raises(ValueError, match="bootstrap replications must be a positive integer"):
        iqm_interval(np.ones((2, 2)), reps=reps)
    with pytest.raises(ValueError, match="bootstrap replications must be a positive integer"):
        probability_of_improvement(np.ones((2, 1)), np.zeros((2, 1)), reps=reps)


def test_paired_permutation_test_exact_values():
    # Every difference positive with 5 pairs: only the all-positive and all-negative flips are as
    # extreme, 2 of 32.
    assert paired_permutation_test([2, 3, 4, 5, 6], [1, 1, 1, 1, 1]) == pytest.approx(2 / 32)
    # Differences 1, 1, -1: |sum| 1; flips with |sum| >= 1 are all 8 (sums are odd).
    assert paired_permutation_test([1, 1, 0], [0, 0, 1]) == 1.0
    # Differences 3, 1: flips (3+1, 3-1, -3+1, -3-1) -> |4| twice of 4: p = 0.5.
    assert paired_permutation_test([3, 1], [0, 0]) == pytest.approx(0.5)
    assert paired_permutation_test([1, 2], [1, 2]) == 1.0
    with pytest.raises(ValueError, match="too many"):
        paired_permutation_test(range(21), range(21))


def test_sign_test_exact_values():
    assert sign_test([1] * 5, [0] * 5) == pytest.approx(2 / 32)  # 5 of 5 wins, two-sided
    assert sign_test([1, 1, 1, 0], [0, 0, 0, 1]) == pytest.approx(2 * 5 / 16)  # 3 wins of 4
    assert sign_test([1, 1], [1, 1]) == 1.0


def test_metaworld_comparisons_pair_methods_on_their_shared_seeds():
    from sb3_erp.experiments.metaworld_report import comparisons

    def run(a, b):
        return {"success": {"t1": a, "t2": b}, "mean_success": (a + b) / 2}

    results = {
        "x": {0: run(1.0, 1.0), 1: run(1.0, 0.5), 2: run(1.0, 1.0)},
        "y": {0: run(0.0, 0.5), 1: run(0.5, 0.5), 3: run(0.0, 0.0)},
    }
    lines = comparisons(results, ["t1", "t2"], bootstrap_reps=200)
    row_x = next(line for line in lines if line.startswith("| x |"))
    # P(x > y) over run x task scores: x never loses a pairing and wins most; on the shared seeds
    # 0 and 1 the paired differences are +75 and +25 points: every sign flip but the identity
    # and its mirror gives a smaller |mean|, so p = 2/4.
    assert "; +50.0, p 0.50 (n=2)" in row_x
    p = float(row_x.split("|")[3].split()[0])
    assert p > 0.5
    row_y = next(line for line in lines if line.startswith("| y |"))
    assert "; -50.0, p 0.50 (n=2)" in row_y and float(row_y.split("|")[2].split()[0]) == pytest.approx(1 - p)


def test_holm_adjustment_by_hand():
    # Sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04, made non-decreasing
    # (0.04 -> 0.06), then given back in the input order.
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # 0.5 x 2 = 1; 0.9 raised to keep the order
    assert holm([]) == []
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        holm([0.2, 1.5])


def test_smallest_sign_flip_p_is_what_the_test_gives_when_every_pair_agrees():
    for n in (1, 3, 6, 10):
        assert paired_permutation_test(np.arange(1.0, n + 1), np.zeros(n)) == pytest.approx(smallest_sign_flip_p(n))
    assert smallest_sign_flip_p(10) == pytest.approx(2 / 1024)
    with pytest.raises(ValueError, match="at least one pair"):
        smallest_sign_flip_p(0)


def test_metaworld_planned_comparisons_are_one_holm_family():
    from sb3_erp.experiments.metaworld_report import planned_comparisons

    def run(mean):
        return {"mean_success": mean}

    results = {
        "a": {0: run(0.9), 1: run(0.8), 2: run(0.7), 3: run(1.0)},
        "b": {0: run(0.5), 1: run(0.4), 2: run(0.6), 3: run(0.5)},
        "c": {0: run(0.6), 1: run(0.9), 5: run(0.1)},
    }
    questions = [("a vs b", "a", "b"), ("a vs c", "a", "c"), ("b vs missing", "b", "z")]
    lines = planned_comparisons(results, questions)
    rows = [line for line in lines if line.startswith("| a vs")]
    assert len(rows) == 2 and not any("missing" in line for line in lines)  # no runs: left out
    # a - b: +40, +40, +10, +50 points on 4 seeds, all positive: p = 2/16; a - c on seeds 0, 1:
    # +30, -10: the flips give |sums| 20, 40, 40, 20, so p = 1. Holm: 0.125 x 2 = 0.25, then 1.
    cells = [[c.strip() for c in line.split("|")[1:-1]] for line in rows]
    # Neither comparison could reach the family's Bonferroni level 0.025 with 4 or 2 pairs.
    assert cells[0] == ["a vs b", "a - b", "4", "+35.0", "0.125", "0.125", "0.250", "none"]
    assert cells[1] == ["a vs c", "a - c", "2", "+10.0", "1.000", "0.500", "1.000", "none"]
    assert planned_comparisons({"a": results["a"]}, questions) == []


def test_metaworld_planned_comparisons_state_what_each_could_detect():
    from sb3_erp.experiments.metaworld_report import planned_comparisons

    a = [0.9, 0.8, 0.7, 1.0, 0.6, 0.9, 0.8, 0.5]
    b = [0.5, 0.4, 0.6, 0.5, 0.7, 0.6, 0.6, 0.6]
    results = {"a": {s: {"mean_success": v} for s, v in enumerate(a)}, "b": {s: {"mean_success": v} for s, v in enumerate(b)}}
    (row,) = [line for line in planned_comparisons(results, [("a vs b", "a", "b")]) if line.startswith("| a vs b")]
    expected = detectable_difference(8, sample_std(100 * np.subtract(a, b)), alpha=0.05)  # a family of one
    assert row.split("|")[8].strip() == f"{expected:.1f}"


def test_detectable_difference_agrees_with_the_t_test_and_scales_with_the_spread():
    from statsmodels.stats.power import TTestPower

    unit = detectable_difference(10, 1.0, alpha=0.01)
    # The sign-flip test's power is close to the paired t test's at 10 pairs (1.33 sd at 0.01, 80%).
    assert unit == pytest.approx(TTestPower().solve_power(nobs=10, alpha=0.01, power=0.8), rel=0.05)
    assert detectable_difference(10, 7.5, alpha=0.01) == pytest.approx(7.5 * unit)  # the test is scale-free
    assert detectable_difference(10, 1.0, alpha=0.05) < unit  # a looser level detects less
    assert detectable_difference(10, 1.0, alpha=0.01, power=0.9) > unit
    assert detectable_difference(6, 1.0, alpha=0.01) == math.inf  # 6 pairs never give p below 0.031
    assert math.isnan(detectable_difference(10, 0.0))
    with pytest.raises(ValueError, match="1 to 14 pairs"):
        detectable_difference(15, 1.0)


def test_metaworld_planned_comparisons_task_by_task_average_to_the_family_difference():
    from sb3_erp.experiments.metaworld_report import planned_by_task, planned_comparisons

    def run(t1, t2):
        return {"success": {"t1": t1, "t2": t2}, "mean_success": (t1 + t2) / 2}

    results = {
        "a": {0: run(1.0, 0.2), 1: run(0.5, 0.8), 2: run(0.9, 0.9)},
        "b": {0: run(0.0, 0.6), 1: run(0.5, 0.2), 2: run(0.4, 0.9), 7: run(0.0, 0.0)},
    }
    questions = [("a vs b", "a", "b"), ("b vs missing", "b", "z")]
    lines = planned_by_task(results, ["t1", "t2"], questions)
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in lines if line.startswith("| a vs b")]
    # t1: +100, 0, +50 on seeds 0-2 (seed 7 unpaired); t2: -40, +60, 0.
    assert rows == [["a vs b", "a - b", "3", "+50.0 (2+/0-)", "+6.7 (1+/1-)"]]
    assert not any("missing" in line for line in lines)
    overall = next(line for line in planned_comparisons(results, questions) if line.startswith("| a vs b"))
    assert overall.split("|")[4].strip() == f"{(50.0 + 20 / 3) / 2:+.1f}"  # the mean of the task cells
    assert planned_by_task({"a": results["a"]}, ["t1", "t2"], questions) == []
