"""The printed ends of every kind of interval the report tables show, against the exact
stratified bootstrap: on tiny cells (2 to 4 seeds) every resample can be enumerated, each
with its probability, and the percentile interval's ends are the exact distribution's
2.5% and 97.5% quantiles. The cases are chosen so that each quantile lies well inside one
atom of that distribution (:func:`exact_ends` checks it), so the Monte-Carlo bootstrap of
the tables prints exactly those ends. Pooling the strata, or resampling a side's strata
together, changes them.

The tables: the leaderboard; the final-success tables, and ``results.md`` (the study
summary beside ``results.parquet``) written end to end from a Parquet file; the ablation
table and its one-part and summary tables; the claims (a); the power plan; the
cross-check; the reference-v-tuned cells and tuning-objective tables; and the
rerun-v-record page of ``railbench compare``."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from benchmark.report import claims, crosscheck, power, rerun, tuned
from benchmark.report.cells import Cell, summarize
from benchmark.report.leaderboard import Protocol, leaderboard_entries, leaderboard_table
from benchmark.report.paper import write_study_summary
from benchmark.report.tables import (
    ablation_summary_table,
    ablation_table,
    final_success_tables,
    one_part_table,
)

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


def test_the_one_part_and_ablation_summary_tables_print_the_same_exact_intervals() -> None:
    """The ablation test's scores again: rail-fixed-w (with the task reward) against
    rail-no-vr (without) in the one-part table's `all levels` row, and rail against
    rail-no-vr in the ablation summary, each side resampled within its levels."""
    with_part = [[0.5, 0.9], [0.3, 0.7]]   # expert, poor
    without = [[0.2, 0.4], [0.0, 0.6]]
    difference = exact_ends([with_part, without], lambda x, y: _iqm(*x) - _iqm(*y))
    improvement = exact_ends([with_part, without], _improvement)
    cells = _cells(*(_cell("Push", method, level, finals)
                     for method, strata in (("rail", with_part), ("rail-fixed-w", with_part),
                                            ("rail-no-vr", without))
                     for level, finals in zip(("expert", "poor"), strata, strict=True)))
    summary = {key: summarize(cell, seed=0, reps=REPS) for key, cell in cells.items()}
    one_part = one_part_table("Push", cells, summary, seed=0, reps=REPS,
                              metrics=("final_success",))
    (row,) = [r for r in one_part.rows if r[0] == "task reward" and r[4] == "all levels"]
    assert row[1:3] == ("rail-fixed-w", "rail-no-vr")
    assert row[8] == _text(_iqm(*with_part) - _iqm(*without), difference, signed=True)
    assert row[9] == _text(_improvement(with_part, without), improvement)
    table = ablation_summary_table(cells, ["Push"], seed=0, reps=REPS,
                                   metrics=("final_success",))
    (row,) = [r for r in table.rows if r[0] == "rail-no-vr"]
    assert row[2] == _text(_iqm(*with_part) - _iqm(*without), difference, signed=True)
    assert row[2] == "+0.30 [-0.10, +0.70]"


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


def _auc_of(finals: Sequence[float]) -> list[float]:
    """auc of :func:`_curve_rows`' runs: 0 at step 0, the final at 5 and at the budget 10,
    so the trapezoid's area over the budget is 0.75 x final."""
    return [0.75 * final for final in finals]


def test_the_tuned_cells_table_prints_each_sides_and_the_differences_exact_interval() -> None:
    """One cell, reference 2 seeds, tuned 3: each side's IQM (of 2 or 3 scores: their
    mean) runs from its lowest to its highest score (1/4 and 1/27 each), the difference is
    tuned - reference (4 x 27 combinations), on final success and on auc (0.75 x final)."""
    reference_finals, tuned_finals = [0.0, 0.4], [0.4, 0.4, 0.8]
    key = ("Push", "rail", "poor")
    reference = tuned.cells_of(pd.DataFrame(_curve_rows("reduced", *key[::2],
                                                       reference_finals)))
    compared = tuned.cells_of(pd.DataFrame(_curve_rows("tuned", *key[::2], tuned_finals)))
    row = tuned.cell_row(key, reference, compared, seed=0, reps=REPS)
    assert row[:3] == ("rail", "Push", "poor")
    texts = []
    for ref, new in ((reference_finals, tuned_finals),
                     (_auc_of(reference_finals), _auc_of(tuned_finals))):
        difference = exact_ends([[new], [ref]], lambda x, y: _iqm(*x) - _iqm(*y))
        texts += [f"{_text(_iqm(ref), exact_ends([[ref]], lambda s: _iqm(*s)))} (2)",
                  f"{_text(_iqm(new), exact_ends([[new]], lambda s: _iqm(*s)))} (3)",
                  _text(_iqm(new) - _iqm(ref), difference, signed=True)]
    assert tuple(texts) == row[3:]
    # by hand: .53 - .20; low .4 - .4 (tuned all .4: 8/27, times 1/4); the corner .8 - 0
    # holds 1/108 < 2.5%, so the high end is the next atom, (.8 + .8 + .4) / 3 - 0
    assert row[3:6] == ("0.20 [0.00, 0.40] (2)", "0.53 [0.40, 0.80] (3)",
                        "+0.33 [+0.00, +0.67]")


def test_the_tuning_objective_table_prints_the_exact_interval_stratified_by_level() -> None:
    """rail's objective on the evaluation seeds: ``auc_to_1k`` (the 10-step runs whole: their
    auc) at expert and poor, 2 seeds each, the mean over levels of each level's mean; each
    side resampled within its levels, the difference tuned - reference (16 x 16
    combinations). One level of each side holds one value twice, so pooling the levels
    would move every interval."""
    reference_levels = {"expert": [0.0, 0.8], "poor": [0.4, 0.4]}
    tuned_levels = {"expert": [0.8, 0.8], "poor": [0.0, 0.8]}
    objective = tuned.TuningObjective("rail", 1000, ("expert", "poor"), 0.25, "complete",
                                      0.5, 7)

    def cells_of(study: str, levels: dict[str, list[float]]) -> dict:
        rows = [row for level, finals in levels.items()
                for row in _curve_rows(study, "Push", level, finals)]
        return tuned.cells_of(pd.DataFrame(rows))

    table = tuned.objective_table({"rail": objective}, cells_of("reduced", reference_levels),
                                  cells_of("tuned", tuned_levels), seed=0, reps=REPS)
    ref = [_auc_of(finals) for finals in reference_levels.values()]
    new = [_auc_of(finals) for finals in tuned_levels.values()]
    (row,) = table.rows
    assert row[:5] == ("rail", "1k", "0.250", "0.500 (trial 7)", "+0.250")
    assert row[5] == f"{_text(_mean(*ref), exact_ends([ref], lambda s: _mean(*s)))} (4)"
    assert row[6] == f"{_text(_mean(*new), exact_ends([new], lambda s: _mean(*s)))} (4)"
    difference = exact_ends([new, ref], lambda x, y: _mean(*x) - _mean(*y))
    assert row[7] == _text(_mean(*new) - _mean(*ref), difference, signed=True)
    # by hand: (.3 + .3) / 2 = .30 [.15, .45]; (.6 + .3) / 2 = .45 [.30, .60]
    assert row[5:] == ("0.30 [0.15, 0.45] (4)", "0.45 [0.30, 0.60] (4)",
                       "+0.15 [-0.15, +0.45]")


def test_the_rerun_page_prints_each_sides_and_the_differences_exact_interval() -> None:
    """``railbench compare``: a rerun of 3 seeds beside a record of 2, on final success and
    auc; each side's IQM from its lowest to its highest score, rerun - record over the
    27 x 4 combinations (its 2.5% quantile inside an atom past the corners' 1/108)."""
    rerun_finals, record_finals = [0.2, 0.6, 0.8], [0.4, 0.8]
    study = {name: rerun.StudyRuns(Path(name), pd.DataFrame(_curve_rows(
        "reduced", "Push", "poor", finals)), 0, "reduced")
        for name, finals in (("rerun", rerun_finals), ("record", record_finals))}
    comparisons = rerun.compare_studies(study["rerun"], study["record"], seed=0, reps=REPS)
    text = rerun.render(comparisons, study["rerun"], study["record"], reps=REPS,
                        command=["railbench", "compare"])
    for mine, theirs in ((rerun_finals, record_finals),
                         (_auc_of(rerun_finals), _auc_of(record_finals))):
        difference = exact_ends([[mine], [theirs]], lambda x, y: _iqm(*x) - _iqm(*y))
        line = (f"| Push | rail | poor | 0,1,2; 0,1 | "
                f"{_text(_iqm(mine), exact_ends([[mine]], lambda s: _iqm(*s)))} | "
                f"{_text(_iqm(theirs), exact_ends([[theirs]], lambda s: _iqm(*s)))} | "
                f"{_text(_iqm(mine) - _iqm(theirs), difference, signed=True)} | consistent |")
        assert line in text.splitlines()
    # by hand, final success: .53 - .60; the extremes .2 - .8 and .8 - .4 lie outside
    assert ("| Push | rail | poor | 0,1,2; 0,1 | 0.53 [0.20, 0.80] | 0.60 [0.40, 0.80] | "
            "-0.07 [-0.47, +0.33] | consistent |") in text


def test_the_study_summary_prints_each_cells_exact_interval(tmp_path) -> None:
    """``results.md`` beside ``results.parquet``, from the file: rail at poor (4 seeds:
    IQM the middle two; at least 3 of 4 draws equal to the lowest score holds
    13/256 = 5.1%, so its interval runs from the lowest to the highest) and at expert
    (3 seeds: mean and IQM from the lowest to the highest), on final success and auc. The
    mean of 4 seeds is not checked: its 2.5% quantile falls near an atom's edge."""
    poor, expert = [0.0, 0.1, 0.3, 0.8], [0.2, 0.6, 0.8]
    results = tmp_path / "results.parquet"
    pd.DataFrame(_curve_rows("reduced", "Push", "poor", poor)
                 + _curve_rows("reduced", "Push", "expert", expert)).to_parquet(results,
                                                                                index=False)
    lines = write_study_summary(results, reps=REPS).read_text().splitlines()

    def iqm_text(scores: Sequence[float]) -> str:
        return _text(_iqm(scores), exact_ends([[scores]], lambda s: _iqm(*s)))

    def row_under(title: str, level: int = 0) -> list[str]:
        """The cells of the ``level``-th rail row of the table under ``title``."""
        start = lines.index(f"### Push: {title}")
        rows = [line for line in lines[start:] if line.startswith("| rail | ")]
        return rows[level].strip(" |").split(" | ")[1:]

    final_matrix = row_under("final success, IQM [95% CI] (seeds), method x demonstrations")
    assert final_matrix == [f"{iqm_text(expert)} (3)", f"{iqm_text(poor)} (4)"]
    assert final_matrix == ["0.53 [0.20, 0.80] (3)", "0.20 [0.00, 0.80] (4)"]
    auc_matrix = row_under("auc (higher is better), IQM [95% CI], method x demonstrations")
    assert auc_matrix == [f"{iqm_text(_auc_of(expert))} (3)",
                          f"{iqm_text(_auc_of(poor))} (4)"]
    by_level = {cells[0]: cells[3:5] for cells in (
        row_under("final success per method and demonstrations", level) for level in (0, 1))}
    mean_expert = _text(_mean(expert), exact_ends([[expert]], lambda s: _mean(*s)))
    assert by_level["expert"] == [mean_expert, iqm_text(expert)]
    assert by_level["poor"][1] == iqm_text(poor)
