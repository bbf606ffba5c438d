"""The learning-curve metrics on hand-made curves (values worked out by hand)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmark.report import metrics
from benchmark.report.metrics import get_metric, make_curve


def test_auc_of_a_regular_curve_is_the_trapezoid_area_over_the_budget():
    # points (0, 0), (10, 0.5), (20, 1.0): area = 10*0.25 + 10*0.75 = 10, / 20 = 0.5
    curve = make_curve([0, 10, 20], [0.0, 0.5, 1.0], budget=20)
    assert metrics.auc(curve) == pytest.approx(0.5)
    assert metrics.final_success(curve) == 1.0


def test_auc_with_irregular_spacing_weights_each_interval_by_its_width():
    # (0, 0) (5, 1) (20, 1): 5*0.5 + 15*1 = 17.5, / 20 = 0.875 (an unweighted mean gives 0.667)
    curve = make_curve([0, 5, 20], [0.0, 1.0, 1.0], budget=20)
    assert metrics.auc(curve) == pytest.approx(0.875)


def test_a_duplicated_final_point_keeps_the_later_record():
    # the final evaluation recorded twice (20 episodes, then 100): the later one counts
    curve = make_curve([0, 10, 10], [0.0, 0.2, 0.6], budget=10)
    assert list(curve.env_steps) == [0, 10]
    assert metrics.final_success(curve) == 0.6
    assert metrics.auc(curve) == pytest.approx(0.3)


def test_a_budget_between_evaluations_cuts_the_last_trapezoid_there():
    # (0, 0) (10, 1.0) (20, 0.0), budget 15: the value at 15 is 0.5 by interpolation;
    # area = 10*0.5 + 5*0.75 = 8.75, / 15
    curve = make_curve([0, 10, 20], [0.0, 1.0, 0.0], budget=15)
    assert metrics.auc(curve) == pytest.approx(8.75 / 15)
    assert metrics.success_at(curve, 15) == 1.0  # the last evaluation at or before 15


def test_a_curve_starting_late_is_taken_back_to_step_zero_at_its_first_value():
    curve = make_curve([10, 20], [0.4, 0.4], budget=20)
    assert metrics.auc(curve) == pytest.approx(0.4)


def test_an_unfinished_curve_has_no_auc():
    with pytest.raises(ValueError, match="before its budget"):
        metrics.auc(make_curve([0, 10], [0.0, 1.0], budget=20))


def test_steps_to_threshold_is_the_first_evaluation_reaching_it():
    curve = make_curve([0, 5, 10, 15, 20], [0.0, 0.45, 0.5, 0.9, 0.7], budget=20)
    assert metrics.steps_to(curve, 0.5) == 10  # at or above: 0.5 counts
    assert metrics.steps_to(curve, 0.8) == 15
    assert metrics.reached(curve, 0.8)


def test_a_curve_that_reaches_and_falls_back_keeps_its_first_hit():
    curve = make_curve([0, 10, 20, 30], [0.0, 0.9, 0.1, 0.2], budget=30)
    assert metrics.steps_to(curve, 0.8) == 10
    assert metrics.final_success(curve) == pytest.approx(0.2)


def test_a_censored_run_scores_its_budget_and_is_marked_not_reached():
    curve = make_curve([0, 10, 20], [0.0, 0.3, 0.79], budget=20)
    metric = get_metric("steps_to_0.8")
    assert metric(curve) == 20
    assert not metric.reached(curve)
    assert not metric.higher_is_better and metric.censored


def test_a_hit_after_the_budget_does_not_count():
    curve = make_curve([0, 10, 20], [0.0, 0.3, 1.0], budget=15)
    assert metrics.steps_to(curve, 0.8) == 15
    assert not metrics.reached(curve, 0.8)


def test_success_at_a_fixed_budget():
    curve = make_curve([0, 25_000, 50_000, 75_000], [0.0, 0.2, 0.6, 0.9], budget=75_000)
    assert get_metric("success_at_50k")(curve) == 0.6
    assert get_metric("success_at_60k")(curve) == 0.6
    with pytest.raises(ValueError):
        metrics.success_at(make_curve([10], [0.5], budget=10), 5)


def test_an_offline_method_has_a_one_point_curve():
    curve = make_curve([0], [0.7], budget=0)
    assert metrics.auc(curve) == 0.7
    assert metrics.steps_to(curve, 0.5) == 0 and metrics.steps_to(curve, 0.8) == 0


def test_the_registry_holds_the_named_metrics_and_rejects_unknown_ones():
    assert {"final_success", "auc", "steps_to_0.5", "steps_to_0.8",
            "success_at_50k"} <= set(metrics.metric_names())
    with pytest.raises(ValueError, match="unknown metric 'speed'"):
        get_metric("speed")
    with pytest.raises(ValueError, match="already registered"):
        metrics.register(get_metric("auc"))


@pytest.mark.parametrize(("steps", "success", "message"), [
    ([], [], "no evaluation"), ([0, 1], [0.5], "2 env steps"), ([0], [math.nan], "non-finite"),
])
def test_bad_curves_are_refused(steps, success, message):
    with pytest.raises(ValueError, match=message):
        make_curve(steps, success, budget=1)


# --- the edges a wrong comparison, index or dtype would move (each value by hand) ----------


def test_a_curve_whose_first_evaluation_is_after_step_zero_starts_at_that_value():
    # (10, 0.2) (20, 0.6), budget 20: taken back as (0, 0.2); area 10*0.2 + 10*0.4 = 6, / 20.
    # Starting from the second value instead gives 8 / 20; not going back, 4 / 20.
    assert metrics.auc(make_curve([10, 20], [0.2, 0.6], budget=20)) == pytest.approx(0.3)
    # a first evaluation at step 1 is taken back too: 11 * 0.4 / 11 (not 10 * 0.4 / 11)
    assert metrics.auc(make_curve([1, 11], [0.4, 0.4], budget=11)) == pytest.approx(0.4)


def test_a_single_late_evaluation_at_the_budget_is_its_own_auc():
    # one point (10, 0.5), budget 10: taken back to (0, 0.5), so the area is 10 * 0.5 / 10
    assert metrics.auc(make_curve([10], [0.5], budget=10)) == pytest.approx(0.5)


def test_an_unfinished_curve_names_its_last_evaluation_and_budget():
    with pytest.raises(ValueError, match=r"^curve: last evaluation at 10 env steps, before its "
                                         r"budget 20 \(an unfinished run\)$"):
        metrics.auc(make_curve([0, 5, 10], [0.0, 0.5, 1.0], budget=20))


def test_a_curve_with_nothing_within_its_budget_is_refused_by_name():
    curve = make_curve([10, 20], [0.5, 1.0], budget=5)
    for score in (metrics.auc, lambda c: metrics.steps_to(c, 0.5),
                  lambda c: metrics.reached(c, 0.5)):
        with pytest.raises(ValueError,
                           match=r"^curve: no evaluation at or before its budget 5$"):
            score(curve)


def test_success_at_before_the_first_evaluation_names_the_steps():
    with pytest.raises(ValueError, match=r"^curve: no evaluation at or before 5 env steps$"):
        metrics.success_at(make_curve([10], [0.5], budget=10), 5)


def test_a_threshold_reached_exactly_counts_as_reached():
    curve = make_curve([0, 10, 20], [0.0, 0.5, 0.4], budget=20)
    assert metrics.reached(curve, 0.5)
    assert metrics.steps_to(curve, 0.5) == 10
    assert not metrics.reached(curve, 0.51)
    assert get_metric("steps_to_0.5").reached(curve)


def test_an_uncensored_metric_counts_every_run_as_reached():
    curve = make_curve([0, 10], [0.0, 0.1], budget=10)
    for name in ("auc", "final_success", "success_at_50k"):
        metric = get_metric(name)
        assert metric.reached(curve) is True
        assert not metric.censored and metric.threshold is None
        assert metric.sign_note == "higher is better"


def test_parametric_steps_to_resolves_its_threshold():
    # 0.3 is reached first at 10, 0.5 at 20, 1.0 never (censored at the budget 30)
    curve = make_curve([0, 10, 20, 30], [0.0, 0.3, 0.5, 0.9], budget=30)
    metric = get_metric("steps_to_0.3")
    assert metric.name == "steps_to_0.3" and metric.threshold == 0.3
    assert metric(curve) == 10.0
    assert metric.reached(curve)
    assert metric.higher_is_better is False and metric.censored
    assert metric.sign_note == "lower is better"
    assert metric.description == ("env steps of the first evaluation with success >= 0.3, "
                                  "min(T, budget) (censored at the budget)")
    assert get_metric("steps_to_.3").name == "steps_to_0.3"  # one name for one threshold
    full = get_metric("steps_to_1")
    assert full.name == "steps_to_1" and full.threshold == 1.0
    assert full(curve) == 30.0 and not full.reached(curve)


def test_parametric_success_at_reads_exactly_n_thousand_steps():
    # an evaluation at 30_000 and one just after it (30_010): 30k reads the first
    curve = make_curve([0, 30_000, 30_010, 40_000], [0.0, 0.4, 0.9, 1.0], budget=40_000)
    metric = get_metric("success_at_30k")
    assert metric.name == "success_at_30k" and metric.threshold is None
    assert metric(curve) == 0.4
    assert metric.higher_is_better is True and not metric.censored
    assert metric.description == "success of the last evaluation at or before 30k env steps"


def test_auc_to_a_window_is_the_auc_of_the_curve_cut_there():
    # (0, 0) (10k, 0.4) (20k, 0.8) (40k, 1.0), budget 40k. Over the first 20k:
    # 10k*0.2 + 10k*0.6 = 8k, / 20k = 0.4 (the whole curve's auc is 26k / 40k = 0.65)
    curve = make_curve([0, 10_000, 20_000, 40_000], [0.0, 0.4, 0.8, 1.0], budget=40_000)
    metric = get_metric("auc_to_20k")
    assert metric.name == "auc_to_20k" and metric.higher_is_better and not metric.censored
    assert metric(curve) == pytest.approx(0.4)
    assert metrics.auc(curve) == pytest.approx(0.65)
    # a window between evaluations interpolates there: at 30k the value is 0.9;
    # 8k + 10k*0.85 = 16.5k, / 30k
    assert get_metric("auc_to_30k")(curve) == pytest.approx(16.5 / 30)
    # a window past the budget is the whole curve; an offline run's window is its one value
    assert get_metric("auc_to_100k")(curve) == pytest.approx(0.65)
    assert get_metric("auc_to_0k")(make_curve([0], [0.3], budget=0)) == pytest.approx(0.3)
    with pytest.raises(ValueError, match="env steps -1 < 0"):
        metrics.auc_to(curve, -1)


def test_the_unknown_metric_message_lists_the_registered_and_parametric_names():
    with pytest.raises(ValueError) as error:
        get_metric("speed")
    message = str(error.value)
    assert message.startswith("unknown metric 'speed': registered are "
                              + ", ".join(metrics.metric_names()) + " ")
    assert message.endswith("(and steps_to_<x>, success_at_<n>k, auc_to_<n>k)")
    assert "final_success, auc, steps_to_0.5" in message


def test_a_registered_metric_is_found_by_its_name(monkeypatch):
    monkeypatch.setattr(metrics, "_REGISTRY", dict(metrics._REGISTRY))
    metric = metrics.Metric("best_success", lambda curve: float(curve.success.max()), True,
                            "the best evaluation")
    assert metrics.register(metric) is metric
    assert get_metric("best_success") is metric
    assert metrics.metric_names()[-1] == "best_success"
    assert get_metric("best_success")(make_curve([0, 10], [0.7, 0.2], budget=10)) == 0.7


def test_repeated_steps_keep_the_later_record_among_many():
    # 200 records over 20 steps in a shuffled order, each record's value its own index: the
    # curve keeps, per step, the value of the step's last record (a non-stable sort of this
    # many elements reorders equal steps, numpy's default among them)
    steps = np.random.default_rng(0).integers(0, 20, size=200) * 10
    values = np.arange(200) / 200
    curve = make_curve(steps, values, budget=190)
    assert list(curve.env_steps) == list(range(0, 200, 10))
    last = {int(step): value for step, value in zip(steps, values, strict=True)}
    assert list(curve.success) == [last[step] for step in range(0, 200, 10)]


def test_boolean_success_flags_are_read_as_zero_and_one():
    # success recorded as flags: auc 1.0 (True + True must not be True, i.e. 0.5 after / 2)
    curve = make_curve([0, 10, 20], [True, True, True], budget=20)
    assert metrics.auc(curve) == pytest.approx(1.0)
    curve = make_curve([0, 10, 20], [False, True, False], budget=15)
    assert metrics.auc(curve) == pytest.approx((5.0 + 3.75) / 15)


def test_a_missing_success_value_is_refused_as_non_finite():
    with pytest.raises(ValueError, match=r"^curve: non-finite success value$"):
        make_curve([0, 10], [0.5, None], budget=10)


def test_env_steps_read_from_a_float_column_are_integers():
    # a pandas column holding a NaN elsewhere is float: the curve's steps are int64 all the same
    curve = make_curve(np.array([0.0, 10.0, 20.0]), [0.0, 0.5, 1.0], budget=20)
    assert curve.env_steps.dtype == np.int64
    assert curve.success.dtype == np.float64
    assert list(curve.env_steps) == [0, 10, 20]


def test_scalars_and_nested_lists_are_one_curve():
    curve = make_curve(0, 0.7, budget=0)  # an offline method's one point, given as scalars
    assert list(curve.env_steps) == [0] and list(curve.success) == [0.7]
    assert metrics.auc(curve) == pytest.approx(0.7)
    curve = make_curve([[0, 10, 20]], [[0.0, 0.5, 1.0]], budget=20)
    assert list(curve.env_steps) == [0, 10, 20]
    assert metrics.auc(curve) == pytest.approx(0.5)


def test_a_negative_budget_is_refused_by_value():
    with pytest.raises(ValueError, match=r"^curve: budget -1 < 0$"):
        make_curve([0], [0.5], budget=-1)


@pytest.mark.parametrize(("steps", "success", "message"), [
    ([], [], r"^curve: no evaluation points$"),
    ([0, 1], [0.5], r"^curve: 2 env steps but 1 success values$"),
])
def test_bad_curve_messages_name_the_curve(steps, success, message):
    with pytest.raises(ValueError, match=message):
        make_curve(steps, success, budget=1)


@pytest.mark.parametrize("steps", [np.array([0.0, np.nan, 20.0]), [0.0, math.inf, 20.0]])
def test_a_missing_env_step_is_refused_not_cast(steps):
    # a float column with a gap: cast to int64, the NaN would become -2**63 (auc ~ -7e16)
    with pytest.raises(ValueError, match=r"^curve: non-finite env step$"):
        make_curve(steps, [0.1, 0.2, 0.3], budget=20)
