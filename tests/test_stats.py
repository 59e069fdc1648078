"""The reports' statistics against values worked out by hand."""

import math

import numpy as np
import pytest

from sb3_erp.experiments.stats import (
    iqm,
    iqm_interval,
    paired_permutation_test,
    probability_of_improvement,
    sample_std,
    sign_test,
)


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
