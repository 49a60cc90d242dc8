"""Aggregation: final scores, IQM (hand values and scipy), probability of improvement,
performance profiles, stratified bootstrap, normalisation."""

import numpy as np
import pytest
import scipy.stats

from pglab.results.aggregate import (
    ZERO_RANGE_SCORE,
    final_score,
    interquartile_mean,
    normalize_per_task,
    per_task_bounds,
    performance_profile,
    probability_of_improvement,
    stratified_bootstrap_ci,
)


def test_final_score_is_mean_of_last_k():
    assert final_score([0.0, 10.0, 20.0, 30.0, 40.0], 2) == pytest.approx(35.0)
    assert final_score([5.0, 7.0], 5) == pytest.approx(6.0)  # fewer than k: all of them
    np.testing.assert_allclose(final_score(np.array([[1, 2, 3], [4, 5, 9]]), 2), [2.5, 7.0])
    with pytest.raises(ValueError, match="last_k"):
        final_score([1.0], 0)
    with pytest.raises(ValueError, match="no evaluations"):
        final_score([], 3)


def test_iqm_hand_values():
    # rliable's IQM is scipy's trim_mean(·, 0.25): ⌊n/4⌋ whole values dropped per end.
    assert interquartile_mean([100.0, 3.0, 1.0, 4.0, 2.0]) == pytest.approx(3.0)  # (2+3+4)/3
    x7 = [0.0, 1.0, 2.0, 3.0, 4.0, 10.0, 100.0]
    assert interquartile_mean(x7) == pytest.approx((1 + 2 + 3 + 4 + 10) / 5)
    assert interquartile_mean(list(range(8))) == pytest.approx((2 + 3 + 4 + 5) / 4)
    assert interquartile_mean([3.0]) == 3.0
    assert interquartile_mean([1.0, 5.0]) == pytest.approx(3.0)
    assert interquartile_mean(np.full((3, 5), 0.7)) == pytest.approx(0.7)
    with pytest.raises(ValueError):
        interquartile_mean([])
    with pytest.raises(ValueError, match="non-finite"):
        interquartile_mean([1.0, np.nan])


@pytest.mark.parametrize("n", [4, 5, 7, 15, 40])
def test_iqm_equals_scipy_trim_mean(n, rng):
    x = rng.standard_normal((n, 1)) ** 3  # skewed, any shape is flattened
    assert interquartile_mean(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25, axis=None))


def test_probability_of_improvement_by_hand():
    # One task: pairs (x, y) over {1, 3} × {2, 3}: 1<2, 1<3, 3>2, 3=3 → (1 + ½) / 4.
    assert probability_of_improvement([1.0, 3.0], [2.0, 3.0]) == pytest.approx(1.5 / 4)
    # Two tasks, averaged: task 0 always wins (1), task 1 always loses (0) → ½.
    x = np.array([[5.0, 0.0], [6.0, 1.0]])
    y = np.array([[1.0, 2.0], [2.0, 3.0], [np.nan, 4.0]])   # missing run on task 0
    assert probability_of_improvement(x, y) == pytest.approx(0.5)
    assert probability_of_improvement(y, x) == pytest.approx(0.5)
    # Against scipy's Mann–Whitney U on random data: P = U / (n m).
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=7), rng.normal(0.5, size=5)
    u = scipy.stats.mannwhitneyu(a, b).statistic
    assert probability_of_improvement(a, b) == pytest.approx(u / 35)
    assert probability_of_improvement(a, b) + probability_of_improvement(b, a) == \
        pytest.approx(1.0)
    with pytest.raises(ValueError, match="tasks"):
        probability_of_improvement(np.ones((2, 2)), np.ones((2, 3)))


def test_performance_profile_by_hand_and_its_interval():
    z = np.array([[0.1, 0.9], [0.5, np.nan], [0.7, 0.3]])   # 5 finite scores
    np.testing.assert_allclose(performance_profile(z, [0.0, 0.3, 0.5, 0.95]),
                               [1.0, 3 / 5, 2 / 5, 0.0])
    taus = np.linspace(0, 1, 11)
    point, lo, hi = stratified_bootstrap_ci(
        z, lambda s: performance_profile(s, taus), reps=300, seed=1)
    assert point.shape == lo.shape == hi.shape == (11,)
    assert np.all(lo <= point + 1e-12) and np.all(point <= hi + 1e-12)
    assert np.all(np.diff(point) <= 0)       # a survival function of the scores


def test_paired_bootstrap_resamples_each_side_independently():
    rng = np.random.default_rng(2)
    x, y = rng.normal(1.0, size=(5, 3)), rng.normal(size=(5, 3))
    point, lo, hi = stratified_bootstrap_ci((x, y), probability_of_improvement, reps=400,
                                            seed=0)
    assert point == pytest.approx(probability_of_improvement(x, y))
    assert 0.0 <= lo <= point <= hi <= 1.0 and hi - lo > 0.05
    # Identical inputs on both sides still resample independently, so the interval is wide
    # around ½ rather than the single point ½.
    p, l, h = stratified_bootstrap_ci((x, x), probability_of_improvement, reps=400, seed=0)
    assert p == pytest.approx(0.5) and l < 0.45 and h > 0.55


def test_bootstrap_ci_contains_point_and_is_deterministic(rng):
    scores = rng.normal(size=(10, 3))
    point, lo, hi = stratified_bootstrap_ci(scores, interquartile_mean, reps=500, seed=3)
    assert point == pytest.approx(interquartile_mean(scores))
    assert lo < point < hi
    assert stratified_bootstrap_ci(scores, interquartile_mean, reps=500, seed=3) == (point, lo, hi)
    assert stratified_bootstrap_ci(scores, interquartile_mean, reps=500, seed=4) != (point, lo, hi)


def test_bootstrap_ci_narrows_with_more_seeds():
    draws = np.random.default_rng(0).normal(size=(200, 2))
    widths = []
    for n in (5, 20, 200):
        _, lo, hi = stratified_bootstrap_ci(draws[:n], np.mean, reps=500)
        widths.append(hi - lo)
    assert widths[0] > widths[1] > widths[2]
    # ~1/sqrt(n): 5 → 200 seeds shrinks the interval about sqrt(40) ≈ 6.3 times.
    assert 3 < widths[0] / widths[2] < 12


def test_bootstrap_is_stratified():
    # Task 0 always 0, task 1 always 1: every replicate keeps both tasks' runs, so the mean
    # is exactly ½ in every replicate (an unstratified bootstrap would vary).
    scores = np.column_stack([np.zeros(4), np.ones(4)])
    assert stratified_bootstrap_ci(scores, np.mean, reps=200) == (0.5, 0.5, 0.5)


def test_bootstrap_with_missing_runs_resamples_finite_entries_only():
    scores = np.array([[1.0, 10.0], [2.0, np.nan], [3.0, np.nan]])

    def mean_finite(s):
        return float(np.mean(s[np.isfinite(s)]))

    point, lo, hi = stratified_bootstrap_ci(scores, mean_finite, reps=300)
    assert point == pytest.approx(4.0)
    # Task 1 always contributes its single 10; task 0 resamples from {1, 2, 3}.
    assert (1 + 1 + 1 + 10) / 4 <= lo <= point <= hi <= (3 + 3 + 3 + 10) / 4
    with pytest.raises(ValueError, match="task 1"):
        stratified_bootstrap_ci(np.array([[1.0, np.nan]]), mean_finite)
    with pytest.raises(ValueError, match="alpha"):
        stratified_bootstrap_ci(scores, mean_finite, alpha=1.5)


def test_normalize_per_task_min_max_over_all_configs():
    a = np.array([[0.0, 5.0], [10.0, 5.0]])       # task 1: every score 5 → zero range
    b = np.array([[20.0, 5.0], [np.nan, np.nan]])  # a missing run
    lo, hi = per_task_bounds({"a": a, "b": b})
    np.testing.assert_array_equal(lo, [0.0, 5.0])
    np.testing.assert_array_equal(hi, [20.0, 5.0])
    z = normalize_per_task({"a": a, "b": b})
    np.testing.assert_allclose(z["a"], [[0.0, ZERO_RANGE_SCORE], [0.5, ZERO_RANGE_SCORE]])
    np.testing.assert_allclose(z["b"][0], [1.0, ZERO_RANGE_SCORE])
    assert np.isnan(z["b"][1]).all()
    # A task without any score stays NaN, without warnings.
    z = normalize_per_task({"a": np.array([[1.0, np.nan]])})
    assert np.isnan(z["a"][0, 1]) and z["a"][0, 0] == ZERO_RANGE_SCORE
    with pytest.raises(ValueError, match="task axis"):
        normalize_per_task({"a": np.zeros((2, 2)), "b": np.zeros((2, 3))})
