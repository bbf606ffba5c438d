"""The claim rules of benchmark.report.claims on hand-built cells, intervals and small
results tables: each verdict's branches and boundaries, the words printed beside it, and
the keyed bootstrap streams behind each interval (values worked out by hand, or from
benchmark.report.stats on the stream the rule names). Fast: no paper is written."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
import pytest

from benchmark.report import claims
from benchmark.report.cells import Cell
from benchmark.report.claims import (
    AT_RAILS_BUDGET,
    EQUIVALENT,
    INCONCLUSIVE,
    NOT_SUPPORTED,
    SUPPORTED,
    ClaimResult,
    Verdict,
)
from benchmark.report.metrics import make_curve
from benchmark.report.paper import prepare
from benchmark.report.stats import (
    Interval,
    difference_interval,
    interval_estimate,
    keyed_generator,
)
from benchmark.report.tables import Comparison, with_interval

REPS = 200
STREAM_REPS = 50
"""Few resamples: the keyed stream behind an interval shows in its two decimals."""
S, N, I, E = SUPPORTED, NOT_SUPPORTED, INCONCLUSIVE, EQUIVALENT  # noqa: E741


def cell(method: str, level: str, finals: Sequence[float], *, task: str = "Push",
         demo: float | None = None, budget: int | None = None, curves=()) -> Cell:
    return Cell(task, method, level, tuple(range(len(finals))), np.asarray(finals, float),
                demo, budget, tuple(curves))


def cells_of(*cells: Cell) -> dict:
    return {c.key: c for c in cells}


# --- the rules as printed ------------------------------------------------------------------


def test_the_comparison_rule_names_the_difference_in_rails_favour():
    assert claims.comparison_rule() == (
        "supported if the 95% CI of IQM(rail) - IQM(X) of final_success over the cells both "
        "ran lies above 0; not supported if it lies below 0; equivalent if it contains 0 and "
        "lies within +-0.05 (ends included): the two differ by no more than that; "
        "inconclusive otherwise (the CI straddles 0 and a margin), or when a cell has fewer "
        "than 3 seeds of either")
    assert "lies within +-10k env steps" in claims.comparison_rule("steps_to_0.8")
    assert "lies within +-0.05" in claims.comparison_rule(AT_RAILS_BUDGET)
    assert claims.comparison_rule("auc").startswith(
        "supported if the 95% CI of IQM(rail) - IQM(X) of auc over the cells")
    assert claims.comparison_rule("steps_to_0.8").startswith(
        "supported if the 95% CI of IQM(X) - IQM(rail) of steps_to_0.8 (env steps rail "
        "saves) over the cells both ran lies above 0;")
    assert claims.comparison_rule(AT_RAILS_BUDGET).startswith(
        "supported if the 95% CI of IQM(rail's final success) - IQM(X's success at rail's "
        "budget) over the cells both ran lies above 0;")
    assert claims.comparison_rule("final_success") == claims.COMPARISON_RULE


def test_the_robustness_and_margin_rules_state_their_margins():
    assert claims.robustness_rule("auc") == (
        "for each level below expert, the 95% CI of IQM(rail at that level) - IQM(rail, "
        "expert) of auc on the same task: supported if every CI lies above -0.10; not "
        "supported if any lies below -0.10; inconclusive otherwise, without expert and "
        "lower-level cells, or with fewer than 3 seeds in one")
    assert claims.margin_rule("auc") == (
        "for each level below expert, the 95% CI of IQM(rail's auc) minus the "
        "demonstrations' measured success: supported if every CI lies above 0.20; not "
        "supported if any lies below 0.20; inconclusive otherwise or with fewer than 3 seeds "
        "in a cell; the verdict at each level is printed in the evidence")
    assert claims.robustness_rule() == claims.ROBUSTNESS_RULE
    assert claims.margin_rule() == claims.MARGIN_RULE


def test_a_verdict_prints_its_reason_in_brackets():
    assert str(Verdict(S)) == "supported"
    assert str(Verdict(I, "no runs of bc")) == "inconclusive (no runs of bc)"


# --- interval verdicts ---------------------------------------------------------------------


@pytest.mark.parametrize(("low", "high", "threshold", "expected"), [
    (0.1, 0.9, 0.0, Verdict(S)), (-0.9, -0.1, 0.0, Verdict(N)),
    (0.0, 0.9, 0.0, Verdict(I, "the CI contains 0.00")),  # touching 0 is not above it
    (-0.9, 0.0, 0.0, Verdict(I, "the CI contains 0.00")),  # nor below it
    (0.21, 0.3, 0.2, Verdict(S)), (0.1, 0.19, 0.2, Verdict(N)),
    (0.1, 0.3, 0.2, Verdict(I, "the CI contains 0.20")),
    # Ends a few ulps off the threshold are on it: 0.3 - 0.1 - 0.2 is -2.8e-17,
    # 0.4 - 0.3 - 0.1 is +2.8e-17.
    (-0.9, 0.3 - 0.1 - 0.2, 0.0, Verdict(I, "the CI contains 0.00")),
    (0.4 - 0.3 - 0.1, 0.9, 0.0, Verdict(I, "the CI contains 0.00")),
])
def test_interval_verdict_against_its_threshold(low, high, threshold, expected):
    assert claims.interval_verdict(Interval((low + high) / 2, low, high), threshold) == expected


@pytest.mark.parametrize(("low", "high", "margin", "expected"), [
    (-0.05, 0.1, -0.1, Verdict(S)), (-0.3, -0.15, -0.1, Verdict(N)),
    (-0.1, 0.1, -0.1, Verdict(I, "a CI contains -0.10")),  # equal to the margin: neither
    (-0.3, -0.1, -0.1, Verdict(I, "a CI contains -0.10")),
    (0.3, 0.5, 0.2, Verdict(S)), (0.05, 0.15, 0.2, Verdict(N)),
    (0.1, 0.3, 0.2, Verdict(I, "a CI contains 0.20")),  # unsigned for a positive margin
    (0.4 - 0.3, 0.5, 0.1, Verdict(I, "a CI contains 0.10")),  # 0.10000000000000003
    (0.0, 0.3 - 0.2, 0.1, Verdict(I, "a CI contains 0.10")),  # 0.09999999999999998
])
def test_margin_verdict_against_its_margin(low, high, margin, expected):
    assert claims._margin_verdict(Interval((low + high) / 2, low, high), margin) == expected


def comparison(seeds: int, difference: Interval | None,
               metric: str = "final_success") -> Comparison:
    pairs = () if difference is None else (
        (cell("rail", "expert", [0.9] * seeds), cell("bc", "expert", [0.5] * 5)),)
    return Comparison("rail", "bc", pairs, difference,
                      None if difference is None else Interval(1.0, 1.0, 1.0), metric=metric)


@pytest.mark.parametrize(("metric", "low", "high", "expected"), [
    # Success-valued metrics: m = 0.05.
    ("final_success", -0.03, 0.04, Verdict(E, "within +-0.05")),  # wholly inside
    ("auc", -0.05, 0.05, Verdict(E, "within +-0.05")),  # touching m: the ends count
    ("auc", -0.05, 0.1 + 0.2 - 0.25, Verdict(E, "within +-0.05")),  # 0.05000000000000004 is m
    ("final_success", -0.02, 0.06, Verdict(I, "the CI contains 0 and crosses +-0.05")),
    ("success_at_50k", -0.07, 0.01, Verdict(I, "the CI contains 0 and crosses +-0.05")),
    ("final_success", 0.01, 0.04, Verdict(S)),  # inside +-m but above 0: the sign decides
    ("final_success", -0.04, -0.01, Verdict(N)),
    # steps_to_* (lower is better; the difference is the env steps rail saves): m = 10k.
    ("steps_to_0.8", -10_000.0, 10_000.0, Verdict(E, "within +-10k env steps")),
    ("steps_to_0.8", -4_000.0, 9_000.0, Verdict(E, "within +-10k env steps")),
    ("steps_to_0.8", -4_000.0, 15_000.0,
     Verdict(I, "the CI contains 0 and crosses +-10k env steps")),
    ("steps_to_0.8", 5_000.0, 8_000.0, Verdict(S)),
])
def test_the_equivalence_verdict_against_its_margin(metric, low, high, expected):
    difference = Interval((low + high) / 2, low, high)
    assert claims.comparison_verdict(comparison(3, difference, metric),
                                     has_runs=True) == expected


def test_equivalence_needs_the_seeds_of_any_other_verdict():
    inside = Interval(0.0, -0.01, 0.01)
    assert claims.comparison_verdict(comparison(2, inside), has_runs=True) == Verdict(
        I, "fewer than 3 seeds per cell of rail v bc")


def test_comparison_verdict_branches():
    above = Interval(0.4, 0.3, 0.5)
    assert claims.comparison_verdict(comparison(3, above), has_runs=False) == Verdict(
        I, "no runs of bc")
    assert claims.comparison_verdict(comparison(3, None), has_runs=True) == Verdict(
        I, "no cell where both rail and bc ran")
    assert claims.comparison_verdict(comparison(2, above), has_runs=True) == Verdict(
        I, "fewer than 3 seeds per cell of rail v bc")
    assert claims.comparison_verdict(comparison(3, above), has_runs=True) == Verdict(S)
    below = Interval(-0.4, -0.5, -0.3)
    assert claims.comparison_verdict(comparison(3, below), has_runs=True) == Verdict(N)


@pytest.mark.parametrize(("verdicts", "expected"), [
    ([], Verdict(I, "")),
    ([Verdict(S), Verdict(S)], Verdict(S)),
    ([Verdict(S), Verdict(I, "a"), Verdict(I, "b")], Verdict(I, "a; b")),
    ([Verdict(I, "a"), Verdict(N), Verdict(S)], Verdict(N)),
    ([Verdict(I, "a"), Verdict(I, "")], Verdict(I, "a")),  # an empty reason adds nothing
    ([Verdict(S, "kept apart"), Verdict(I, "a")], Verdict(I, "a")),  # only inconclusive's
    ([Verdict(E, "x: within"), Verdict(E, "y: within")], Verdict(E, "x: within; y: within")),
    ([Verdict(S), Verdict(E, "y: within")], Verdict(I, "y: within")),  # mixed: undecided
    ([Verdict(E, "x: within"), Verdict(N)], Verdict(N)),
])
def test_combine_several_controls(verdicts, expected):
    assert claims.combine(verdicts) == expected


def test_a_per_cell_rule_without_cells_says_what_is_missing():
    assert claims._worst([], "no cells") == Verdict(I, "no cells")
    assert claims._worst([Verdict(S), Verdict(I, "x")], "no cells") == Verdict(I, "x")


# --- comparison claims ---------------------------------------------------------------------


def test_a_comparison_claim_by_hand():
    # constant seeds: every resample gives 0.9 - 0.4, and rail wins every pair
    cells = cells_of(cell("rail", "expert", [0.9] * 3), cell("bc", "expert", [0.4] * 3))
    result = claims._comparison_claim("f", "beats BC", ["bc"], cells, seed=0, reps=REPS)
    assert result == ClaimResult(
        "f", "beats BC", "bc",
        "bc, cells Push/expert (3 v 3 seeds): IQM rail - bc = +0.50 [+0.50, +0.50]; "
        "P(rail > bc) = 1.00 [1.00, 1.00]",
        claims.comparison_rule().replace("X", "bc"), Verdict(S), judged_tasks=("Push",))
    assert "IQM(rail) - IQM(bc) of final_success" in result.rule


def test_comparison_claims_judges_each_metric_by_one_rule():
    def flat(finals):
        return [make_curve([0, 10], [f, f], 10) for f in finals]  # auc = final success

    cells = cells_of(cell("rail", "expert", [0.9] * 3, curves=flat([0.9] * 3)),
                     cell("bc", "expert", [0.4] * 3, curves=flat([0.4] * 3)))
    chosen = claims.comparison_claims("f", "beats BC", ["bc"], cells, seed=0, reps=REPS,
                                      metrics=("auc", "final_success"))
    assert [c.metric for c in chosen] == ["auc", "final_success"]
    assert chosen[0].evidence.startswith("bc, cells Push/expert (3 v 3 seeds): IQM rail - bc "
                                         "= +0.50 [+0.50, +0.50]")
    assert [c.verdict for c in chosen] == [Verdict(S), Verdict(S)]
    # by default on the claim's metrics, each on the stream of the seed given (ten noisy
    # seeds a side and few resamples: another seed prints another interval)
    rail = [0.93, 0.17, 0.71, 0.38, 0.55, 0.02, 0.84, 0.29, 0.62, 0.46]
    bc = [0.81, 0.23, 0.57, 0.95, 0.34, 0.68, 0.12, 0.46, 0.05, 0.77]
    noisy = cells_of(cell("rail", "expert", rail, curves=flat(rail)),
                     cell("bc", "expert", bc, curves=flat(bc)))
    default = claims.comparison_claims("d", "HC helps", ["bc"], noisy, seed=0, reps=STREAM_REPS)
    assert [c.metric for c in default] == list(claims.CLAIM_METRICS["d"])
    assert default == [claims._comparison_claim("d", "HC helps", ["bc"], noisy, seed=0,
                                                reps=STREAM_REPS, metric=metric)
                       for metric in claims.CLAIM_METRICS["d"]]
    other = claims._comparison_claim("d", "HC helps", ["bc"], noisy, seed=1, reps=STREAM_REPS,
                                     metric="auc")
    assert other.evidence != default[0].evidence


def test_a_control_without_runs_or_common_cells():
    cells = cells_of(cell("rail", "expert", [0.9] * 3), cell("bc", "poor", [0.4] * 3))
    result = claims._comparison_claim("f", "beats BC", ["bc"], cells, seed=0, reps=REPS)
    assert result.evidence == "bc: no common cells"
    assert result.verdict == Verdict(I, "no cell where both rail and bc ran")
    result = claims._comparison_claim("e", "beats GAIL", ["gail"], cells, seed=0, reps=REPS)
    assert result.evidence == "gail: no runs"
    assert result.verdict == Verdict(I, "no runs of gail")


def test_several_controls_are_each_judged_and_combined():
    cells = cells_of(cell("rail", "expert", [0.9] * 3), cell("rail-no-vr", "expert", [0.4] * 3),
                     cell("rail-fixed-w", "expert", [0.9] * 2))
    result = claims._comparison_claim("c", "VR helps", ["rail-no-vr", "rail-fixed-w"], cells,
                                      seed=0, reps=REPS)
    assert result.control == "rail-no-vr, rail-fixed-w"
    assert result.verdict == Verdict(I, "fewer than 3 seeds per cell of rail v rail-fixed-w")
    # The verdict matrix says why beside the bare word.
    assert result.note == "fewer than 3 seeds of rail-fixed-w in a cell"
    assert result.evidence == (
        "rail-no-vr, cells Push/expert (3 v 3 seeds): IQM rail - rail-no-vr = +0.50 "
        "[+0.50, +0.50]; P(rail > rail-no-vr) = 1.00 [1.00, 1.00]; "
        "rail-fixed-w, cells Push/expert (3 v 2 seeds): IQM rail - rail-fixed-w = +0.00 "
        "[+0.00, +0.00]; P(rail > rail-fixed-w) = 0.50 [0.50, 0.50]")
    assert result.rule == (
        "X in rail-no-vr, rail-fixed-w: " + claims.SEVERAL_CONTROLS_RULE
        + "; comparison rule: " + claims.comparison_rule())


def speed_cell(method: str, reach_at: int, *, seeds: int = 3, level: str = "poor",
               budget: int = 100_000) -> Cell:
    """Seeds whose success jumps from 0 to 0.8 at ``reach_at`` env steps (never if past the
    budget), evaluated every 10k."""
    steps = np.arange(0, budget + 1, 10_000)
    curve = make_curve(steps, np.where(steps >= reach_at, 0.8, 0.0), budget)
    return cell(method, level, [float(curve.success[-1])] * seeds, budget=budget,
                curves=[curve] * seeds)


def test_a_speed_claim_counts_the_seeds_that_reached_and_reads_faster():
    cells = cells_of(speed_cell("rail", 20_000), speed_cell("rail-no-hc", 200_000))
    result = claims._comparison_claim("d", "HC helps", ["rail-no-hc"], cells, seed=0,
                                      reps=REPS, metric="steps_to_0.8")
    # rail reaches 0.8 at 20k; the control never, and counts its budget, 100k
    assert result.evidence == (
        "rail-no-hc, cells Push/poor (3 v 3 seeds): IQM rail-no-hc - rail = +80k [+80k, "
        "+80k]; P(rail faster than rail-no-hc) = 1.00 [1.00, 1.00]; reached 0.8: rail 3/3, "
        "rail-no-hc 0/3 seeds (the others counted at their budget)")
    assert result.verdict == Verdict(S) and result.metric == "steps_to_0.8"
    auc = claims._comparison_claim("d", "HC helps", ["rail-no-hc"], cells, seed=0, reps=REPS,
                                   metric="auc")
    assert "reached" not in auc.evidence  # auc is not censored
    # rail's auc: (10k * 0.4 + 80k * 0.8) / 100k = 0.68; the control's 0
    assert auc.evidence.startswith("rail-no-hc, cells Push/poor (3 v 3 seeds): IQM rail - "
                                   "rail-no-hc = +0.68 [+0.68, +0.68]; P(rail > rail-no-hc)")


def gail_cell(level: str = "poor", budget: int = 400_000, at_rails_budget: float = 0.2,
              seeds: int = 3) -> Cell:
    curve = make_curve([0, 50_000, 100_000, budget], [0.0, 0.1, at_rails_budget, 1.0], budget)
    return cell("gail", level, [1.0] * seeds, budget=budget, curves=[curve] * seeds)


def test_beating_gail_at_rails_budget_reads_gail_there():
    cells = cells_of(speed_cell("rail", 20_000), gail_cell())
    result = claims._comparison_claim("e", "beats GAIL", ["gail"], cells, seed=0, reps=REPS,
                                      metric=AT_RAILS_BUDGET)
    assert result.evidence == (
        "gail, cells Push/poor (3 v 3 seeds): IQM rail - gail (X's success_at_100k) = +0.60 "
        "[+0.60, +0.60]; P(rail > gail) = 1.00 [1.00, 1.00]; budgets: rail 100000, gail "
        "400000 env steps")
    assert result.verdict == Verdict(S) and result.metric == AT_RAILS_BUDGET
    assert result.rule.startswith("supported if the 95% CI of IQM(rail's final success) - "
                                  "IQM(gail's success at rail's budget)")


def test_rails_budget_must_be_one_whole_thousand_on_the_common_cells():
    gail = gail_cell()
    one = cells_of(speed_cell("rail", 20_000), gail)
    assert claims.at_rails_budget(one, "gail") == "success_at_100k"
    # a rail cell without a gail cell beside it does not count
    apart = cells_of(speed_cell("rail", 20_000),
                     speed_cell("rail", 20_000, level="expert", budget=50_000), gail)
    assert claims.at_rails_budget(apart, "gail") == "success_at_100k"
    two = cells_of(speed_cell("rail", 20_000),
                   speed_cell("rail", 20_000, level="expert", budget=50_000), gail,
                   gail_cell("expert"))
    assert claims.at_rails_budget(two, "gail") is None
    assert claims.at_rails_budget(cells_of(cell("rail", "poor", [0.9] * 3), gail),
                                   "gail") is None  # no budget recorded
    odd = cells_of(speed_cell("rail", 20_000, budget=100_500), gail)
    assert claims.at_rails_budget(odd, "gail") is None
    assert claims.at_rails_budget(cells_of(speed_cell("rail", 20_000)), "gail") is None
    result = claims._comparison_claim("e", "beats GAIL", ["gail"], two, seed=0, reps=REPS,
                                      metric=AT_RAILS_BUDGET)
    assert result.evidence == "gail: no single rail budget"
    assert result.verdict == Verdict(I, "no single rail budget on the cells of rail and gail")
    alone = claims._comparison_claim("e", "beats GAIL", ["gail"],
                                     cells_of(speed_cell("rail", 20_000)), seed=0, reps=REPS,
                                     metric=AT_RAILS_BUDGET)
    assert alone.evidence == "gail: no runs" and alone.verdict == Verdict(I, "no runs of gail")


def test_budgets_are_noted_only_when_they_differ():
    same = Comparison("rail", "gail", ((cell("rail", "poor", [1], budget=5),
                                        cell("gail", "poor", [1], budget=5)),), None, None)
    assert claims._budgets(same) == ""
    differ = Comparison("rail", "gail", (
        (cell("rail", "poor", [1], budget=5), cell("gail", "poor", [1], budget=None)),
        (cell("rail", "good", [1], budget=7), cell("gail", "good", [1], budget=None))),
        None, None)
    assert claims._budgets(differ) == "budgets: rail 5/7, gail ? env steps"


# --- (a) robustness and (b) the margin over the demonstrator ------------------------------


NOISY_EXPERT = [0.6, 0.8, 1.0, 0.9, 0.7]
NOISY_POOR = [0.5, 0.9, 0.6, 0.8, 0.4]


def test_robustness_on_its_keyed_stream():
    cells = cells_of(cell("rail", "expert", NOISY_EXPERT), cell("rail", "poor", NOISY_POOR),
                     cell("gail", "poor", [0.0] * 5))  # another method: not judged
    result = claims.robustness_claim(cells, seed=0, reps=STREAM_REPS)
    expected = difference_interval([np.array(NOISY_POOR)], [np.array(NOISY_EXPERT)], "iqm",
                                   reps=STREAM_REPS,
                                   rng=keyed_generator(0, "robust", "Push", "poor"))
    other = difference_interval([np.array(NOISY_POOR)], [np.array(NOISY_EXPERT)], "iqm",
                                reps=STREAM_REPS,
                                rng=keyed_generator(0, "robust-final_success", "Push", "poor"))
    assert with_interval(expected, signed=True) != with_interval(other, signed=True)
    assert result.evidence == ("Push/poor - Push/expert (5 v 5 seeds): IQM difference "
                               + with_interval(expected, signed=True))
    assert result.verdict == claims._margin_verdict(expected, -0.10)
    assert (result.key, result.claim, result.control, result.rule, result.metric) == (
        "a", "robust to the quality of the demonstrations", "rail with expert demonstrations",
        claims.ROBUSTNESS_RULE, "final_success")


def test_robustness_on_auc_has_its_own_stream():
    def curves(finals: Sequence[float]):
        return [make_curve([0, 10], [0.0, f], 10) for f in finals]  # auc = final / 2

    cells = cells_of(cell("rail", "expert", NOISY_EXPERT, curves=curves(NOISY_EXPERT)),
                     cell("rail", "poor", NOISY_POOR, curves=curves(NOISY_POOR)))
    result = claims.robustness_claim(cells, seed=0, reps=STREAM_REPS, metric="auc")
    expected = difference_interval([np.array(NOISY_POOR) / 2], [np.array(NOISY_EXPERT) / 2],
                                   "iqm", reps=STREAM_REPS,
                                   rng=keyed_generator(0, "robust-auc", "Push", "poor"))
    assert result.evidence.endswith("IQM difference " + with_interval(expected, signed=True))
    assert result.rule == claims.robustness_rule("auc") and result.metric == "auc"


def test_robustness_verdicts_and_their_seed_rule():
    good = cell("rail", "expert", [0.9] * 3)
    assert claims.robustness_claim(cells_of(good, cell("rail", "poor", [0.85] * 3)), seed=0,
                                   reps=REPS).verdict == Verdict(S)  # -0.05 > -0.10
    assert claims.robustness_claim(cells_of(good, cell("rail", "poor", [0.5] * 3)), seed=0,
                                   reps=REPS).verdict == Verdict(N)
    # one level fails, the other holds: not supported
    both = cells_of(good, cell("rail", "poor", [0.5] * 3), cell("rail", "good", [0.9] * 3))
    assert claims.robustness_claim(both, seed=0, reps=REPS).verdict == Verdict(N)
    # two seeds on either side: inconclusive, whatever the interval says
    few = claims.robustness_claim(cells_of(good, cell("rail", "poor", [0.5] * 2)), seed=0,
                                  reps=REPS)
    assert few.verdict == Verdict(I, "fewer than 3 seeds per cell")
    few_expert = cells_of(cell("rail", "expert", [0.9] * 2), cell("rail", "poor", [0.85] * 3))
    assert claims.robustness_claim(few_expert, seed=0, reps=REPS).verdict == Verdict(
        I, "fewer than 3 seeds per cell")
    # an inconclusive verdict keeps its own reason, few seeds or not: poor's CI holds -0.10
    # (-0.07 by IQM, -0.20 where every resample is 0.8 v 1.0); good's two seeds lie above it
    straddle = cells_of(cell("rail", "expert", [1.0, 1.0, 0.8]),
                        cell("rail", "poor", [1.0, 0.8, 0.8]), cell("rail", "good", [1.0] * 2))
    assert claims.robustness_claim(straddle, seed=0, reps=REPS).verdict == Verdict(
        I, "a CI contains -0.10")
    # no expert cell on the lower level's task: nothing to judge
    other_task = cells_of(good, cell("rail", "poor", [0.5] * 3, task="PickAndPlace"))
    result = claims.robustness_claim(other_task, seed=0, reps=REPS)
    assert result.evidence == "none"
    assert result.verdict == Verdict(I, "no rail runs at expert and a lower level of one task")


def number_interval(interval: Interval, shift: float) -> str:
    return with_interval(Interval(interval.point + shift, interval.low + shift,
                                  interval.high + shift), signed=True)


def test_the_margin_on_its_keyed_stream():
    cells = cells_of(cell("rail", "poor", NOISY_POOR, demo=0.25),
                     cell("rail", "expert", [1.0] * 5, demo=1.0),  # expert: not judged
                     cell("rail", "none", [0.0] * 5),  # no demos: not judged
                     cell("gail", "poor", [0.0] * 5, demo=0.25))  # not rail
    result = claims.margin_claim(cells, seed=0, reps=STREAM_REPS)
    own = interval_estimate([np.array(NOISY_POOR)], "iqm", reps=STREAM_REPS,
                            rng=keyed_generator(0, "final", "Push", "rail", "poor", "iqm"))
    margin = Interval(own.point - 0.25, own.low - 0.25, own.high - 0.25)
    verdict = claims._margin_verdict(margin, 0.20)
    elsewhere = interval_estimate([np.array(NOISY_POOR)], "iqm", reps=STREAM_REPS,
                                  rng=keyed_generator(0, "FINAL", "Push", "rail", "poor", "iqm"))
    assert with_interval(own) != with_interval(elsewhere)  # the stream shows
    # IQM of 0.4 0.5 0.6 0.8 0.9: the mean of the middle three, 0.63
    assert result.evidence == (f"Push/poor (5 seeds): IQM 0.63 vs the demonstrations' 0.25, "
                               f"margin {with_interval(margin, signed=True)}: "
                               f"{verdict.verdict}")
    assert result.verdict == verdict
    assert (result.key, result.claim, result.control, result.rule, result.metric) == (
        "b", "outperforms a sub-optimal demonstrator by a large margin",
        "the demonstrations' measured success", claims.MARGIN_RULE, "final_success")
    on_auc = claims.margin_claim(
        cells_of(cell("rail", "poor", NOISY_POOR, demo=0.25,
                      curves=[make_curve([0], [f], 0) for f in NOISY_POOR])),
        seed=0, reps=STREAM_REPS, metric="auc")  # budget 0: auc is the one evaluation's
    own = interval_estimate([np.array(NOISY_POOR)], "iqm", reps=STREAM_REPS,  # success
                            rng=keyed_generator(0, "auc", "Push", "rail", "poor", "iqm"))
    assert f"margin {number_interval(own, -0.25)}:" in on_auc.evidence
    assert on_auc.rule == claims.margin_rule("auc") and on_auc.metric == "auc"


def test_margin_verdicts_per_level():
    wide = cell("rail", "good", [0.45] * 4, demo=0.25)  # margin exactly 0.20: not above it
    clear = cell("rail", "poor", [0.95] * 3, demo=0.25)  # margin 0.70
    result = claims.margin_claim(cells_of(wide, clear), seed=0, reps=REPS)
    assert result.evidence == (
        "Push/good (4 seeds): IQM 0.45 vs the demonstrations' 0.25, margin +0.20 [+0.20, "
        "+0.20]: inconclusive; Push/poor (3 seeds): IQM 0.95 vs the demonstrations' 0.25, "
        "margin +0.70 [+0.70, +0.70]: supported")
    assert result.verdict == Verdict(I, "a CI contains 0.20")
    failing = cell("rail", "good", [0.8] * 3, demo=0.75)
    assert claims.margin_claim(cells_of(failing, clear), seed=0, reps=REPS).verdict == Verdict(N)
    assert claims.margin_claim(cells_of(clear), seed=0, reps=REPS).verdict == Verdict(S)
    few = claims.margin_claim(cells_of(cell("rail", "poor", [0.95] * 2, demo=0.25)), seed=0,
                              reps=REPS)
    assert few.verdict == Verdict(I, "fewer than 3 seeds per cell")
    unknown = claims.margin_claim(cells_of(cell("rail", "poor", [0.95] * 3),
                                           cell("rail", "medium", [0.95] * 3, demo=0.5)),
                                  seed=0, reps=REPS)
    assert unknown.evidence.startswith("Push/poor: demonstrations' success not recorded; "
                                       "Push/medium (3 seeds): IQM 0.95")
    assert unknown.verdict == Verdict(I, "a demonstrator's success is unrecorded")
    none = claims.margin_claim(cells_of(cell("rail", "expert", [0.9] * 3)), seed=0, reps=REPS)
    assert none.evidence == "none"
    assert none.verdict == Verdict(I, "no rail runs with sub-optimal demonstrations")


# --- (g) convergence -------------------------------------------------------------------------


@pytest.mark.parametrize(("values", "diverged"), [
    ([math.nan, math.nan], False),  # never recorded
    ([math.nan, 1.0, 2.0], False),  # recorded from the first update on
    ([1.0, math.nan], True), ([math.nan, 1.0, math.inf], True), ([1.0, 2.0], False),
    ([-math.inf, 1.0], False),  # non-finite only before the first finite record
])
def test_diverged_means_non_finite_after_the_first_finite_record(values, diverged):
    assert claims._diverged(np.array(values)) is diverged


def run_rows(seed: int, curve: Sequence[float], *, method: str = "rail",
             state: str = "done", level: str = "expert", task: str = "Push",
             every: int = 1000, **diagnostics: Sequence[float]) -> list[dict]:
    """The rows `railbench results build` writes for one run's curve."""
    return [{"study": "s", "task": task, "method": method, "demo_level": level,
             "demo_success_rate": 1.0, "seed": seed, "budget_env_steps": every * (len(curve) - 1),
             "run_id": f"{task}-{method}-{level}-{seed}", "run_state": state,
             "env_steps": i * every, "success_rate": float(s),
             **{f"diag_{k}": v[i] for k, v in diagnostics.items()}}
            for i, s in enumerate(curve)]


def convergence(*runs: list[dict], reps: int = REPS) -> ClaimResult:
    frame = pd.DataFrame([row for rows in runs for row in rows])
    frame["demo_level"] = frame["demo_level"].astype("string")
    inputs = prepare(frame, source="a synthetic table")
    return claims.convergence_claim(inputs.results, inputs.cells, seed=0, reps=reps)


FLAT = [0.0] * 5 + [0.9] * 15  # reaches 0.8 at 5k; the last two windows equal


def test_a_flat_curve_converges():
    result = convergence(*(run_rows(seed, FLAT) for seed in range(3)))
    assert result.verdict == Verdict(S)
    assert result.evidence == (
        "cells Push/expert (3 seeds): change of success over the last 5 evaluations +0.00 "
        "[+0.00, +0.00]; steps_to_0.8 (mean of min(T, budget)): Push/expert 5k (3/3 "
        "reached); diagnostics finite throughout")
    assert (result.key, result.control, result.rule) == (
        "g", "rail's own curves and diagnostics", claims.CONVERGENCE_RULE)


def window_curve(before: float, last: float) -> list[float]:
    """Ten evaluations: five at ``before`` then five at ``last`` (mean change last - before)."""
    return [before] * 5 + [last] * 5


def test_a_change_of_exactly_the_margin_still_converges():
    # 0.1 - 0.0 and 0.0 - 0.1 are exactly +-0.1 in floats (four seeds: their mean too)
    up = convergence(*(run_rows(seed, window_curve(0.0, 0.1)) for seed in range(4)))
    assert "+0.10 [+0.10, +0.10]" in up.evidence and up.verdict == Verdict(S)
    down = convergence(*(run_rows(seed, window_curve(0.1, 0.0)) for seed in range(4)))
    assert "-0.10 [-0.10, -0.10]" in down.evidence and down.verdict == Verdict(S)
    # ten evaluations are enough: two windows (nine are not: the test below)
    assert "steps_to_0.8 (mean of min(T, budget)): Push/expert 9k (0/4 reached)" in up.evidence


def test_a_rising_or_falling_curve_does_not_converge():
    rising = convergence(*(run_rows(seed, window_curve(0.2, 0.9)) for seed in range(3)))
    assert rising.verdict == Verdict(N) and "+0.70 [+0.70, +0.70]" in rising.evidence
    falling = convergence(*(run_rows(seed, window_curve(0.9, 0.2)) for seed in range(3)))
    assert falling.verdict == Verdict(N) and "-0.70 [-0.70, -0.70]" in falling.evidence
    # the windows are the last five and the five before them, not earlier evaluations
    late = convergence(*(run_rows(seed, [0.9] * 5 + window_curve(0.5, 0.5)) for seed in range(3)))
    assert late.verdict == Verdict(S)


def test_each_run_is_compared_with_its_own_earlier_window():
    # Three flat runs at different levels: each run's change is 0, though the runs' before
    # windows differ (pooling them would give changes -0.3, 0, +0.3).
    result = convergence(*(run_rows(seed, window_curve(level, level))
                           for seed, level in enumerate((0.2, 0.5, 0.8))))
    assert "+0.00 [+0.00, +0.00]" in result.evidence and result.verdict == Verdict(S)


def test_the_plateau_interval_is_on_its_keyed_stream():
    changes = [0.37, -0.23, 0.01, 0.19, -0.11, 0.29]
    result = convergence(*(run_rows(seed, window_curve(0.4, 0.4 + d))
                           for seed, d in enumerate(changes)), reps=50)
    strata = [np.array([(0.4 + d) - 0.4 for d in changes])]
    expected = interval_estimate(strata, "mean", reps=50,
                                 rng=keyed_generator(0, "plateau", "Push/expert (6 seeds)"))
    assert expected.low < -0.1 < expected.high or expected.low < 0.1 < expected.high
    elsewhere = interval_estimate(strata, "mean", reps=50,
                                  rng=keyed_generator(0, "plateau", "Push/good (6 seeds)"))
    assert with_interval(expected, signed=True) != with_interval(elsewhere, signed=True)
    assert (f"cells Push/expert (6 seeds): change of success over the last 5 evaluations "
            f"{with_interval(expected, signed=True)}") in result.evidence
    assert result.verdict == Verdict(I, "the CI crosses +-0.10")


def test_convergence_needs_two_windows_seeds_and_no_failed_runs():
    short = convergence(*(run_rows(seed, [0.5] * 9) for seed in range(3)))
    assert short.verdict == Verdict(I, "no rail runs with 10 evaluations")
    assert "change of success" not in short.evidence
    few = convergence(*(run_rows(seed, FLAT) for seed in range(2)))
    assert few.verdict == Verdict(I, "fewer than 3 seeds per cell")
    failed = convergence(*(run_rows(seed, FLAT) for seed in range(3)),
                         run_rows(3, [0.0, 0.1, 0.2], state="failed"))
    assert failed.verdict == Verdict(I, "failed rail runs")
    assert failed.evidence.endswith("; 1 failed rail run(s)")  # one run, three rows
    other = convergence(*(run_rows(seed, FLAT) for seed in range(3)),
                        run_rows(0, [0.0, 0.1], state="failed", method="gail"),
                        *(run_rows(seed, window_curve(0.0, 0.9), method="rail-no-hc")
                          for seed in range(3)))
    assert other.verdict == Verdict(S)  # another method's failure or rise is not rail's
    assert "failed" not in other.evidence and "rail-no-hc" not in other.evidence


def test_a_diagnostic_turning_non_finite_is_divergence_whatever_the_seeds():
    critic = [math.nan] + [0.5] * 10 + [math.inf] + [0.5] * 8
    result = convergence(run_rows(0, FLAT), run_rows(1, FLAT, critic_loss=critic))
    assert result.verdict == Verdict(N)
    assert result.evidence.endswith("non-finite: diag_critic_loss of Push/expert seed 1")
    q = [0.1] * 19 + [math.nan]
    both = convergence(run_rows(0, FLAT, q_mean=q, d_agent=[math.nan] * 19 + [0.2]),
                       run_rows(1, FLAT), run_rows(2, FLAT))
    assert both.evidence.endswith("non-finite: diag_q_mean of Push/expert seed 0")
    unfinished = convergence(*(run_rows(seed, FLAT) for seed in range(3)),
                             run_rows(3, FLAT, state="running", critic_loss=critic))
    assert unfinished.verdict == Verdict(S)


def test_a_run_read_out_of_order_is_judged_in_env_step_order():
    # recorded from the third evaluation on: in env-step order, finite throughout its record
    critic = [math.nan] * 2 + [0.5] * 18
    rows = [row for seed in range(3) for row in run_rows(seed, FLAT, critic_loss=critic)]
    result = convergence(rows[::-1])
    assert result.verdict == Verdict(S)
    assert "diagnostics finite throughout" in result.evidence


def test_convergence_names_a_missing_column():
    frame = pd.DataFrame(run_rows(0, FLAT)).drop(columns=["run_state"])
    with pytest.raises(ValueError, match=r"missing column.*run_state"):
        claims.convergence_claim(frame, {}, seed=0, reps=REPS)


# --- every claim, pooled and per task, and the tables ------------------------------------------


EXPECTED_ROWS = [
    ("a", "final_success"), ("a", "auc"), ("b", "final_success"), ("b", "auc"),
    ("c", "final_success"), ("c", "auc"), ("c2", "auc"), ("c2", "steps_to_0.8"),
    ("c2", "final_success"), ("d", "auc"), ("d", "steps_to_0.8"), ("d", "final_success"),
    ("e", "final_success"), ("e", AT_RAILS_BUDGET), ("f", "final_success"),
    ("g", "final_success"),
]
CLAIMS = {
    "a": ("robust to the quality of the demonstrations", "rail with expert demonstrations"),
    "b": ("outperforms a sub-optimal demonstrator by a large margin",
          "the demonstrations' measured success"),
    "c": ("the variable reward (VR) helps", "rail-no-vr, rail-fixed-w"),
    "c2": ("the discriminator's imitation reward helps (ours: the 'adversarial' part)",
           "rail-no-disc"),
    "d": ("the hindsight copy (HC) helps (speeds up learning)", "rail-no-hc"),
    "e": ("beats GAIL (the paper: sample-efficiently)", "gail"),
    "f": ("beats BC", "bc"),
    "g": ("converges (training settles; the paper's analysis is theoretical)",
          "rail's own curves and diagnostics"),
}


def evaluate(*runs: list[dict]) -> list[ClaimResult]:
    frame = pd.DataFrame([row for rows in runs for row in rows])
    frame["demo_level"] = frame["demo_level"].astype("string")
    inputs = prepare(frame, source="a synthetic table")
    return claims.evaluate_claims(inputs.results, inputs.cells, seed=0, reps=50)


def test_every_claim_in_order_on_each_metric():
    judged = evaluate(*(run_rows(seed, FLAT) for seed in range(3)))
    assert [(c.key, c.metric) for c in judged] == EXPECTED_ROWS
    assert {c.key: (c.claim, c.control) for c in judged} == CLAIMS
    assert {c.tasks for c in judged} == {"Push"}
    assert judged[-1].verdict == Verdict(S)  # (g) on the flat curves
    assert judged[4].verdict == Verdict(I, "no runs of rail-no-vr; no runs of rail-fixed-w")


def test_several_tasks_are_judged_pooled_then_each_in_task_order():
    judged = evaluate(*(run_rows(seed, FLAT, task="PickAndPlace") for seed in range(3)),
                      *(run_rows(seed, FLAT, task="Push") for seed in range(3)))
    assert len(judged) == 3 * len(EXPECTED_ROWS)
    assert [c.tasks for c in judged[:6]] == ["Push + PickAndPlace", "Push", "PickAndPlace"] * 2
    assert [(c.key, c.metric) for c in judged[::3]] == EXPECTED_ROWS
    pooled, push, pick = judged[-3:]  # (g): the pooled scope has both tasks' cells
    assert "Push/expert (3 seeds), PickAndPlace/expert (3 seeds)" in pooled.evidence
    assert "PickAndPlace" not in push.evidence and "Push/" not in pick.evidence


def test_the_claims_table_and_the_verdict_matrix():
    results = [ClaimResult("a", "robust", "rail with expert", "ev-a", "rule-a", Verdict(S),
                           tasks="Push + PickAndPlace", metric="auc"),
               ClaimResult("a", "robust", "rail with expert", "ev-b", "rule-a",
                           Verdict(I, "few"), tasks="Push", metric="auc"),
               ClaimResult("f", "beats BC", "bc", "ev-f", "rule-f", Verdict(N), tasks="Push")]
    table = claims.claims_table(results)
    assert table.title == "Claims of the paper, judged on our runs"
    assert table.header == ("claim", "tasks", "metric", "against", "evidence", "rule",
                             "verdict")
    assert table.rows[1] == ("(a) robust", "Push", "auc", "rail with expert", "ev-b",
                             "rule-a", "inconclusive (few)")
    notes = " ".join(table.notes)
    for sentence in (
            "Only finished runs count. Each row is one claim on one metric: a claim judged on "
            "several metrics has a row and a verdict per metric. ",
            "IQM: 25% trimmed mean over seeds (and cells); with 3 values nothing is trimmed "
            "and it is the mean. ",
            "Intervals: 95% percentile intervals of a stratified bootstrap over seeds (strata "
            "= task x demo level; the two methods' runs resampled independently). ",
            "P(rail > X): the probability that a rail run beats an X run in the same cell, "
            "ties counting one half, averaged over cells; ",
            "for `steps_to_0.8` (lower is better) the difference is X - rail, the env steps "
            "rail saves, and P counts the faster run as the better. ",
            "`success at rail's budget`: rail's final success against X's success at the last "
            "evaluation at or before rail's budget (equal env steps). ",
            "Tasks: the cells judged (a row per task follows the pooled one when there are "
            "several)."):
        assert sentence in notes
    assert table.notes[1] == claims.METRIC_NOTE
    matrix = claims.verdict_matrix(results)
    assert matrix.title == "Claims: verdict per metric and task"
    assert matrix.header == ("claim", "metric", "Push + PickAndPlace", "Push")
    assert matrix.rows == (("(a) robust", "auc", "supported", "inconclusive"),
                           ("(f) beats BC", "final_success", "-", "not supported"))
    assert matrix.notes == (claims.VERDICT_KEY, "The rules, the evidence and the reason for "
                            "each inconclusive verdict: `paper/tables/claims.md`.")
    assert claims.VERDICT_KEY.startswith("Key: a verdict needs 3 or more seeds")
    assert "against -0.10 for (a)" in claims.VERDICT_KEY
    assert "against +0.20 for (b)" in claims.VERDICT_KEY
    # A note rides beside the verdict word; the equal-budget reading is named.
    noted = [dataclasses.replace(results[2], note="no runs of bc", metric=AT_RAILS_BUDGET)]
    assert claims.verdict_matrix(noted).rows == (
        ("(f) beats BC", "success at rail's budget (equal env steps)",
         "not supported (no runs of bc)"),)
    settles = [dataclasses.replace(results[2], key="g", claim="converges")]
    assert claims.verdict_matrix(settles).rows == (
        ("(g) converges", "plateau of success", "not supported"),)


def test_the_matrix_notes_a_missing_control_a_pooled_verdict_on_one_task_and_failing_levels():
    pick_rail = cell("rail", "expert", [0.9] * 3, task="PickAndPlace")
    both = cells_of(cell("rail", "expert", [0.9] * 3), cell("gail", "expert", [0.4] * 3),
                    cell("rail", "poor", [0.9] * 3), cell("gail", "poor", [0.4] * 3),
                    pick_rail)
    pooled = claims._comparison_claim("e", "beats GAIL", ["gail"], both, seed=0, reps=REPS)
    assert (pooled.verdict, pooled.judged_tasks, pooled.note) == (Verdict(S), ("Push",), "")
    scoped = claims._scoped(pooled, "Push + PickAndPlace", 2)  # gail ran on Push alone
    assert (scoped.tasks, scoped.note) == ("Push + PickAndPlace", "Push only")
    assert claims._scoped(pooled, "Push", 1).note == ""
    pick = claims._comparison_claim("e", "beats GAIL", ["gail"], cells_of(pick_rail), seed=0,
                                    reps=REPS)
    assert (pick.verdict, pick.note) == (Verdict(I, "no runs of gail"), "no runs of gail")
    assert claims._scoped(pick, "Push + PickAndPlace", 2).note == "no runs of gail"
    # Through evaluate_claims: bc on both tasks, gail on Push only.
    low = [0.0] * 20
    rows = [run_rows(seed, FLAT, task=task, level=level) + run_rows(
                seed, low, task=task, level=level, method="bc")
            for seed in range(3) for task in ("Push", "PickAndPlace")
            for level in ("expert", "poor")]
    rows += [run_rows(seed, low, level=level, method="gail") for seed in range(3)
             for level in ("expert", "poor")]
    notes = {(c.key, c.tasks): c.note for c in evaluate(*rows) if c.metric == claims.FINAL}
    assert notes[("e", "Push + PickAndPlace")] == "Push only"
    assert notes[("e", "Push")] == "" and notes[("e", "PickAndPlace")] == "no runs of gail"
    assert notes[("f", "Push + PickAndPlace")] == notes[("f", "PickAndPlace")] == ""
    # (b): not supported at one level of three; the note names it
    margin = cells_of(cell("rail", "good", [0.80] * 3, demo=0.75),
                      cell("rail", "medium", [0.90] * 3, demo=0.50),
                      cell("rail", "poor", [0.90] * 3, demo=0.25))
    result = claims.margin_claim(margin, seed=0, reps=REPS)
    assert result.verdict == Verdict(N)
    assert result.note == "fails at Push/good; supported at 2 of 3 levels"
    assert claims.margin_claim(cells_of(cell("rail", "poor", [0.9] * 3, demo=0.25)), seed=0,
                               reps=REPS).note == ""


# --- several cells, controls and runs: orders, separators, and one few-seed cell -------------


def test_every_control_is_reported_after_one_without_runs_or_a_single_budget():
    cells = cells_of(cell("rail", "expert", [0.9] * 3), cell("rail-fixed-w", "expert", [0.4] * 3))
    result = claims._comparison_claim("c", "VR helps", ["rail-no-vr", "rail-fixed-w"], cells,
                                      seed=0, reps=REPS)
    assert result.evidence == (
        "rail-no-vr: no runs; rail-fixed-w, cells Push/expert (3 v 3 seeds): IQM rail - "
        "rail-fixed-w = +0.50 [+0.50, +0.50]; P(rail > rail-fixed-w) = 1.00 [1.00, 1.00]")
    assert result.verdict == Verdict(I, "no runs of rail-no-vr")
    # gail beside rail cells of two budgets has no single one; gail-her beside one has
    her = dataclasses.replace(gail_cell(), method="gail-her")
    cells = cells_of(speed_cell("rail", 20_000),
                     speed_cell("rail", 20_000, level="expert", budget=50_000),
                     gail_cell(), gail_cell("expert"), her)
    result = claims._comparison_claim("e", "beats GAIL", ["gail", "gail-her"], cells, seed=0,
                                      reps=REPS, metric=AT_RAILS_BUDGET)
    assert result.evidence.startswith(
        "gail: no single rail budget; gail-her, cells Push/poor (3 v 3 seeds): IQM rail - "
        "gail-her (X's success_at_100k) = +0.60 [+0.60, +0.60]")
    assert result.verdict == Verdict(I, "no single rail budget on the cells of rail and gail")


def test_the_reached_counts_are_out_of_each_sides_own_seeds():
    cells = cells_of(speed_cell("rail", 20_000),
                     speed_cell("rail-no-hc", 200_000, seeds=4))
    result = claims._comparison_claim("d", "HC helps", ["rail-no-hc"], cells, seed=0,
                                      reps=REPS, metric="steps_to_0.8")
    assert "; reached 0.8: rail 3/3, rail-no-hc 0/4 seeds (the others" in result.evidence


def test_one_few_seed_cell_among_several_leaves_a_verdict_inconclusive():
    expert = cell("rail", "expert", [0.9] * 3)
    robust = cells_of(expert, cell("rail", "poor", [0.9] * 2), cell("rail", "good", [0.9] * 3))
    result = claims.robustness_claim(robust, seed=0, reps=REPS)
    assert result.verdict == Verdict(I, "fewer than 3 seeds per cell")
    assert result.evidence == (
        "Push/poor - Push/expert (2 v 3 seeds): IQM difference +0.00 [+0.00, +0.00]; "
        "Push/good - Push/expert (3 v 3 seeds): IQM difference +0.00 [+0.00, +0.00]")
    margin = cells_of(cell("rail", "poor", [0.9] * 2, demo=0.25),
                      cell("rail", "good", [0.9] * 3, demo=0.25))
    assert claims.margin_claim(margin, seed=0, reps=REPS).verdict == Verdict(
        I, "fewer than 3 seeds per cell")
    result = convergence(*(run_rows(seed, FLAT) for seed in range(2)),
                         *(run_rows(seed, FLAT, level="poor") for seed in range(3)))
    assert result.verdict == Verdict(I, "fewer than 3 seeds per cell")


def test_convergence_over_several_cells_lists_each_and_skips_the_short_and_the_others():
    result = convergence(*(run_rows(seed, FLAT) for seed in range(3)),
                         *(run_rows(seed, FLAT, level="poor") for seed in range(3)),
                         *(run_rows(seed, window_curve(0.0, 0.9), level="poor", method="gail")
                           for seed in range(3)))
    assert result.evidence == (
        "cells Push/expert (3 seeds), Push/poor (3 seeds): change of success over the last 5 "
        "evaluations +0.00 [+0.00, +0.00]; steps_to_0.8 (mean of min(T, budget)): Push/expert "
        "5k (3/3 reached), Push/poor 5k (3/3 reached); diagnostics finite throughout")
    # a short rail cell first, then a long one: the long one is still judged
    short_first = convergence(*(run_rows(seed, [0.5] * 9) for seed in range(3)),
                              *(run_rows(seed, FLAT, level="poor") for seed in range(3)))
    assert short_first.evidence.startswith("cells Push/poor (3 seeds): change")
    assert short_first.verdict == Verdict(S)
    # another method's cell first (Push/gail), then rail's (PickAndPlace/rail)
    other_first = convergence(*(run_rows(seed, FLAT, method="gail") for seed in range(3)),
                              *(run_rows(seed, FLAT, task="PickAndPlace") for seed in range(3)))
    assert other_first.evidence.startswith("cells PickAndPlace/expert (3 seeds): change")


def test_the_windows_are_the_last_five_and_the_five_before():
    # 15 evaluations: 0 x5, 0.5 x5, 0.6 x5: 0.6 - 0.5 = +0.10 (the last ten: 0.55 - 0.5)
    result = convergence(*(run_rows(seed, [0.0] * 5 + window_curve(0.5, 0.6))
                           for seed in range(3)))
    assert "last 5 evaluations +0.10 [+0.10, +0.10]" in result.evidence


def raw_frame(*runs: list[dict]) -> pd.DataFrame:
    return pd.DataFrame([row for rows in runs for row in rows])


def test_diverged_runs_are_named_in_run_order_and_all_listed():
    critic = [0.5] * 19 + [math.inf]
    # seed 1's rows first in the table: the evidence still lists seed 0 first
    frame = raw_frame(run_rows(1, FLAT, critic_loss=critic), run_rows(0, FLAT, critic_loss=critic))
    result = claims.convergence_claim(frame, {}, seed=0, reps=REPS)
    assert result.evidence.endswith("non-finite: diag_critic_loss of Push/expert seed 0, "
                                    "diag_critic_loss of Push/expert seed 1")


def test_a_run_without_a_run_id_is_still_checked():
    rows = run_rows(0, FLAT, critic_loss=[0.5] * 19 + [math.inf])
    for row in rows:
        row["run_id"] = None
    result = claims.convergence_claim(raw_frame(rows), {}, seed=0, reps=REPS)
    assert result.verdict == Verdict(N)
    assert "non-finite: diag_critic_loss of Push/expert seed 0" in result.evidence


def test_two_runs_of_one_seed_are_told_apart_by_their_run_ids():
    # one run records its critic from the start, a rerun of the seed from its 6th evaluation:
    # each finite from its first record, but interleaved by env step they would alternate
    first = run_rows(0, FLAT, critic_loss=[0.5] * 20)
    rerun = run_rows(0, FLAT, critic_loss=[math.nan] * 5 + [0.5] * 15)
    for row in rerun:
        row["run_id"] = "rerun"
    result = claims.convergence_claim(raw_frame(first, rerun), {}, seed=0, reps=REPS)
    assert "diagnostics finite throughout" in result.evidence


def test_a_repeated_step_keeps_its_record_order():
    # a run resumed at its first evaluation records step 0 twice: before any update (critic
    # missing), then after; in record order the critic is finite from its first record on.
    # (numpy's default sort reorders equal steps in a table of this size.)
    runs = []
    for seed in range(3):
        rows = run_rows(seed, [0.0] * 11, critic_loss=[math.nan] + [0.5] * 10)
        for i, row in enumerate(rows):
            row["env_steps"] = max(i - 1, 0) * 1000
        runs.append(rows)
    result = claims.convergence_claim(raw_frame(*runs), {}, seed=0, reps=REPS)
    assert "diagnostics finite throughout" in result.evidence


def test_diagnostics_held_as_objects_are_read_as_floats():
    # a column pandas keeps as objects (None for a missing record, e.g. an all-None bound)
    frame = raw_frame(*(run_rows(seed, FLAT) for seed in range(3)))
    frame["diag_q_mean"] = pd.Series([None] + [1.0] * (len(frame) - 1), dtype=object)
    frame["diag_q_upper_bound"] = pd.Series([None] * len(frame), dtype=object)
    frame["diag_critic_loss"] = pd.Series([None] + [0.5] * (len(frame) - 1), dtype=object)
    result = claims.convergence_claim(frame, {}, seed=0, reps=REPS)
    assert result.evidence.endswith("diagnostics finite throughout")


def test_an_infinite_q_is_divergence_once_not_also_beyond_its_bound():
    q = [1.0] * 19 + [math.inf]
    frame = raw_frame(run_rows(0, FLAT, q_mean=q, q_upper_bound=[10.0] * 20))
    result = claims.convergence_claim(frame, {}, seed=0, reps=REPS)
    assert result.evidence.endswith("non-finite: diag_q_mean of Push/expert seed 0")
    assert "Q beyond" not in result.evidence


def test_each_task_is_judged_on_its_own_results():
    judged = evaluate(*(run_rows(seed, FLAT, task="PickAndPlace") for seed in range(3)),
                      *(run_rows(seed, window_curve(0.2, 0.9)) for seed in range(3)))
    pooled, push, pick = judged[-3:]  # (g)
    assert (pooled.tasks, push.tasks, pick.tasks) == ("Push + PickAndPlace", "Push",
                                                      "PickAndPlace")
    assert push.evidence.startswith("cells Push/expert (3 seeds): change of success over the "
                                    "last 5 evaluations +0.70 [+0.70, +0.70]")
    assert push.verdict == Verdict(N)
    assert pick.evidence.startswith("cells PickAndPlace/expert (3 seeds): change of success "
                                    "over the last 5 evaluations +0.00 [+0.00, +0.00]")
    assert pick.verdict == Verdict(S)


def test_the_claims_are_judged_on_the_seed_given():
    # ten noisy seeds a cell and few resamples: another stream prints other intervals (of
    # seeds 1-100, none prints (a)'s or (b)'s evidence of seed 0, and two (g)'s)
    def curve(d: float) -> list[float]:
        return [0.0] * 5 + window_curve(0.4, 0.4 + d)

    expert = [0.53, -0.23, 0.31, -0.02, 0.15, 0.44, -0.35, 0.08, 0.26, -0.12]
    poor = [0.21, -0.38, 0.47, 0.02, -0.16, 0.33, -0.27, 0.12, 0.58, -0.05]
    frame = pd.DataFrame([row for seed, d in enumerate(expert) for row in run_rows(seed, curve(d))]
                         + [row for seed, d in enumerate(poor)
                            for row in run_rows(seed, curve(d), level="poor")])
    frame.loc[frame["demo_level"] == "poor", "demo_success_rate"] = 0.25
    frame["demo_level"] = frame["demo_level"].astype("string")
    inputs = prepare(frame, source="a synthetic table")
    judged = {(c.key, c.metric): c for c in claims.evaluate_claims(
        inputs.results, inputs.cells, seed=0, reps=STREAM_REPS)}
    for key, direct in (
            ("a", claims.robustness_claim(inputs.cells, seed=0, reps=STREAM_REPS)),
            ("b", claims.margin_claim(inputs.cells, seed=0, reps=STREAM_REPS)),
            ("g", claims.convergence_claim(inputs.results, inputs.cells, seed=0,
                                           reps=STREAM_REPS))):
        assert judged[(key, "final_success")] == dataclasses.replace(direct, tasks="Push")
    other = claims.robustness_claim(inputs.cells, seed=1, reps=STREAM_REPS)
    assert other.evidence != judged[("a", "final_success")].evidence  # the seed shows


def test_a_curve_a_metric_cannot_read_is_named_by_its_cell_and_seed() -> None:
    # seed 1 stops at 5k of its 10k budget (a run recorded done without its final
    # evaluation): auc cannot close the area, and the error says which run it was
    curves = [make_curve([0, 5, 10], [0.0, 0.5, 1.0], 10), make_curve([0, 5], [0.0, 0.5], 10)]
    broken = cell("rail", "poor", [1.0, 0.5], curves=curves)
    assert broken.values("final_success").tolist() == [1.0, 0.5]
    with pytest.raises(ValueError, match=r"^cell Push/rail/poor seed 1: auc: curve: last "
                                         r"evaluation at 5 env steps, before its budget 10"):
        broken.values("auc")
