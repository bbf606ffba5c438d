"""The printed ends of every kind of interval the report tables show, against the exact
stratified bootstrap: on tiny cells (2 or 3 seeds) every resample can be enumerated, each
with its probability, and the percentile interval's ends are the exact distribution's
2.5% and 97.5% quantiles. The cases are chosen so that each quantile lies well inside one
atom of that distribution (:func:`exact_ends` checks it), so the Monte-Carlo bootstrap of
the tables prints exactly those ends. Pooling the strata, or resampling a side's strata
together, changes them."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from benchmark.report import claims, crosscheck, power
from benchmark.report.cells import Cell, summarize
from benchmark.report.leaderboard import Protocol, leaderboard_entries, leaderboard_table
from benchmark.report.tables import ablation_table, final_success_tables

REPS = 20_000
"""Resamples of the tables' bootstraps: the empirical CDF at a quantile is then within
about 0.1% of the exact one, ten times less than :data:`MARGIN`."""
MARGIN = 0.01
"""How far inside its atom each exact quantile must lie (in probability)."""
Strata = Sequence[Sequence[float]]


def _resamples(strata: Strata) -> list[list[tuple[float, ...]]]:
    """Every resample of each stratum (its runs drawn with replacement, in order): n^n."""
    return [list(itertools.product(stratum, repeat=len(stratum))) for stratum in strata]


def exact_ends(sides: Sequence[Strata], statistic: Callable[..., float],
               confidence: float = 0.95) -> tuple[float, float]:
    """The exact percentile interval of ``statistic(*resampled sides)``: every side's every
    stratum resampled independently, all combinations equally likely. Asserts that each
    end's quantile lies at least :data:`MARGIN` inside its atom."""
    per_stratum = [options for side in sides for options in _resamples(side)]
    counts = [len(side) for side in sides]
    values = []
    for combination in itertools.product(*per_stratum):
        resampled, start = [], 0
        for count in counts:
            resampled.append(combination[start:start + count])
            start += count
        values.append(round(statistic(*resampled), 12))
    atoms, frequency = np.unique(values, return_counts=True)
    cumulative = np.cumsum(frequency) / len(values)
    ends = []
    for tail in ((1 - confidence) / 2, (1 + confidence) / 2):
        at = int(np.searchsorted(cumulative, tail))
        below = cumulative[at - 1] if at > 0 else 0.0
        assert below <= tail - MARGIN and cumulative[at] >= tail + MARGIN, \
            f"the {tail:.1%} quantile lies near the edge of its atom: pick other scores"
        ends.append(float(atoms[at]))
    return ends[0], ends[1]


def _iqm(*strata: Sequence[float]) -> float:
    """The 25% trimmed mean of all scores pooled (rliable's IQM), by hand."""
    pooled = sorted(itertools.chain(*strata))
    cut = len(pooled) // 4
    kept = pooled[cut:len(pooled) - cut]
    return sum(kept) / len(kept)


def _mean(*strata: Sequence[float]) -> float:
    """The mean over strata of each stratum's mean."""
    return sum(sum(s) / len(s) for s in strata) / len(strata)


def _improvement(x: Strata, y: Strata) -> float:
    """P(X > Y) + P(X = Y) / 2 over run pairs of each stratum, averaged over strata."""
    per_stratum = [np.mean([(a > b) + 0.5 * (a == b) for a in xs for b in ys])
                   for xs, ys in zip(x, y, strict=True)]
    return float(np.mean(per_stratum))


def _text(point: float, ends: tuple[float, float], signed: bool = False) -> str:
    form = "{:+.2f}" if signed else "{:.2f}"
    return f"{form.format(point)} [{form.format(ends[0])}, {form.format(ends[1])}]"


def _cell(task: str, method: str, level: str, finals: Sequence[float]) -> Cell:
    return Cell(task, method, level, tuple(range(len(finals))), np.asarray(finals, float),
                None, 1000)


def _cells(*cells: Cell) -> dict:
    return {cell.key: cell for cell in cells}


def test_the_leaderboard_prints_the_exact_interval_stratified_by_cell() -> None:
    """IQM over 2 cells x 2 seeds. Each cell's resample is (lo, lo), (lo, hi) twice or
    (hi, hi); of the 16 equally likely pairs, IQM (the middle two of the four) is .3 in 3,
    .4 in 2, .5 in 5, .6 in 3 and .8 in 3: the interval is [.3, .8] (both atoms hold 3/16
    > 2.5%). Pooled, four draws from {.2, .4, .6, 1} would give [.2, 1.0]."""
    push, pick = [0.2, 0.6], [0.4, 1.0]
    assert exact_ends([[push, pick]], lambda side: _iqm(*side)) == (0.3, 0.8)
    cells = _cells(_cell("Push", "ddpg-her", "none", push),
                   _cell("PickAndPlace", "ddpg-her", "none", pick))
    protocol = Protocol(primary="final_success", metrics=("final_success",), min_seeds=2)
    entries = leaderboard_entries(cells, seed=0, reps=REPS, protocol=protocol)
    (row,) = leaderboard_table(entries, protocol=protocol).rows
    assert row[1] == "ddpg-her"
    assert row[2] == "0.50 [0.30, 0.80]"  # IQM of .2, .4, .6, 1: (.4 + .6) / 2


def test_the_final_success_tables_print_each_cells_exact_interval() -> None:
    """One cell of 3 seeds: 27 equally likely resamples; the lowest mean (all .2) and the
    highest (all .7) each hold 1/27 = 3.7% > 2.5%, so mean and IQM (3 scores: no trimming)
    both print [.2, .7] around (.2 + .6 + .7) / 3 = .5."""
    finals = [0.2, 0.6, 0.7]
    assert exact_ends([[finals]], lambda side: _mean(*side)) == (0.2, 0.7)
    assert exact_ends([[finals]], lambda side: _iqm(*side)) == (0.2, 0.7)
    cell = _cell("Push", "ddpg-her", "none", finals)
    summary = {cell.key: summarize(cell, seed=0, reps=REPS)}
    matrix, long = final_success_tables("Push", [cell.key], summary, {})
    assert matrix.rows[0][1].startswith("0.50 [0.20, 0.70]")
    assert long.rows[0][4:6] == ("0.50 [0.20, 0.70]", "0.50 [0.20, 0.70]")


def test_the_ablation_table_prints_the_exact_difference_and_improvement_intervals() -> None:
    """rail against rail-no-vr on Push, 2 levels x 2 seeds each side: the `all levels` row's
    IQM difference and P(rail better), each side resampled within its levels,
    independently (16 x 16 combinations)."""
    rail = [[0.5, 0.9], [0.3, 0.7]]      # expert, poor
    control = [[0.2, 0.4], [0.0, 0.6]]
    difference = exact_ends([rail, control], lambda x, y: _iqm(*x) - _iqm(*y))
    improvement = exact_ends([rail, control], _improvement)
    cells = _cells(*(_cell("Push", method, level, finals)
                     for method, strata in (("rail", rail), ("rail-no-vr", control))
                     for level, finals in zip(("expert", "poor"), strata, strict=True)))
    summary = {key: summarize(cell, seed=0, reps=REPS) for key, cell in cells.items()}
    table = ablation_table("Push", cells, summary, seed=0, reps=REPS,
                           metrics=("final_success",))
    (row,) = [r for r in table.rows if r[0] == "rail-no-vr" and r[3] == "all levels"]
    assert row[7] == _text(_iqm(*rail) - _iqm(*control), difference, signed=True)
    assert row[8] == _text(_improvement(rail, control), improvement)


def test_the_claims_table_prints_the_exact_robustness_interval() -> None:
    """(a): rail at poor minus rail at expert, 3 seeds each, each side resampled on its own
    (27 x 27 combinations); the IQM of 3 is their mean."""
    expert, poor = [0.3, 0.5, 0.6], [0.1, 0.3, 0.4]
    ends = exact_ends([[poor], [expert]], lambda x, y: _iqm(*x) - _iqm(*y))
    cells = _cells(_cell("Push", "rail", "expert", expert), _cell("Push", "rail", "poor", poor))
    result = claims.robustness_claim(cells, seed=0, reps=REPS)
    (row,) = claims.claims_table([result]).rows
    # (.1 + .3 + .4) / 3 - (.3 + .5 + .6) / 3 = -.2; exactly [-.4, 0]
    assert ends == (-0.4, 0.0)
    expected = f"IQM difference {_text(-0.2, ends, signed=True)}"
    assert row[0].startswith("(a)") and expected in row[4]


def test_the_power_plan_prints_the_exact_interval_of_an_undecided_comparison() -> None:
    """The same (a) comparison, undecided at 3 seeds (its interval holds -0.10): the plan
    prints the interval the claims table does."""
    expert, poor = [0.3, 0.5, 0.6], [0.1, 0.3, 0.4]
    ends = exact_ends([[poor], [expert]], lambda x, y: _iqm(*x) - _iqm(*y))
    assert ends[0] < -0.1 < ends[1]
    cells = _cells(_cell("Push", "rail", "expert", expert), _cell("Push", "rail", "poor", poor))
    plans = power._undecided_robustness(cells, "final_success", "robust", seed=0, reps=REPS)
    (row,) = power.plan_table(power.make_plan(plans, {})).rows
    assert row[3] == _text(-0.2, ends, signed=True) == "-0.20 [-0.40, +0.00]"


def _curve_rows(study: str, task: str, level: str, finals: Sequence[float]) -> list[dict]:
    """rail runs, one per final success, seeds 0...: success 0 at env step 0, then the final
    one at 5 and at the budget, 10."""
    return [{"study": study, "task": task, "method": "rail", "demo_level": level,
             "seed": seed, "env_steps": step, "success_rate": value, "run_state": "done",
             "budget_env_steps": 10, "run_id": f"{task}-{level}-{seed}"}
            for seed, final in enumerate(finals) for step, value in ((0, 0.0), (5, final),
                                                                     (10, final))]


def test_the_crosscheck_table_prints_each_sides_and_the_differences_exact_interval() -> None:
    """Push/rail/poor against FetchPush/rail/poor, 2 seeds a side: each side's final success
    IQM [.2, .6] and [.4, 1.0] (its lowest and highest resample each hold 1/4), their
    difference [.2 - 1.0, .6 - .4] (each corner 1/16 > 2.5%)."""
    ours_finals, fetch_finals = [0.2, 0.6], [0.4, 1.0]
    assert exact_ends([[ours_finals]], lambda side: _iqm(*side)) == (0.2, 0.6)
    assert exact_ends([[fetch_finals]], lambda side: _iqm(*side)) == (0.4, 1.0)
    difference = exact_ends([[ours_finals], [fetch_finals]],
                            lambda x, y: _iqm(*x) - _iqm(*y))
    assert difference == (-0.8, 0.2)
    ours = pd.DataFrame(_curve_rows("reduced", "Push", "poor", ours_finals))
    fetch = pd.DataFrame(_curve_rows("fetch-crosscheck", "FetchPush-v4", "poor",
                                     fetch_finals))
    table = crosscheck.crosscheck_table(ours, fetch, seed=0, reps=REPS)
    (row,) = [r for r in table.rows if r[1] == "rail" and r[2] == "poor"
              and r[0].startswith("Push")]
    assert row[3:6] == ("0.40 [0.20, 0.60] (2)", "0.70 [0.40, 1.00] (2)",
                        "-0.30 [-0.80, +0.20]")
