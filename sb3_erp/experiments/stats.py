"""The statistics the reports state: sample standard deviations, rliable's interquartile mean,
stratified-bootstrap confidence intervals and probability of improvement, and exact paired tests.

rliable (Agarwal et al. 2021, the field's library for these) computes the IQM, its intervals and
the probability of improvement, over a ``runs x tasks`` score matrix per method; the intervals
are percentile intervals of a bootstrap stratified by task (runs resampled within each task).
Where two methods share a seed's task sequence their runs are paired, and the exact sign-flip
(permutation) test on the paired differences says how surprising the mean difference would be if
the two were exchangeable; the sign test beside it uses only the signs. A family of planned
comparisons is corrected with Holm's step-down method (statsmodels' ``multipletests``), which
bounds the chance of any false rejection in the family without assuming the tests independent.
What a comparison could have found is stated as the difference its test detects with a given
power (:func:`detectable_difference`), beside the smallest p its number of pairs allows.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

#: Bootstrap replications of every interval (rliable's default is 50,000; 2,000 keeps a report fast).
BOOTSTRAP_REPS = 2000


def sample_std(values: Sequence[float]) -> float:
    """The sample standard deviation (``ddof=1``) of ``values``; NaN for fewer than two.

    :param values: the per-seed values.
    """
    array = np.asarray(values, dtype=np.float64)
    return float(np.std(array, ddof=1)) if array.size > 1 else math.nan


def _rliable():  # imported only when a report asks for intervals (it brings pandas, seaborn, arch)
    from rliable import library, metrics

    return library, metrics


def _bootstrap(library: Any, *args: Any, seed: int, **kwargs: Any) -> Any:
    """rliable's ``get_interval_estimates``, seeded by ``seed`` whatever the caller's numpy state.

    rliable's stratified bootstraps draw their resamples from numpy's global generator
    (``np.random.choice`` in ``update_indices``, rliable 1.2.0) and ignore the ``random_state``
    they pass on to arch, so an interval depended on every random draw made before it in the
    process. The global generator is seeded here and given back as it was. Also hides arch's
    notice that rliable passes that ``RandomState`` by a deprecated keyword.

    :param library: rliable's ``library`` module.
    :param args: ``get_interval_estimates``'s arguments (scores, aggregate function).
    :param seed: seed of the bootstrap's draws.
    :param kwargs: its keyword arguments (``reps`` among them).
    """
    reps = kwargs["reps"]
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise ValueError(f"bootstrap replications must be a positive integer, got {reps!r}")
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
            return library.get_interval_estimates(*args, random_state=np.random.RandomState(seed), **kwargs)
    finally:
        np.random.set_state(state)


def iqm(scores: np.ndarray) -> float:
    """rliable's interquartile mean of a ``runs x tasks`` score matrix (the mean of the middle
    50% of all run x task scores).

    :param scores: the scores, ``(runs, tasks)``.
    """
    _, metrics = _rliable()
    return float(metrics.aggregate_iqm(np.asarray(scores, dtype=np.float64)))


def iqm_interval(scores: np.ndarray, reps: int = BOOTSTRAP_REPS, seed: int = 0) -> tuple[float, float, float]:
    """The IQM of ``scores`` and its 95% stratified-bootstrap interval (rliable's).

    :param scores: the scores, ``(runs, tasks)``.
    :param reps: bootstrap replications.
    :param seed: seed of the bootstrap.
    :return: ``(iqm, low, high)``.
    """
    library, metrics = _rliable()
    matrix = np.asarray(scores, dtype=np.float64)
    points, intervals = _bootstrap(
        library,
        {"x": matrix},
        lambda x: np.array([metrics.aggregate_iqm(x)]),
        reps=reps,
        seed=seed,
    )
    return float(points["x"][0]), float(intervals["x"][0, 0]), float(intervals["x"][1, 0])


def improvement_probability(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """rliable's ``metrics.probability_of_improvement``, the same numbers, without a scipy call
    per task: each task's Mann-Whitney U statistic of X over Y, the pairs of runs X wins plus half
    the ties, over ``runs_x x runs_y`` (0.5 where the two score columns are equal), averaged over
    tasks. rliable computes it with ``scipy.stats.mannwhitneyu``, whose exact p-value (unused)
    makes a bootstrap of a few thousand replications take tens of seconds; this one, called by the
    same bootstrap on the same resamples, milliseconds.

    :param scores_x: X's scores, ``(runs_x, tasks)``.
    :param scores_y: Y's scores, ``(runs_y, tasks)``.
    """
    x, y = np.asarray(scores_x, dtype=np.float64), np.asarray(scores_y, dtype=np.float64)
    wins = (x[:, None, :] > y[None, :, :]).sum(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).sum(axis=(0, 1))
    per_task = (wins + 0.5 * ties) / (x.shape[0] * y.shape[0])
    if x.shape == y.shape:
        per_task[np.all(x == y, axis=0)] = 0.5
    return float(np.mean(per_task))


def probability_of_improvement(
    x: np.ndarray, y: np.ndarray, reps: int = BOOTSTRAP_REPS, seed: int = 0
) -> tuple[float, float, float]:
    """P(X > Y): the probability that a run of X beats a run of Y on a task, averaged over tasks
    (rliable's, from the Mann-Whitney U statistic), with its 95% stratified-bootstrap interval.

    :param x: X's scores, ``(runs, tasks)`` (higher is better; negate a cost first).
    :param y: Y's scores, ``(runs, tasks)``.
    :param reps: bootstrap replications.
    :param seed: seed of the bootstrap.
    :return: ``(probability, low, high)``.
    """
    library, _ = _rliable()
    pair = (np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    points, intervals = _bootstrap(library, {"x,y": pair}, improvement_probability, reps=reps, seed=seed)
    low, high = np.ravel(intervals["x,y"])
    return float(points["x,y"]), float(low), float(high)


def paired_permutation_test(x: Sequence[float], y: Sequence[float]) -> float:
    """The exact two-sided sign-flip test of paired values: the share of the ``2**n`` ways of
    swapping each pair whose mean difference is at least as far from 0 as the observed one.

    :param x: one method's value per seed.
    :param y: the other's, for the same seeds in the same order.
    :return: the p value (1.0 when every difference is 0).
    """
    d = np.asarray(x, dtype=np.float64) - np.asarray(y, dtype=np.float64)
    if d.ndim != 1 or d.size == 0:
        raise ValueError(f"paired values must be two equal, non-empty 1-D sequences, got {len(x)} and {len(y)}")
    if d.size > 20:
        raise ValueError(f"the exact test enumerates 2**n sign flips; n = {d.size} is too many")
    return float(_sign_flip_p_values(d[None, :])[0])


def sign_test(x: Sequence[float], y: Sequence[float]) -> float:
    """The exact two-sided sign test of paired values (ties left out).

    :param x: one method's value per seed.
    :param y: the other's, for the same seeds.
    :return: the p value (1.0 when every pair ties).
    """
    d = np.asarray(x, dtype=np.float64) - np.asarray(y, dtype=np.float64)
    wins, losses = int((d > 0).sum()), int((d < 0).sum())
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return float(min(1.0, 2 * tail))


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p values (statsmodels' ``multipletests``): a
    hypothesis is rejected at level alpha when its adjusted p is at most alpha, and the chance of
    rejecting any true one in the family stays at most alpha.

    :param pvalues: the family's unadjusted p values.
    :return: the adjusted p values, in the same order.
    """
    values = np.asarray(pvalues, dtype=np.float64)
    if values.ndim != 1 or np.any((values < 0) | (values > 1)) or np.any(np.isnan(values)):
        raise ValueError(f"p values must be a 1-D sequence of numbers in [0, 1], got {list(pvalues)}")
    if values.size == 0:
        return []
    from statsmodels.stats.multitest import multipletests

    return [float(v) for v in multipletests(values, method="holm")[1]]


def smallest_sign_flip_p(n: int) -> float:
    """The smallest p the exact two-sided sign-flip test can give with ``n`` pairs (every
    difference of one sign): what the test can show at all with that many seeds.

    :param n: the number of pairs.
    """
    if n < 1:
        raise ValueError(f"the test needs at least one pair, got {n}")
    return min(1.0, 2.0 / 2**n)


def _sign_flip_p_values(d: np.ndarray) -> np.ndarray:
    """The exact two-sided sign-flip p of every row of ``d`` (samples x pairs), as
    :func:`paired_permutation_test` gives it for one row."""
    signs = np.array(list(itertools.product((1.0, -1.0), repeat=d.shape[1])))
    observed = np.abs(d.sum(axis=1, keepdims=True))
    # A tolerance so that flips equal to the observed sum in exact arithmetic count as "as extreme".
    tolerance = 1e-12 * np.maximum(1.0, np.abs(d).sum(axis=1, keepdims=True))
    p = np.empty(d.shape[0])
    for start in range(0, d.shape[0], 256):  # 256 samples x 2**n flips at a time bounds the memory
        block = slice(start, start + 256)
        p[block] = (np.abs(d[block] @ signs.T) >= observed[block] - tolerance[block]).mean(axis=1)
    return p


def detectable_difference(
    n: int, spread: float, alpha: float = 0.01, power: float = 0.8, samples: int = 2000, seed: int = 0
) -> float:
    """The mean paired difference that the exact sign-flip test on ``n`` pairs detects (p at
    most ``alpha``) with probability ``power``, if the paired differences were normal with
    standard deviation ``spread``: what a comparison of that many seeds could have found.

    The test is unchanged by the scale of the differences, so the answer is ``spread`` times a
    factor that depends on ``n``, ``alpha`` and ``power`` only; the factor's rejection rate is
    estimated from ``samples`` draws (the same draws at every trial difference, so the rate rises
    with the difference and a bisection finds it).

    :param n: the number of pairs (at most 14: the test enumerates ``2**n`` flips per draw).
    :param spread: the paired differences' standard deviation (e.g. the sample std observed).
    :param alpha: the level the test's p must reach; a family's Bonferroni level (alpha over the
        family's size) bounds what Holm's correction needs for any one comparison.
    :param power: the probability of detection asked for.
    :param samples: draws of ``n`` differences per trial difference.
    :param seed: the draws' seed.
    :return: the difference, in ``spread``'s units; ``inf`` when no difference reaches ``alpha``
        (the smallest p at ``n`` is above it) and ``nan`` when ``spread`` is not a positive number.
    """
    if not 1 <= n <= 14:
        raise ValueError(f"the power is computed for 1 to 14 pairs, got {n}")
    if not (0 < alpha < 1 and 0 < power < 1):
        raise ValueError(f"alpha and power must be in (0, 1), got {alpha} and {power}")
    if smallest_sign_flip_p(n) > alpha:
        return math.inf
    if not (np.isfinite(spread) and spread > 0):
        return math.nan
    noise = np.random.default_rng(seed).standard_normal((samples, n))

    def rate(shift: float) -> float:
        return float((_sign_flip_p_values(shift + noise) <= alpha).mean())

    low, high = 0.0, 1.0
    while rate(high) < power:
        low, high = high, 2 * high
    for _ in range(20):
        middle = (low + high) / 2
        low, high = (middle, high) if rate(middle) < power else (low, middle)
    return spread * high
