"""Aggregate scores across seeds and tasks: final scores, IQM, stratified bootstrap CIs.

Scores of several configurations on several tasks are made comparable by a per-task min–max
normalisation; the interquartile mean (IQM) of the normalised scores, with a percentile
interval from a bootstrap that resamples runs within each task, is the headline aggregate
recommended by Agarwal et al. (2021), with the probability of improvement and performance
profiles beside it. Definitions follow rliable's. numpy and scipy.

References:
    Agarwal, Schwarzer, Castro, Courville, Bellemare, "Deep Reinforcement Learning at the
    Edge of the Statistical Precipice", NeurIPS 2021 (§4: stratified bootstrap confidence
    intervals, §5: the interquartile mean).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping
from typing import Any

import numpy as np

__all__ = ["final_score", "interquartile_mean", "probability_of_improvement",
           "performance_profile", "stratified_bootstrap_ci", "per_task_bounds",
           "normalize_per_task", "ZERO_RANGE_SCORE"]

# Normalised score given to every run of a task on which all runs scored the same: such a task
# does not tell configurations apart, so it gets the middle of [0, 1] rather than looking like
# everyone failed (0) or everyone solved it (1).
ZERO_RANGE_SCORE = 0.5


def final_score(returns_by_step, last_k: int) -> np.ndarray | float:
    """Mean of the last ``last_k`` evaluations of a run.

    A run with fewer than ``last_k`` evaluations is scored on all it has (an unfinished run
    still gets a score; callers that care say how many runs were partial). Averaging several
    evaluations rather than taking the last one damps the evaluation noise of a single
    checkpoint.

    Args:
        returns_by_step: evaluation returns in step order, ``[n_evals]`` or ``[..., n_evals]``
            (the last axis is time).
        last_k: how many trailing evaluations to average, ≥ 1.

    Returns:
        A float for a 1-D input, else an array of shape ``returns_by_step.shape[:-1]``.

    Raises:
        ValueError: ``last_k`` < 1, or no evaluations.
    """
    if int(last_k) != last_k or last_k < 1:
        raise ValueError(f"last_k must be an integer ≥ 1, got {last_k!r}")
    y = np.asarray(returns_by_step, dtype=float)
    if y.ndim == 0 or y.shape[-1] == 0:
        raise ValueError("final_score: no evaluations")
    tail = y[..., -int(last_k):].mean(axis=-1)
    return float(tail) if y.ndim == 1 else tail


def interquartile_mean(x) -> float:
    """Interquartile mean as rliable defines it: ``scipy.stats.trim_mean(x, 0.25)`` over
    all values (runs × tasks flattened), i.e. the mean after dropping ⌊n/4⌋ whole values
    from each end of the sorted scores.

    Args:
        x: scores of any shape (flattened), e.g. ``[runs, tasks]`` as in rliable.

    Returns:
        The IQM as a float (for ``n < 4`` nothing is trimmed: the plain mean).

    Raises:
        ValueError: empty input or a non-finite value (drop missing runs first).

    References:
        Agarwal et al., NeurIPS 2021, §5 ("IQM discards the bottom and top 25% of the runs
        and calculates the mean score of the remaining 50%"); rliable's
        ``metrics.aggregate_iqm``.
    """
    from scipy.stats import trim_mean

    s = np.asarray(x, dtype=float).ravel()
    if s.size == 0:
        raise ValueError("interquartile_mean: no scores")
    if not np.all(np.isfinite(s)):
        raise ValueError("interquartile_mean: non-finite score (drop missing runs first)")
    return float(trim_mean(s, 0.25))


def probability_of_improvement(x, y) -> float:
    """P(X > Y): the probability that a run of X beats a run of Y on a random task.

    Per task, the Mann–Whitney statistic over all pairs of runs, ties counting ½:
    ``P_t = (#{x > y} + ½ #{x = y}) / (n_t m_t)``; the result is the mean of ``P_t`` over
    tasks (rliable's ``probability_of_improvement``). NaN entries are missing runs.

    Args:
        x, y: ``[runs, tasks]`` scores of two configurations (a 1-D input is one task); the
            run counts may differ, the tasks must agree.

    Raises:
        ValueError: different task counts, or a task where either side has no finite score.

    References:
        Agarwal et al., NeurIPS 2021, §5 and Appendix A.6 (average probability of
        improvement).
    """
    x, y = _as_matrix(x), _as_matrix(y)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"probability_of_improvement: {x.shape[1]} vs {y.shape[1]} tasks")
    per_task = []
    for j in range(x.shape[1]):
        a, b = x[np.isfinite(x[:, j]), j], y[np.isfinite(y[:, j]), j]
        if a.size == 0 or b.size == 0:
            raise ValueError(f"probability_of_improvement: task {j} has no finite score on "
                             f"one side")
        diff = a[:, None] - b[None, :]
        per_task.append((np.sum(diff > 0) + 0.5 * np.sum(diff == 0)) / diff.size)
    return float(np.mean(per_task))


def performance_profile(scores, taus) -> np.ndarray:
    """The score distribution: for each τ, the fraction of runs × tasks scoring above τ.

    Args:
        scores: normalised scores ``[runs, tasks]`` (NaN: missing, not counted).
        taus: thresholds ``[k]``.

    Returns:
        ``[k]`` fractions in [0, 1] (rliable's ``create_performance_profile`` with the score
        distribution; each task weighs by its number of runs).

    References:
        Agarwal et al., NeurIPS 2021, §5 (performance profiles, Figure 6).
    """
    s = np.asarray(scores, dtype=float).ravel()
    s = s[np.isfinite(s)]
    if s.size == 0:
        raise ValueError("performance_profile: no scores")
    return np.mean(s[None, :] > np.asarray(taus, dtype=float)[:, None], axis=1)


def _as_matrix(scores) -> np.ndarray:
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"scores must be [runs, tasks], got shape {x.shape}")
    return x


def _stratified_resamples(x: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``[reps, runs, tasks]``: each task's finite runs drawn with replacement, as many as
    it has, NaN below them."""
    columns = [x[np.isfinite(x[:, j]), j] for j in range(x.shape[1])]
    for j, col in enumerate(columns):
        if col.size == 0:
            raise ValueError(f"stratified bootstrap: task {j} has no finite score")
    samples = np.full((int(reps),) + x.shape, np.nan)
    for j, col in enumerate(columns):
        idx = rng.integers(0, col.size, size=(int(reps), col.size))
        samples[:, :col.size, j] = col[idx]
    return samples


def stratified_bootstrap_ci(scores, statistic: Callable[..., Any], reps: int = 2000,
                            alpha: float = 0.05, seed: int = 0):
    """Percentile bootstrap interval of ``statistic(scores)``, resampling runs within tasks.

    Each replicate draws, for every task independently, as many runs as that task has, with
    replacement, from that task's runs (the stratified bootstrap: the task mix is fixed, only
    the run-to-run randomness is resampled). The interval is the ``alpha/2`` and
    ``1 - alpha/2`` percentiles of the replicate statistics.

    ``scores`` may also be a tuple of score matrices (e.g. two configurations for
    `probability_of_improvement`): each is resampled independently, as rliable's
    ``StratifiedIndependentBootstrap`` does, and ``statistic`` receives the tuple unpacked.
    A statistic may return an array (e.g. a `performance_profile`); the interval is then
    elementwise.

    Missing runs may be given as NaN: a task then resamples among its finite entries only,
    keeps its own run count, and the replicate holds NaN below its resampled runs, so
    ``statistic`` must ignore NaN entries in that case.

    Args:
        scores: ``[runs, tasks]`` (a 1-D input is one task), or a tuple of such arrays.
        statistic: maps the scores to a scalar (or array), e.g. the IQM.
        reps: number of bootstrap replicates.
        alpha: 1 − confidence level (0.05: a 95% interval).
        seed: seed of the numpy generator; the same seed gives the same interval.

    Returns:
        ``(point, low, high)`` with ``point = statistic(scores)``: floats for a scalar
        statistic, arrays for an array one.

    Raises:
        ValueError: bad ``reps`` or ``alpha``, or a task without any finite score.

    References:
        Agarwal et al., NeurIPS 2021, §4 and Appendix A.4 (stratified bootstrap CIs).
    """
    if int(reps) != reps or reps < 1:
        raise ValueError(f"reps must be an integer ≥ 1, got {reps!r}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    several = isinstance(scores, tuple)
    xs = [_as_matrix(v) for v in (scores if several else (scores,))]
    rng = np.random.default_rng(seed)
    samples = [_stratified_resamples(x, int(reps), rng) for x in xs]
    stats = np.array([statistic(*[s[i] for s in samples]) for i in range(int(reps))],
                     dtype=float)
    low, high = np.percentile(stats, [100 * alpha / 2, 100 * (1 - alpha / 2)], axis=0)
    point = np.asarray(statistic(*xs), dtype=float)
    if point.ndim == 0:
        return float(point), float(low), float(high)
    return point, low, high


def per_task_bounds(scores_by_config: Mapping[Hashable, np.ndarray]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per-task (min, max) of all finite scores of all configurations; NaN where none.

    Args:
        scores_by_config: each value ``[..., tasks]`` (e.g. ``[runs, tasks]``), NaN for a
            missing run; all share the number of tasks.

    Returns:
        ``(lo, hi)``, each ``[tasks]``.
    """
    arrays = [np.asarray(v, dtype=float) for v in scores_by_config.values()]
    if not arrays:
        raise ValueError("per_task_bounds: no configurations")
    n_tasks = {a.shape[-1] if a.ndim else None for a in arrays}
    if len(n_tasks) != 1 or None in n_tasks:
        raise ValueError(f"per_task_bounds: configurations disagree on the task axis "
                         f"(last-axis sizes {sorted(map(str, n_tasks))})")
    flat = np.concatenate([a.reshape(-1, a.shape[-1]) for a in arrays])
    if flat.shape[0] == 0:
        nan = np.full(flat.shape[1], np.nan)
        return nan, nan.copy()
    finite = np.isfinite(flat)
    has = finite.any(axis=0)
    # Explicit masking instead of nanmin/nanmax: a task without scores is NaN, not a warning.
    lo = np.where(has, np.where(finite, flat, np.inf).min(axis=0), np.nan)
    hi = np.where(has, np.where(finite, flat, -np.inf).max(axis=0), np.nan)
    return lo, hi


def normalize_per_task(scores_by_config: Mapping[Hashable, np.ndarray]
                       ) -> dict[Hashable, np.ndarray]:
    """Min–max normalise every score by its task's range over all configurations.

    Rule: for task ``t``, ``lo_t`` and ``hi_t`` are the smallest and largest finite score on
    ``t`` among all entries of all configurations (every run, not per-configuration means);
    a score ``s`` becomes ``(s - lo_t) / (hi_t - lo_t)``, so every normalised score lies in
    ``[0, 1]``, the worst run on a task is 0 and the best is 1. Where ``hi_t == lo_t`` (one
    run, or all equal) every score of ``t`` becomes ``ZERO_RANGE_SCORE`` (0.5). NaN stays
    NaN.

    Args:
        scores_by_config: key → scores ``[..., tasks]``; keys may be anything hashable (the
            report uses ``(config, grid point)``).

    Returns:
        key → normalised scores of the same shape.
    """
    lo, hi = per_task_bounds(scores_by_config)
    span = hi - lo
    flat_task = ~(span > 0)  # True also where NaN (no scores): those entries are NaN anyway
    safe = np.where(flat_task, 1.0, span)
    out = {}
    for key, v in scores_by_config.items():
        a = np.asarray(v, dtype=float)
        z = (a - np.where(np.isfinite(lo), lo, 0.0)) / safe
        out[key] = np.where(np.isfinite(a), np.where(flat_task, ZERO_RANGE_SCORE, z), np.nan)
    return out
