"""The power plan's comparisons judged at their planned n (benchmark/report/power_verdicts.py)
on hand-made cells: exactly seeds 0..n-1 are read (a seed past n changes nothing), a
comparison waits until every cell has them, the first 3 seeds must give the plan's
interval, and a plan file that is not one is refused by name."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmark.report import power, power_verdicts
from benchmark.report.claims import EQUIVALENT, INCONCLUSIVE, SUPPORTED
from tests.benchmark.test_power import cell

REPS = 2000


def _plan(cells: dict, n: int | None = None) -> dict:
    """The plan the 3-seed cells give (``n`` overrides its planned n), as its file has it."""
    at_three = {key: power_verdicts.first_seeds(c, 3) for key, c in cells.items()}
    plans = power.undecided(at_three, seed=0, reps=REPS)
    plan = json.loads(power.plan_json(power.make_plan(plans, {}, budget=100.0)))
    if n is not None:
        for item in plan["comparisons"]:
            item["n"] = n
    return plan


def _item(plan: dict, label: str, scope: str, metric: str = "final_success") -> dict:
    (item,) = [i for i in plan["comparisons"]
               if (i["label"], i["scope"], i["metric"]) == (label, scope, metric)]
    return item


def _cells(*made) -> dict:
    return {c.key: c for c in made}


FIXED_W = "(c) rail v rail-fixed-w"


def test_the_first_seeds_of_a_cell() -> None:
    made = cell("rail", "expert", [0.1, 0.2, 0.3, 0.4, 0.5])
    four = power_verdicts.first_seeds(made, 4)
    assert four.seeds == (0, 1, 2, 3) and list(four.finals) == [0.1, 0.2, 0.3, 0.4]
    assert len(four.curves) == 4
    assert power_verdicts.first_seeds(made, 6) is None
    gap = dataclass_replace(made, seeds=(0, 1, 2, 4, 5))
    assert power_verdicts.first_seeds(gap, 4) is None  # seed 3 missing


def dataclass_replace(made, **changes):
    import dataclasses

    return dataclasses.replace(made, **changes)


def test_a_comparison_waits_then_is_judged_on_exactly_its_first_n_seeds() -> None:
    """3 seeds straddle 0; at n = 6 rail is clearly ahead (supported); seeds 6-9, where the
    control wins by far, are past n and change nothing."""
    rail = [0.9, 0.8, 0.95, 0.9, 0.9, 0.9, 0.0, 0.0, 0.0, 0.0]
    fixed = [0.85, 0.9, 0.8, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0, 1.0]
    cells = _cells(cell("rail", "expert", rail), cell("rail-fixed-w", "expert", fixed))
    item = _item(_plan(cells, n=6), FIXED_W, "Push")
    assert item["n"] == 6
    waiting = _cells(cell("rail", "expert", rail[:5]), cell("rail-fixed-w", "expert", fixed))
    judged = power_verdicts.judge(item, waiting, reps=REPS)
    assert judged.verdict is None and judged.seeds_done == 5
    judged = power_verdicts.judge(item, cells, reps=REPS)
    assert judged.verdict.verdict == SUPPORTED and judged.interval.low > 0
    at_six = _cells(cell("rail", "expert", rail[:6]), cell("rail-fixed-w", "expert", fixed[:6]))
    assert power_verdicts.judge(item, at_six, reps=REPS) == judged
    # All ten seeds would not say so (the point is the control's).
    wider = power_verdicts.judge(dict(item, n=10), cells, reps=REPS)
    assert wider.verdict.verdict != SUPPORTED and wider.interval.point < 0


@pytest.mark.parametrize(("extra_rail", "extra_fixed", "verdict"), [
    ([0.9] * 7, [0.9] * 7, EQUIVALENT),
    ([1.0, 0.6, 1.0, 0.6, 1.0, 0.6, 1.0], [0.6, 1.0, 0.6, 1.0, 0.6, 1.0, 0.6], INCONCLUSIVE),
])
def test_the_verdict_at_n_follows_the_comparison_rule(extra_rail, extra_fixed,
                                                      verdict) -> None:
    rail, fixed = [0.9, 0.8, 0.95], [0.85, 0.9, 0.8]
    cells = _cells(cell("rail", "expert", rail + extra_rail),
                   cell("rail-fixed-w", "expert", fixed + extra_fixed))
    item = _item(_plan(cells, n=10), FIXED_W, "Push")
    assert power_verdicts.judge(item, cells, reps=REPS).verdict.verdict == verdict


def test_robustness_is_judged_against_its_margin() -> None:
    """(a) at Push/poor: -0.067 at 3 seeds (the interval holds -0.10); at n = 8 the poor
    cell matches expert: the interval lies above -0.10, supported."""
    cells = _cells(cell("rail", "expert", [0.90, 0.80, 0.95] + [0.9] * 5),
                   cell("rail", "poor", [0.85, 0.9, 0.7] + [0.9] * 5))
    plan = _plan(cells, n=8)
    item = _item(plan, "(a) rail v rail, expert", "Push/poor")
    judged = power_verdicts.judge(item, cells, reps=REPS)
    assert judged.verdict.verdict == SUPPORTED and judged.interval.low > -0.10
    text = power_verdicts._state_text(judged)
    assert text.startswith("supported (margin -0.10): ")


def test_cells_that_are_not_the_plans_runs_are_refused() -> None:
    rail, fixed = [0.9, 0.8, 0.95, 0.9], [0.85, 0.9, 0.8, 0.5]
    cells = _cells(cell("rail", "expert", rail), cell("rail-fixed-w", "expert", fixed))
    item = _item(_plan(cells, n=4), FIXED_W, "Push")
    other = _cells(cell("rail", "expert", [0.9, 0.8, 0.9, 0.9]),
                   cell("rail-fixed-w", "expert", fixed))
    with pytest.raises(ValueError, match="the plan was not made from these runs"):
        power_verdicts.judge(item, other, reps=REPS)
    with pytest.raises(ValueError, match="no finished runs of cell"):
        power_verdicts.judge(item, _cells(cell("rail", "expert", rail)), reps=REPS)


def test_the_table_says_waiting_undecidable_and_deferred() -> None:
    rail, fixed = [0.9, 0.8, 0.95], [0.85, 0.9, 0.8]
    cells = _cells(cell("rail", "expert", rail), cell("rail-fixed-w", "expert", fixed))
    plan = _plan(cells, n=6)
    item = _item(plan, FIXED_W, "Push")
    plan["comparisons"] = [item, dict(item, n=None)]
    plan["deferred"] = [dict(item, n=8)]
    judged = [power_verdicts.judge(i, cells, reps=REPS) for i in plan["comparisons"]]
    table = power_verdicts.verdicts_table(plan, judged)
    assert [row[-1] for row in table.rows] == [
        "waiting: 3 of 6 seeds", "no seeds planned (undecidable within 10)",
        "deferred by the plan's budget: not judged"]
    # IQM of 3 = their mean: 0.883 - 0.850 = +0.03, in every row (the plan's, not a rerun).
    assert len({row[3] for row in table.rows}) == 1 and table.rows[0][3].startswith("+0.03 [")


@pytest.mark.parametrize(("text", "message"), [
    ("not json", "not readable as a plan"),
    ('{"schema_version": 99}', "schema_version 99; this code reads 1"),
    ('{"schema_version": 1, "comparisons": [{"label": "x"}]}',
     r"comparisons\[0\] lacks key, control"),
])
def test_a_bad_plan_file_is_refused_by_name(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "power_plan.json"
    path.write_text(text)
    with pytest.raises(power_verdicts.PlanFileError, match=message):
        power_verdicts.load_plan(path)


def test_a_written_plan_loads(tmp_path: Path) -> None:
    cells = _cells(cell("rail", "expert", [0.9, 0.8, 0.95]),
                   cell("rail-fixed-w", "expert", [0.85, 0.9, 0.8]))
    path = tmp_path / "power_plan.json"
    path.write_text(json.dumps(_plan(cells)))
    assert power_verdicts.load_plan(path) == _plan(cells)
