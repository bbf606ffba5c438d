"""The power plan (benchmark/report/power.py) on hand-computed cases: the expected
half-width, the first n that decides (clearing the threshold or fitting the equivalence
margin), the family floor of a spread, which comparisons it plans, the budget and its
priority, and the spec of the planned seeds."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from benchmark.report import power
from benchmark.report.cells import Cell
from benchmark.report.metrics import make_curve
from benchmark.report.stats import Interval


def test_the_expected_half_width_by_hand() -> None:
    # One cell, SD 0.1 each side, 4 seeds: 1.96 sqrt((0.01 + 0.01) / 4) = 0.13859.
    assert power.expected_half_width([0.1], [0.1], 4) == pytest.approx(0.138593, abs=1e-6)
    # Two cells pool: 1.96 sqrt((0.01 + 0.01 + 0.04 + 0.04) / 5) / 2 = 0.13859.
    assert power.expected_half_width([0.1, 0.2], [0.1, 0.2], 5) == pytest.approx(
        1.96 * math.sqrt(0.1 / 5) / 2)


@pytest.mark.parametrize(("difference", "sd", "threshold", "margin", "expected"), [
    # h(n) = 1.96 * 0.1 * sqrt(2 / n): 0.139, 0.124, 0.113, 0.105, 0.098 at n = 4..8.
    (0.10, 0.1, 0.0, 0.05, (8, "clears 0")),
    (-0.12, 0.1, 0.0, 0.05, (6, "clears 0")),  # h(5) = 0.124 > 0.12; h(6) = 0.113 < 0.12
    # d = 0, SD 0.05: h(n) = 0.098 sqrt(2/n) <= 0.05 first at n = 8 (0.049).
    (0.0, 0.05, 0.0, 0.05, (8, "equivalent")),
    # (a): the threshold is -0.10; d = -0.02 is 0.08 above it: h(n) < 0.08 first at n = 13:
    # none within 10.
    (-0.02, 0.1, -0.10, None, (None, "undecidable within 10 seeds")),
    (0.02, 0.2, 0.0, 0.05, (None, "undecidable within 10 seeds")),
])
def test_the_first_n_that_decides(difference, sd, threshold, margin, expected) -> None:
    n, h, how = power.plan_seeds(difference, [sd], [sd], threshold=threshold, margin=margin)
    assert (n, how) == expected
    assert h == pytest.approx(power.expected_half_width([sd], [sd], n or power.MAX_SEEDS))


def cell(method: str, level: str, finals, task: str = "Push") -> Cell:
    """Flat curves at each seed's final success (auc = final success, by hand)."""
    curves = tuple(make_curve([0, 200_000], [f, f], 200_000) for f in finals)
    return Cell(task, method, level, tuple(range(len(finals))), np.asarray(finals, float),
                None, 200_000, curves)


def test_a_spread_is_floored_at_its_family_pool() -> None:
    cells = {c.key: c for c in (cell("rail", "expert", [0.9, 0.9, 0.9]),
                                cell("rail-no-hc", "expert", [0.7, 0.8, 0.9]),
                                cell("bc", "expert", [0.2, 0.2, 0.2]))}
    pooled = power.family_sds(cells, "final_success")
    # rail family: variances 0 and 0.01 -> sqrt(0.005) = 0.0707; bc alone: 0.
    assert pooled[("Push", "rail")] == pytest.approx(math.sqrt(0.005))
    assert pooled[("Push", "bc")] == pytest.approx(0.0, abs=1e-12)
    assert power.floored_sd(cells[("Push", "rail", "expert")], "final_success",
                            pooled) == pytest.approx(math.sqrt(0.005))
    assert power.floored_sd(cells[("Push", "rail-no-hc", "expert")], "final_success",
                            pooled) == pytest.approx(0.1)


def test_only_an_interval_that_straddles_is_planned() -> None:
    cells = {c.key: c for c in (
        cell("rail", "expert", [0.90, 0.80, 0.95]), cell("rail", "poor", [0.85, 0.9, 0.7]),
        cell("rail-fixed-w", "expert", [0.85, 0.90, 0.80]),  # straddles: planned
        cell("rail-fixed-w", "poor", [0.8, 0.85, 0.9]),
        cell("rail-no-vr", "expert", [0.1, 0.1, 0.2]),  # clearly worse: decided
        cell("rail-no-vr", "poor", [0.1, 0.2, 0.1]))}
    plans = power.undecided(cells, seed=0, reps=500)
    labels = {(p.label, p.metric, p.scope) for p in plans}
    assert ("(c) rail v rail-fixed-w", "final_success", "Push") in labels
    assert not any(p.control == "rail-no-vr" for p in plans)
    # (a): rail/poor - rail/expert = 0.817 - 0.883 = -0.067, its interval holds -0.10: planned
    # on both metrics (auc = final success on flat curves).
    robust = [p for p in plans if p.key == "a"]
    assert [(p.metric, p.scope, p.threshold) for p in robust] == [
        ("final_success", "Push/poor", -0.10), ("auc", "Push/poor", -0.10)]
    assert robust[0].interval.point == pytest.approx(-0.2 / 3)


def planned(key: str, control: str, scope: str, n: int, hours_cell: str) -> power.Planned:
    pair = (("Push" if scope != "PickAndPlace" else "PickAndPlace", "rail", hours_cell),
            ("Push" if scope != "PickAndPlace" else "PickAndPlace", control, hours_cell))
    return power.Planned(key, "claim", control, "final_success", scope, (pair,),
                         Interval(0.0, -0.1, 0.1), 0.1, 0.0, 0.05, n, 0.05, "clears 0")


def test_the_budget_admits_comparisons_in_priority_order() -> None:
    fixed_w = planned("c", "rail-fixed-w", "Push", 6, "poor")
    no_hc = planned("d", "rail-no-hc", "Push", 6, "expert")
    h_pnp = planned("h", "ddpg-her-bc", "PickAndPlace", 5, "poor")
    hours = {("Push", "rail", "poor"): 1.0, ("Push", "rail-fixed-w", "poor"): 1.0,
             ("Push", "rail", "expert"): 1.0, ("Push", "rail-no-hc", "expert"): 1.0,
             ("PickAndPlace", "rail", "poor"): 1.0,
             ("PickAndPlace", "ddpg-her-bc", "poor"): 1.0}
    # All: 3 + 3 new runs of the (c) cells, 3 + 3 of (d)'s, 2 + 2 of (h)'s = 16 core-hours.
    plan = power.make_plan([no_hc, h_pnp, fixed_w], hours, budget=15.0)
    assert [p.control for p in plan.comparisons] == ["rail-fixed-w", "ddpg-her-bc"]
    assert [p.control for p in plan.deferred] == ["rail-no-hc"]
    assert plan.core_hours == pytest.approx(10.0)
    assert plan.marginal_hours == {0: 6.0, 1: 4.0}
    everything = power.make_plan([no_hc, h_pnp, fixed_w], hours, budget=20.0)
    assert everything.core_hours == pytest.approx(16.0) and not everything.deferred


def test_the_plan_spec_names_seeds_three_to_n_of_the_base_grid() -> None:
    from benchmark.study.spec import expand_runs, load_study_spec, parse_study_spec

    plan = power.make_plan([planned("c", "rail-fixed-w", "Push", 5, "poor")],
                           {("Push", "rail", "poor"): 0.5, ("Push", "rail-fixed-w", "poor"): 0.5})
    spec = parse_study_spec(tomllib.loads(power.plan_spec_toml(plan)), "power")
    runs = {p.directory_name.rsplit("-", 1)[0]: p.run_id for p in expand_runs(spec)}
    assert sorted(runs) == ["Push-rail-fixed-w-poor-s3", "Push-rail-fixed-w-poor-s4",
                            "Push-rail-poor-s3", "Push-rail-poor-s4"]
    # The same ids the reduced grid would give those seeds.
    base = load_study_spec("ablations/reduced.toml")
    import dataclasses

    wider = expand_runs(dataclasses.replace(base, seeds=(0, 1, 2, 3, 4)))
    assert {p.directory_name.rsplit("-", 1)[0]: p.run_id for p in wider
            if p.directory_name.rsplit("-", 1)[0] in runs} == runs


def test_the_plan_as_data_names_each_comparison_its_cells_and_n() -> None:
    import json

    fixed_w = planned("c", "rail-fixed-w", "Push", 6, "poor")
    no_hc = planned("d", "rail-no-hc", "Push", 6, "expert")
    hours = {("Push", "rail", "poor"): 1.0, ("Push", "rail-fixed-w", "poor"): 1.0,
             ("Push", "rail", "expert"): 1.0, ("Push", "rail-no-hc", "expert"): 1.0}
    record = json.loads(power.plan_json(power.make_plan([no_hc, fixed_w], hours, budget=7.0)))
    assert record["seeds_per_cell"] == {"Push/rail-fixed-w/poor": 6, "Push/rail/poor": 6}
    assert record["core_hours"] == pytest.approx(6.0)
    (judged,) = record["comparisons"]
    assert judged == {
        "label": "(c) rail v rail-fixed-w", "key": "c", "claim": "claim",
        "control": "rail-fixed-w", "metric": "final_success", "scope": "Push",
        "pairs": [[["Push", "rail", "poor"], ["Push", "rail-fixed-w", "poor"]]],
        "interval_at_3_seeds": {"point": 0.0, "low": -0.1, "high": 0.1, "confidence": 0.95},
        "spread": 0.1, "threshold": 0.0, "margin": 0.05, "n": 6,
        "expected_half_width": 0.05, "decides_by": "clears 0"}
    assert [item["control"] for item in record["deferred"]] == ["rail-no-hc"]
