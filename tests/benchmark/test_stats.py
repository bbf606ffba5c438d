"""benchmark.report.stats: hand-computed cases, and rliable's own numbers.

The rliable numbers are in tests/data/rliable_reference.json, written by
tests/data/make_rliable_reference.py in a virtualenv of its own (rliable 1.2.0 does not
import with the project's pandas 3).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmark.report import stats

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "rliable_reference.json"
EXACT = 1e-12


# --- point estimates, by hand --------------------------------------------------------------


def test_iqm_of_eight_values_is_the_mean_of_the_middle_four():
    values = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 10.0]  # the outlier is trimmed away
    matrix = np.array(values).reshape(4, 2)  # pooled over tasks: the layout does not matter
    assert stats.iqm(matrix) == pytest.approx((0.3 + 0.4 + 0.5 + 0.6) / 4, abs=EXACT)
    assert stats.iqm([values[:3], values[3:]]) == pytest.approx(0.45, abs=EXACT)


def test_iqm_trims_int_of_a_quarter_at_each_end():
    assert stats.iqm([[0.0, 0.3, 0.9]]) == pytest.approx(0.4, abs=EXACT)  # 3 runs: the mean
    # 6 runs: int(1.5) = 1 cut at each end.
    assert stats.iqm([[0.0, 0.1, 0.2, 0.4, 0.5, 1.0]]) == pytest.approx(0.3, abs=EXACT)


def test_iqm_equals_scipy_trim_mean():
    scipy_stats = pytest.importorskip("scipy.stats")
    matrix = np.random.default_rng(3).random((7, 5))
    assert stats.iqm(matrix) == pytest.approx(
        scipy_stats.trim_mean(matrix, 0.25, axis=None), abs=EXACT)


def test_mean_and_median_are_over_task_means():
    matrix = np.array([[0.0, 1.0, 0.2], [1.0, 1.0, 0.4]])  # task means 0.5, 1.0, 0.3
    assert stats.mean(matrix) == pytest.approx(0.6, abs=EXACT)
    assert stats.median(matrix) == pytest.approx(0.5, abs=EXACT)
    # Ragged strata: each stratum weighs the same, whatever its number of runs.
    assert stats.mean([[0.0, 1.0, 1.0, 1.0], [0.0]]) == pytest.approx(0.375, abs=EXACT)


def test_optimality_gap_is_the_mean_shortfall_below_gamma():
    scores = np.array([[0.5, 1.0, 0.25, 1.2]]).T  # shortfalls 0.5, 0, 0.75, 0
    assert stats.optimality_gap(scores) == pytest.approx(0.3125, abs=EXACT)
    assert stats.optimality_gap(scores, gamma=0.5) == pytest.approx(0.0625, abs=EXACT)


def test_probability_of_improvement_by_hand():
    # Task 0: pairs (1,1) tie 0.5, (1,0) 1, (2,1) 1, (2,0) 1 -> 3.5 / 4.
    # Task 1: every x below every y -> 0.
    x = np.array([[1.0, 0.0], [2.0, 0.0]])
    y = np.array([[1.0, 1.0], [0.0, 1.0]])
    assert stats.probability_of_improvement(x[:, :1], y[:, :1]) == pytest.approx(0.875)
    assert stats.probability_of_improvement(x, y) == pytest.approx((0.875 + 0.0) / 2)
    assert stats.probability_of_improvement(y, x) == pytest.approx(1 - 0.4375)
    assert stats.probability_of_improvement(x, x) == 0.5
    # Different numbers of runs: [0.5] beats 1 of [0, 1] and loses to the other.
    assert stats.probability_of_improvement([[0.5]], [[0.0, 1.0]]) == 0.5


def test_lists_are_columns_and_bad_input_is_refused():
    assert stats.as_strata([[1, 2, 3], [4]])[0].tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="2-D"):
        stats.iqm(np.zeros(3))
    with pytest.raises(ValueError, match="stratum 1 has no runs"):
        stats.mean([[1.0], []])
    with pytest.raises(ValueError, match="non-finite"):
        stats.mean([[1.0, float("nan")]])
    with pytest.raises(ValueError, match="unknown statistic"):
        stats.interval_estimate([[1.0]], "mode", rng=0)
    with pytest.raises(TypeError, match="Generator"):
        stats.interval_estimate([[1.0]], rng=None)
    with pytest.raises(ValueError, match="same tasks"):
        stats.probability_of_improvement([[1.0], [2.0]], [[1.0]])
    with pytest.raises(ValueError, match="confidence"):
        stats.interval_estimate([[1.0]], rng=0, confidence=95)


# --- the bootstrap -----------------------------------------------------------------------


@pytest.mark.parametrize("statistic", ["mean", "median", "iqm", "optimality_gap"])
def test_interval_of_equal_values_is_a_point(statistic):
    interval = stats.interval_estimate(np.full((5, 3), 0.25), statistic, rng=0, reps=500)
    value = 0.75 if statistic == "optimality_gap" else 0.25
    assert (interval.point, interval.low, interval.high) == (value, value, value)
    near = stats.interval_estimate(np.full((3, 2), 0.95), statistic, rng=0, reps=500)
    assert near.low == pytest.approx(near.point, abs=1e-15)
    assert near.high == pytest.approx(near.point, abs=1e-15)


def test_resampling_stays_within_each_stratum():
    # Stratum 0 holds only 0s, stratum 1 only 1s: any resample within strata has mean 0.5
    # exactly; a resample that mixed the strata would not.
    interval = stats.interval_estimate([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], "mean", rng=1,
                                       reps=2000)
    assert (interval.low, interval.high) == (0.5, 0.5)


def test_interval_of_two_runs_covers_the_resamples():
    # One stratum [0, 1]: resampled means are 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4;
    # the 2.5% and 97.5% quantiles of many resamples are 0 and 1.
    interval = stats.interval_estimate([[0.0, 1.0]], "mean", rng=2, reps=20_000)
    assert (interval.point, interval.low, interval.high) == (0.5, 0.0, 1.0)


def test_same_seed_same_interval_and_different_seed_different():
    matrix = np.random.default_rng(0).random((10, 3))
    first = stats.interval_estimate(matrix, "iqm", rng=7, reps=1000)
    again = stats.interval_estimate(matrix, "iqm", rng=np.random.default_rng(7), reps=1000)
    other = stats.interval_estimate(matrix, "iqm", rng=8, reps=1000)
    assert first == again  # bit for bit
    assert (first.low, first.high) != (other.low, other.high)
    assert first.point == other.point


def test_keyed_intervals_do_not_depend_on_the_other_methods():
    rng = np.random.default_rng(1)
    a, b = rng.random((5, 2)), rng.random((5, 2))
    both = stats.interval_estimates({"a": a, "b": b}, "mean", seed=3, reps=500)
    alone = stats.interval_estimates({"b": b}, "mean", seed=3, reps=500)
    assert both["b"] == alone["b"]
    assert both["a"] != stats.interval_estimates({"a": a}, "mean", seed=4, reps=500)["a"]


def test_difference_interval():
    ones, zeros = np.ones((3, 2)), np.zeros((4, 2))
    assert stats.difference_interval(ones, zeros, rng=0, reps=200) == stats.Interval(1, 1, 1)
    x = np.array([[0.9], [0.8], [1.0]])
    y = np.array([[0.2], [0.1], [0.3]])
    diff = stats.difference_interval(x, y, "mean", rng=0, reps=5000)
    assert diff.point == pytest.approx(0.7, abs=EXACT)
    # Every resampled mean of x lies in [0.8, 1.0] and of y in [0.1, 0.3].
    assert 0.5 - EXACT <= diff.low <= diff.point <= diff.high <= 0.9 + EXACT


def test_probability_of_improvement_interval():
    separated = stats.probability_of_improvement_interval([[0.9, 1.0]], [[0.1, 0.2, 0.3]],
                                                          rng=0, reps=500)
    assert (separated.point, separated.low, separated.high) == (1.0, 1.0, 1.0)
    overlap = stats.probability_of_improvement_interval([[0.2, 0.6]], [[0.4]], rng=0,
                                                        reps=20_000)
    # Resamples of x: both 0.2 (1/4: P = 0), mixed (1/2: 0.5), both 0.6 (1/4: 1).
    assert (overlap.point, overlap.low, overlap.high) == (0.5, 0.0, 1.0)


def test_performance_profile():
    taus = [0.0, 0.5, 0.99]
    assert stats.score_distribution([[0.0, 0.5, 1.0]], taus).tolist() == pytest.approx(
        [2 / 3, 1 / 3, 1 / 3])
    flat = stats.performance_profile(np.full((4, 2), 0.6), taus, rng=0, reps=100)
    assert flat.point.tolist() == flat.low.tolist() == flat.high.tolist() == [1.0, 1.0, 0.0]


def test_curve_interval_resamples_whole_curves():
    curves = np.array([[0.0, 0.5, 1.0], [0.0, 0.5, 1.0]])
    band = stats.curve_interval(curves, "iqm", rng=0, reps=100)
    assert band.point.tolist() == band.low.tolist() == band.high.tolist() == [0.0, 0.5, 1.0]
    # Two runs whose curves cross: run 0 = [0, 1], run 1 = [1, 0]. Resampling whole
    # curves, the mean at point 0 and point 1 of one resample sum to 1.
    crossing = stats.curve_interval(np.array([[0.0, 1.0], [1.0, 0.0]]), "mean", rng=0,
                                    reps=20_000)
    assert crossing.point.tolist() == [0.5, 0.5]
    assert crossing.low.tolist() == [0.0, 0.0] and crossing.high.tolist() == [1.0, 1.0]
    with pytest.raises(ValueError, match="same points"):
        stats.curve_interval([np.zeros((2, 3)), np.zeros((2, 4))], rng=0)


# --- against rliable 1.2.0 -----------------------------------------------------------------

INTERVAL_TOLERANCE = 0.01
"""On each interval end. Ours and rliable's are Monte-Carlo estimates from different
generators (100,000 resamples each); rliable's two stored runs (two global seeds) differ by
up to 0.0017, and scores on the 0.05 grid put the bootstrap distributions on a lattice
(0.05 / 10 runs = 0.005 for a task mean), so an end can move by a lattice step or two."""
PROFILE_TOLERANCE = 1 / 30 + EXACT
"""On each band end of a profile: it takes values k / 30 (30 runs pooled), so its 2.5%
quantile can land one atom away at 20,000 resamples."""


@pytest.fixture(scope="module")
def reference() -> dict:
    return json.loads(REFERENCE.read_text())


def _matrices(reference: dict) -> dict[str, np.ndarray]:
    return {name: np.array(matrix) for name, matrix in reference["scores"].items()}


def _statistic(name: str):
    if name.startswith("optimality_gap_"):
        gamma = float(name.removeprefix("optimality_gap_"))
        return lambda strata: stats.optimality_gap_statistic(strata, gamma)
    return name


def test_point_estimates_equal_rliable(reference):
    scores = _matrices(reference)
    for name, values in reference["point"].items():
        if name == "probability_of_improvement":
            continue
        for algo, expected in values.items():
            got = stats.interval_estimate(scores[algo], _statistic(name), rng=0, reps=1).point
            assert got == pytest.approx(expected, abs=EXACT), (name, algo)
    poi = reference["point"]["probability_of_improvement"]
    assert stats.probability_of_improvement(scores["X"], scores["Y"]) == pytest.approx(
        poi["X>Y"], abs=EXACT)
    assert stats.probability_of_improvement(scores["Y"], scores["X"]) == pytest.approx(
        poi["Y>X"], abs=EXACT)
    for algo, profile in reference["profile"].items():
        assert stats.score_distribution(scores[algo], reference["taus"]) == pytest.approx(
            profile, abs=EXACT)


def test_intervals_agree_with_rliable(reference):
    scores = _matrices(reference)
    reps = reference["interval_reps"]
    for name, per_algo in reference["interval"].items():
        for key, runs in per_algo.items():
            if name == "probability_of_improvement":
                x, y = (scores["X"], scores["Y"]) if key == "X>Y" else (scores["Y"],
                                                                        scores["X"])
                ours = stats.probability_of_improvement_interval(
                    x, y, rng=stats.keyed_generator(0, name, key), reps=reps)
            else:
                ours = stats.interval_estimate(scores[key], _statistic(name),
                                               rng=stats.keyed_generator(0, name, key),
                                               reps=reps)
            for low, high in runs:
                assert abs(ours.low - low) <= INTERVAL_TOLERANCE, (name, key, ours, low)
                assert abs(ours.high - high) <= INTERVAL_TOLERANCE, (name, key, ours, high)


def test_profile_bands_agree_with_rliable(reference):
    scores = _matrices(reference)
    for algo, matrix in scores.items():
        ours = stats.performance_profile(matrix, reference["taus"], rng=0,
                                         reps=reference["profile_reps"])
        for run in reference["profile_band"]:
            low, high = np.array(run[algo])
            assert np.max(np.abs(ours.low - low)) <= PROFILE_TOLERANCE, algo
            assert np.max(np.abs(ours.high - high)) <= PROFILE_TOLERANCE, algo


def test_difference_interval_resamples_x_and_y_independently():
    # X = Y = [0, 1] in one stratum. Resampled independently, mean(X*) - mean(Y*) is -1 with
    # probability 1/16 (X* = [0, 0], Y* = [1, 1]) and +1 likewise, so at 20,000 resamples the
    # 2.5% and 97.5% quantiles are -1 and +1 (about 1,250 draws at each end, 500 needed).
    # Resampled with the same indices (paired), every difference would be 0.
    diff = stats.difference_interval([[0.0, 1.0]], [[0.0, 1.0]], "mean", rng=0, reps=20_000)
    assert (diff.point, diff.low, diff.high) == (0.0, -1.0, 1.0)


def test_difference_interval_equals_its_draws_reproduced_by_hand():
    # Two strata of 3 runs each; the draws are X's strata in order, then Y's, each an
    # integers(0, 3, (reps, 3)) array of one generator; the statistic is the mean of the
    # stratum means; the interval the 2.5/97.5 percentiles (linear interpolation).
    x = np.array([[0.1, 0.7], [0.4, 0.2], [0.9, 0.5]])
    y = np.array([[0.3, 0.0], [0.8, 0.6], [0.2, 0.1]])
    reps = 9
    rng = np.random.default_rng(11)
    draws = [rng.integers(0, 3, size=(reps, 3)) for _ in range(4)]
    x_means = (x[draws[0], 0].mean(axis=1) + x[draws[1], 1].mean(axis=1)) / 2
    y_means = (y[draws[2], 0].mean(axis=1) + y[draws[3], 1].mean(axis=1)) / 2
    low, high = np.percentile(x_means - y_means, [2.5, 97.5])
    diff = stats.difference_interval(x, y, "mean", rng=np.random.default_rng(11), reps=reps)
    assert diff.point == pytest.approx(x.mean() - y.mean(), abs=EXACT)
    assert (diff.low, diff.high) == pytest.approx((low, high), abs=EXACT)
    assert diff.low < diff.high


# --- arguments reach the bootstrap (mutation testing) ----------------------------------------


def test_every_interval_keeps_its_confidence_and_uses_its_quantiles():
    x, y = np.array([[0.0], [0.5], [1.0], [0.2]]), np.array([[0.1], [0.9], [0.4]])
    wide = stats.difference_interval(x, y, "mean", rng=3, reps=400, confidence=0.5)
    rng = np.random.default_rng(3)
    samples = (x[rng.integers(0, 4, (400, 4)), 0].mean(1)
               - y[rng.integers(0, 3, (400, 3)), 0].mean(1))
    assert (wide.low, wide.high) == pytest.approx(tuple(np.percentile(samples, [25, 75])))
    assert wide.confidence == 0.5
    assert stats.probability_of_improvement_interval(x, y, rng=0, reps=50,
                                                     confidence=0.8).confidence == 0.8
    assert stats.curve_interval(np.ones((2, 3)), rng=0, reps=10,
                                confidence=0.7).confidence == 0.7
    assert stats.performance_profile(np.ones((2, 2)), [0.5], rng=0, reps=10,
                                     confidence=0.6).confidence == 0.6
    both = stats.interval_estimates({"x": x}, "mean", seed=1, reps=300, confidence=0.5)
    assert both["x"] == stats.interval_estimate(x, "mean", rng=stats.keyed_generator(1, "x"),
                                                reps=300, confidence=0.5)


def test_interval_estimates_and_curves_default_to_the_iqm():
    scores = np.array([[0.0, 0.2], [0.9, 0.1], [0.3, 1.0], [0.4, 0.4], [0.5, 0.0]])
    assert stats.interval_estimates({"m": scores}, seed=2, reps=200)["m"] == \
        stats.interval_estimate(scores, "iqm", rng=stats.keyed_generator(2, "m"), reps=200)
    default = stats.curve_interval(scores, rng=4, reps=200)
    iqm = stats.curve_interval(scores, "iqm", rng=4, reps=200)
    np.testing.assert_array_equal(default.point, iqm.point)
    np.testing.assert_array_equal(default.low, iqm.low)


def test_keyed_generator_derivation_is_pinned():
    # The committed intervals depend on it: the seed, and per key the little-endian first
    # 4 bytes of its SHA-256, as the SeedSequence's spawn key.
    import hashlib

    words = tuple(int.from_bytes(hashlib.sha256(k.encode()).digest()[:4], "little")
                  for k in ("final", "Push"))
    expected = np.random.default_rng(np.random.SeedSequence(7, spawn_key=words)).random(3)
    np.testing.assert_array_equal(stats.keyed_generator(7, "final", "Push").random(3), expected)
    assert stats.keyed_generator(7, "a").random() != stats.keyed_generator(7, "b").random()


def test_curve_intervals_of_several_strata_and_their_refusals():
    a = np.array([[0.0, 1.0], [1.0, 1.0]])
    b = np.array([[0.5, 0.5]])  # a stratum of one run
    band = stats.curve_interval([a.tolist(), b], "mean", rng=0, reps=200)
    np.testing.assert_allclose(band.point, [(0.5 + 0.5) / 2, (1.0 + 0.5) / 2])
    assert band.point.dtype == float
    with pytest.raises(ValueError, match=r"^no strata of curves$"):
        stats.curve_interval([], rng=0)
    with pytest.raises(ValueError, match=r"^curves must be non-empty \[runs, points\] "):
        stats.curve_interval([np.zeros((0, 2))], rng=0)
    with pytest.raises(ValueError, match=r"^curves must be non-empty \[runs, points\] "):
        stats.curve_interval([np.zeros(3)], rng=0)
    with pytest.raises(ValueError, match=r"^curve stratum 1 holds a non-finite score$"):
        stats.curve_interval([a, np.array([[0.0, np.inf]])], rng=0)


def test_profile_grids_are_non_empty_and_one_dimensional():
    one = stats.performance_profile(np.array([[0.2], [0.8]]), [0.5], rng=0, reps=50)
    assert one.point.tolist() == [0.5]
    for taus in ([], [[0.1, 0.2]]):
        with pytest.raises(ValueError, match=r"^taus must be a non-empty 1-D grid; got shape "):
            stats.performance_profile(np.ones((2, 2)), taus, rng=0)


def test_refusals_name_what_was_given():
    with pytest.raises(TypeError, match=r"^scores must be a 2-D array or a sequence of 1-D "
                                        r"arrays; got str$"):
        stats.mean("0.5")
    with pytest.raises(ValueError, match=r"^no strata \(tasks\) in the scores$"):
        stats.mean([])
    with pytest.raises(ValueError, match=r"^stratum 0: expected a 1-D array of run scores; "
                                         r"got shape \(1, 1\)$"):
        stats.mean([[[1.0]]])
    with pytest.raises(TypeError, match=r"^rng must be a numpy.random.Generator or an int seed; "
                                        r"got str \(no global RNG is used\)$"):
        stats.interval_estimate([[1.0]], rng="0")
    with pytest.raises(TypeError, match="got bool"):
        stats.interval_estimate([[1.0]], rng=True)
    with pytest.raises(ValueError, match=r"^unknown statistic 'mode'; known: mean, median, iqm, "
                                         r"optimality_gap$"):
        stats.interval_estimate([[1.0]], "mode", rng=0)
    with pytest.raises(ValueError, match=r"^X has 2 tasks \(strata\) and Y has 1: compare the "
                                         r"same tasks$"):
        stats.difference_interval([[1.0], [2.0]], [[1.0]], rng=0)
    for reps in (0, 2.5):
        with pytest.raises(ValueError, match=rf"^reps must be a positive integer; got {reps}$"):
            stats.interval_estimate([[1.0]], rng=0, reps=reps)
    for confidence in (0.0, 1.0):
        with pytest.raises(ValueError, match=r"^confidence must lie in \(0, 1\)"):
            stats.interval_estimate([[1.0]], rng=0, confidence=confidence)
    assert stats.interval_estimate([[1.0, 2.0]], "mean", rng=0, reps=20,
                                   confidence=0.999).confidence == 0.999


def test_object_columns_are_read_as_floats():
    # pandas hands object-dtype columns over as they are; the scores are floats all the same.
    assert stats.mean([np.array([0.5, 1.0], dtype=object)]) == 0.75
    assert stats.mean(np.array([[0.5, 0.0], [1.0, 1.0]], dtype=object)) == pytest.approx(0.625)
    curves = np.array([[0.5, 1.0], [0.0, 1.0]], dtype=object)
    for given in (curves, [curves]):
        band = stats.curve_interval(given, "mean", rng=0, reps=20)
        np.testing.assert_allclose(band.point, [0.25, 1.0])


def test_settled_rounds_the_ends_to_nine_decimals_and_keeps_the_rest() -> None:
    interval = stats.Interval(0.123456789123, 0.4 - 0.3, 0.3 - 0.1 - 0.2, confidence=0.9)
    assert (interval.low, interval.high) == (0.10000000000000003, -2.7755575615628914e-17)
    assert stats.settled(interval) == stats.Interval(0.123456789123, 0.1, 0.0, 0.9)
    kept = stats.settled(stats.Interval(0.5, 0.1234567894, 0.1234567896))
    assert (kept.low, kept.high) == (0.123456789, 0.12345679)  # nine decimals, not fewer
    assert stats.SETTLED_DECIMALS == 9
