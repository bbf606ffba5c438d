"""Aggregate statistics of run scores with stratified-bootstrap confidence intervals.

The methods of rliable (Agarwal et al., *Deep reinforcement learning at the edge of the
statistical precipice*, NeurIPS 2021), re-implemented because rliable 1.2.0 does not
import with pandas 3 and draws its bootstrap indices from NumPy's global RNG (its
``random_state`` argument is ignored), so its intervals are not reproducible.
``tests/benchmark/test_stats.py`` checks every point estimate here against rliable's to
1e-12 and the intervals within Monte-Carlo error (``tests/data/rliable_reference.json``).

Scores are given as a matrix ``scores[runs, tasks]`` (a 2-D array, as in rliable) or, when
the strata hold different numbers of runs, as a sequence of 1-D arrays, one per stratum
(a *list is always a list of columns*, never of rows). A stratum is what the bootstrap
never mixes: in railbench, a task x demonstration level cell, whose runs are its seeds.

Every function that draws takes an explicit ``numpy.random.Generator`` or an integer seed
(no global RNG), and draws in a fixed order, so every interval is reproducible bit for bit.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

Scores = np.ndarray | Sequence[ArrayLike]
"""A matrix ``[runs, tasks]`` or a sequence of 1-D arrays (one per stratum, ragged)."""
SeedLike = int | np.random.Generator
"""An explicit source of randomness: a Generator (consumed) or a seed (a fresh one)."""
Statistic = Callable[[Sequence[np.ndarray]], np.ndarray]
"""An aggregate over strata: each array has shape ``(..., runs_j)``; the statistic reduces
the last axis (runs) of every stratum and broadcasts over the leading ones, so the bootstrap
evaluates all its resamples in one call and the same code gives the point estimate."""

DEFAULT_REPS = 50_000
"""Bootstrap resamples of an interval (rliable's default)."""
DEFAULT_PROFILE_REPS = 2_000
"""Bootstrap resamples of a performance profile's band (rliable's default)."""
DEFAULT_CONFIDENCE = 0.95
SETTLED_DECIMALS = 9
"""Decimals an interval keeps when a rule compares it with a threshold (:func:`settled`)."""


@dataclasses.dataclass(frozen=True)
class Interval:
    """A point estimate with its percentile bootstrap confidence interval."""

    point: float
    low: float
    high: float
    confidence: float = DEFAULT_CONFIDENCE


def settled(interval: Interval) -> Interval:
    """The interval with its ends rounded to :data:`SETTLED_DECIMALS`, for a rule
    that compares them with a threshold. Success rates and the statistics built from them
    are fractions with small denominators, but their float values land a few ulps either
    side of an exact threshold (``0.4 - 0.3`` is ``0.10000000000000003``, ``0.3 - 0.2`` is
    ``0.09999999999999998``); a verdict must not turn on that. A real difference from a
    threshold is far larger than the rounding."""
    return dataclasses.replace(interval, low=round(interval.low, SETTLED_DECIMALS),
                               high=round(interval.high, SETTLED_DECIMALS))


@dataclasses.dataclass(frozen=True)
class CurveInterval:
    """Point estimates and pointwise intervals along an axis (env steps, thresholds)."""

    point: np.ndarray
    low: np.ndarray
    high: np.ndarray
    confidence: float = DEFAULT_CONFIDENCE


# --- inputs ----------------------------------------------------------------------------


def as_strata(scores: Scores) -> list[np.ndarray]:
    """The strata of ``scores`` as float 1-D arrays: the columns of a 2-D array, or the
    items of a sequence. Raises ``ValueError`` for an empty stratum or a non-finite score
    (a NaN would silently bias every statistic)."""
    if isinstance(scores, np.ndarray):
        if scores.ndim != 2:
            raise ValueError(f"a score matrix must be 2-D [runs, tasks]; got shape "
                             f"{scores.shape}")
        strata = [np.asarray(scores[:, j], dtype=float) for j in range(scores.shape[1])]
    elif isinstance(scores, Sequence) and not isinstance(scores, str | bytes):
        strata = [np.asarray(column, dtype=float) for column in scores]
        for j, column in enumerate(strata):
            if column.ndim != 1:
                raise ValueError(f"stratum {j}: expected a 1-D array of run scores; got "
                                 f"shape {column.shape}")
    else:
        raise TypeError(f"scores must be a 2-D array or a sequence of 1-D arrays; got "
                        f"{type(scores).__name__}")
    if not strata:
        raise ValueError("no strata (tasks) in the scores")
    for j, column in enumerate(strata):
        if column.size == 0:
            raise ValueError(f"stratum {j} has no runs")
        if not np.all(np.isfinite(column)):
            raise ValueError(f"stratum {j} holds a non-finite score: {column.tolist()}")
    return strata


def as_generator(rng: SeedLike) -> np.random.Generator:
    """``rng`` itself, or a fresh PCG64 generator seeded with it."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, int | np.integer) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise TypeError(f"rng must be a numpy.random.Generator or an int seed; got "
                    f"{type(rng).__name__} (no global RNG is used)")


def keyed_generator(seed: int, *keys: str) -> np.random.Generator:
    """A generator for one named quantity (a table cell, a curve), derived from a root
    seed and the names: adding or removing another cell never changes this one's draws,
    as it would if every cell consumed one shared stream in turn."""
    words = tuple(int.from_bytes(hashlib.sha256(key.encode()).digest()[:4], "little")
                  for key in keys)
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=words))


# --- aggregates (batched: reduce the last axis of each stratum) ---------------------------


def _stack_strata_means(strata: Sequence[np.ndarray]) -> np.ndarray:
    return np.stack([column.mean(axis=-1) for column in strata], axis=-1)


def _trimmed_mean(values: np.ndarray, proportion: float) -> np.ndarray:
    """``scipy.stats.trim_mean`` along the last axis: cut ``int(proportion * n)`` values
    at each end of the sorted sample."""
    count = values.shape[-1]
    cut = int(proportion * count)
    return np.sort(values, axis=-1)[..., cut:count - cut].mean(axis=-1)


def mean_statistic(strata: Sequence[np.ndarray]) -> np.ndarray:
    """rliable's ``aggregate_mean``: the mean over strata of each stratum's mean, so a
    stratum with more runs does not weigh more."""
    return _stack_strata_means(strata).mean(axis=-1)


def median_statistic(strata: Sequence[np.ndarray]) -> np.ndarray:
    """rliable's ``aggregate_median``: the median over strata of the stratum means (with
    one stratum, the mean of its runs)."""
    return np.median(_stack_strata_means(strata), axis=-1)


def iqm_statistic(strata: Sequence[np.ndarray]) -> np.ndarray:
    """rliable's ``aggregate_iqm``: the 25% trimmed mean of all scores pooled
    (``scipy.stats.trim_mean(scores, 0.25, axis=None)``). With fewer than 4 scores nothing
    is trimmed and it equals the mean."""
    return _trimmed_mean(np.concatenate(list(strata), axis=-1), 0.25)


def optimality_gap_statistic(strata: Sequence[np.ndarray], gamma: float = 1.0) -> np.ndarray:
    """rliable's ``aggregate_optimality_gap``: ``gamma - mean(min(score, gamma))`` over all
    scores pooled, i.e. the mean shortfall below ``gamma``, ``mean(max(gamma - score, 0))``;
    scores above ``gamma`` earn nothing extra."""
    pooled = np.concatenate(list(strata), axis=-1)
    return gamma - np.minimum(pooled, gamma).mean(axis=-1)


STATISTICS: Mapping[str, Statistic] = {
    "mean": mean_statistic,
    "median": median_statistic,
    "iqm": iqm_statistic,
    "optimality_gap": optimality_gap_statistic,
}
"""The aggregates by name (what ``statistic=`` accepts besides a callable)."""


def _statistic(statistic: str | Statistic) -> Statistic:
    if callable(statistic):
        return statistic
    try:
        return STATISTICS[statistic]
    except KeyError:
        raise ValueError(f"unknown statistic {statistic!r}; known: "
                         f"{', '.join(STATISTICS)}") from None


def mean(scores: Scores) -> float:
    """Mean of the per-task (per-stratum) mean scores (rliable's ``aggregate_mean``)."""
    return float(mean_statistic(as_strata(scores)))


def median(scores: Scores) -> float:
    """Median of the per-task mean scores (rliable's ``aggregate_median``): a median across
    tasks, robust to one outlying task, not a median of runs."""
    return float(median_statistic(as_strata(scores)))


def iqm(scores: Scores) -> float:
    """Interquartile mean: the mean of the middle 50% of all scores pooled (rliable's
    ``aggregate_iqm``): robust to outlying runs, yet uses half the data, unlike a median."""
    return float(iqm_statistic(as_strata(scores)))


def optimality_gap(scores: Scores, gamma: float = 1.0) -> float:
    """Mean amount by which scores fall short of ``gamma`` (rliable's
    ``aggregate_optimality_gap``); lower is better."""
    return float(optimality_gap_statistic(as_strata(scores), gamma))


def _pairwise_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + 0.5 P(X = Y) over all run pairs, along the last axes of ``x`` and ``y``:
    the Mann-Whitney U statistic over ``n_x * n_y``."""
    greater = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    ties = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return greater + 0.5 * ties


def _improvement_statistic(x_strata: Sequence[np.ndarray],
                           y_strata: Sequence[np.ndarray]) -> np.ndarray:
    per_task = [_pairwise_improvement(x, y) for x, y in zip(x_strata, y_strata, strict=True)]
    return np.stack(per_task, axis=-1).mean(axis=-1)


def _paired_strata(scores_x: Scores, scores_y: Scores) -> tuple[list[np.ndarray],
                                                                 list[np.ndarray]]:
    x_strata, y_strata = as_strata(scores_x), as_strata(scores_y)
    if len(x_strata) != len(y_strata):
        raise ValueError(f"X has {len(x_strata)} tasks (strata) and Y has {len(y_strata)}: "
                         "compare the same tasks")
    return x_strata, y_strata


def probability_of_improvement(scores_x: Scores, scores_y: Scores) -> float:
    """P(X > Y): the probability that a run of X beats a run of Y on the same task, ties
    counting one half, averaged over tasks (rliable's ``probability_of_improvement``).
    Unlike a difference of means it says how often, not by how much, so one huge run
    cannot carry it; 0.5 means no difference."""
    return float(_improvement_statistic(*_paired_strata(scores_x, scores_y)))


# --- stratified bootstrap ----------------------------------------------------------------


def _resample(strata: Sequence[np.ndarray], rng: np.random.Generator,
              reps: int) -> list[np.ndarray]:
    """``reps`` resamples of each stratum's runs, with replacement, independently per
    stratum, in stratum order. A stratum of shape ``(..., runs)`` gets shape
    ``(reps, ..., runs)``; its leading entries (e.g. the points of a curve) share the run
    indices, so a resampled curve is a whole run's curve."""
    resampled = []
    for column in strata:
        runs = column.shape[-1]
        indices = rng.integers(0, runs, size=(reps, runs))
        resampled.append(np.moveaxis(column[..., indices], -2, 0))
    return resampled


def _check_draw(reps: int, confidence: float) -> None:
    if not isinstance(reps, int | np.integer) or reps < 1:
        raise ValueError(f"reps must be a positive integer; got {reps!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1); got {confidence!r}")


def _percentiles(samples: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Percentile interval (what rliable's default ``method='percentile'`` does through
    arch): the (1 - c)/2 and (1 + c)/2 quantiles, linear interpolation."""
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(samples, [tail, 100.0 - tail], axis=0)
    return low, high


def interval_estimate(scores: Scores, statistic: str | Statistic = "iqm", *,
                      rng: SeedLike, reps: int = DEFAULT_REPS,
                      confidence: float = DEFAULT_CONFIDENCE) -> Interval:
    """A statistic with its stratified-bootstrap percentile interval: runs are resampled
    with replacement within each task column (stratum), never across, so the interval is
    the uncertainty of re-running the same tasks with new seeds (rliable's
    ``get_interval_estimates`` with ``task_bootstrap=False``). A matrix whose values are
    all equal gives [v, v]."""
    _check_draw(reps, confidence)
    strata, function = as_strata(scores), _statistic(statistic)
    samples = function(_resample(strata, as_generator(rng), reps))
    low, high = _percentiles(samples, confidence)
    return Interval(float(function(strata)), float(low), float(high), confidence)


def interval_estimates(score_dict: Mapping[str, Scores], statistic: str | Statistic = "iqm",
                       *, seed: int, reps: int = DEFAULT_REPS,
                       confidence: float = DEFAULT_CONFIDENCE) -> dict[str, Interval]:
    """:func:`interval_estimate` of each method of ``score_dict``, each with its own
    generator derived from ``seed`` and the method's name (:func:`keyed_generator`), so
    one method's interval does not depend on which other methods are in the dict."""
    return {name: interval_estimate(scores, statistic, rng=keyed_generator(seed, name),
                                    reps=reps, confidence=confidence)
            for name, scores in score_dict.items()}


def difference_interval(scores_x: Scores, scores_y: Scores,
                        statistic: str | Statistic = "iqm", *, rng: SeedLike,
                        reps: int = DEFAULT_REPS,
                        confidence: float = DEFAULT_CONFIDENCE) -> Interval:
    """``statistic(X) - statistic(Y)`` with its interval, X and Y resampled independently
    (their runs are independent samples), each within its strata; X is drawn first. This,
    not the overlap of two separate intervals, is what says whether X beats Y."""
    _check_draw(reps, confidence)
    x_strata, y_strata = _paired_strata(scores_x, scores_y)
    function, generator = _statistic(statistic), as_generator(rng)
    x_samples = function(_resample(x_strata, generator, reps))
    y_samples = function(_resample(y_strata, generator, reps))
    low, high = _percentiles(x_samples - y_samples, confidence)
    point = function(x_strata) - function(y_strata)
    return Interval(float(point), float(low), float(high), confidence)


def probability_of_improvement_interval(scores_x: Scores, scores_y: Scores, *,
                                        rng: SeedLike, reps: int = DEFAULT_REPS,
                                        confidence: float = DEFAULT_CONFIDENCE) -> Interval:
    """:func:`probability_of_improvement` with its interval: X and Y resampled
    independently within each task, X first (rliable's ``StratifiedIndependentBootstrap``,
    which ``get_interval_estimates`` uses for a pair of score matrices)."""
    _check_draw(reps, confidence)
    x_strata, y_strata = _paired_strata(scores_x, scores_y)
    generator = as_generator(rng)
    x_resampled = _resample(x_strata, generator, reps)
    y_resampled = _resample(y_strata, generator, reps)
    samples = _improvement_statistic(x_resampled, y_resampled)
    low, high = _percentiles(samples, confidence)
    point = _improvement_statistic(x_strata, y_strata)
    return Interval(float(point), float(low), float(high), confidence)


def curve_interval(curves: np.ndarray | Sequence[ArrayLike],
                   statistic: str | Statistic = "iqm", *, rng: SeedLike,
                   reps: int = DEFAULT_PROFILE_REPS,
                   confidence: float = DEFAULT_CONFIDENCE) -> CurveInterval:
    """A statistic at each point of learning curves, with pointwise bands. ``curves`` is a
    matrix ``[runs, points]`` (one stratum) or a sequence of such matrices (one per
    stratum, the same points). Whole curves are resampled: every point of a resample
    uses the same runs."""
    _check_draw(reps, confidence)
    blocks = [np.asarray(curves, dtype=float)] if isinstance(curves, np.ndarray) else [
        np.asarray(block, dtype=float) for block in curves]
    if not blocks:
        raise ValueError("no strata of curves")
    points = {block.shape[1] if block.ndim == 2 else None for block in blocks}
    if None in points or len(points) != 1 or any(block.shape[0] == 0 for block in blocks):
        raise ValueError(f"curves must be non-empty [runs, points] matrices with the same "
                         f"points; got shapes {[block.shape for block in blocks]}")
    for j, block in enumerate(blocks):
        if not np.all(np.isfinite(block)):
            raise ValueError(f"curve stratum {j} holds a non-finite score")
    strata = [block.T for block in blocks]  # (points, runs): the statistic reduces runs
    function = _statistic(statistic)
    samples = function(_resample(strata, as_generator(rng), reps))
    low, high = _percentiles(samples, confidence)
    return CurveInterval(np.asarray(function(strata), dtype=float), low, high, confidence)


# --- performance profiles ----------------------------------------------------------------


def score_distribution(scores: Scores, taus: ArrayLike) -> np.ndarray:
    """Fraction of all runs (tasks pooled) with a score strictly above each threshold tau
    (rliable's run-score distribution, ``np.mean(scores > tau)``): the whole
    distribution of outcomes, not one summary of it."""
    pooled = np.concatenate(as_strata(scores))
    thresholds = np.asarray(taus, dtype=float)
    return (pooled[None, :] > thresholds[:, None]).mean(axis=-1)


def performance_profile(scores: Scores, taus: ArrayLike, *, rng: SeedLike,
                        reps: int = DEFAULT_PROFILE_REPS,
                        confidence: float = DEFAULT_CONFIDENCE) -> CurveInterval:
    """:func:`score_distribution` over the grid ``taus`` with pointwise stratified-bootstrap
    bands (rliable's ``create_performance_profile`` with ``use_score_distribution=True``)."""
    _check_draw(reps, confidence)
    strata = as_strata(scores)
    thresholds = np.asarray(taus, dtype=float)
    if thresholds.ndim != 1 or thresholds.size == 0:
        raise ValueError(f"taus must be a non-empty 1-D grid; got shape {thresholds.shape}")

    def profile(columns: Sequence[np.ndarray]) -> np.ndarray:
        pooled = np.concatenate(list(columns), axis=-1)
        return (pooled[..., None, :] > thresholds[:, None]).mean(axis=-1)

    samples = profile(_resample(strata, as_generator(rng), reps))
    low, high = _percentiles(samples, confidence)
    return CurveInterval(profile(strata), low, high, confidence)
