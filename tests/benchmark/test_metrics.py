"""The learning-curve metrics on hand-made curves (values worked out by hand)."""

from __future__ import annotations

import math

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
