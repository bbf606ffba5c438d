"""The leaderboard as printed (benchmark.report.leaderboard): the whole Markdown of a tiny
hand-made board, its protocol read off the table, the ranking of a lower-is-better primary
metric, and the bootstrap's key (which names each interval's draws).

Every cell of the printed board holds runs with one curve per cell, so each resample of a
cell is the cell itself and every interval is [IQM, IQM]: the numbers below are IQMs (25%
trimmed means of the runs pooled over the entry's cells), worked out by hand."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from benchmark.report.cells import Cell
from benchmark.report.leaderboard import (
    MIN_SEEDS,
    PROTOCOL,
    Protocol,
    leaderboard_entries,
    leaderboard_tables,
    protocol_of,
)
from benchmark.report.metrics import make_curve
from benchmark.report.stats import Interval, interval_estimate, keyed_generator
from benchmark.report.tables import METRIC_NOTE, to_markdown

REPS = 16
"""Resamples: the board's intervals are degenerate, so any number prints the same."""
K = 1000


def _cell(task: str, method: str, level: str, steps: Sequence[int], success: Sequence[float],
          budget: int, seeds: int = 2) -> Cell:
    """``seeds`` runs of one curve (success at ``steps``) and ``budget``; final success is
    the curve's last point."""
    curve = make_curve(steps, success, budget)
    return Cell(task, method, level, tuple(range(seeds)), np.full(seeds, success[-1]), None,
                budget, curves=(curve,) * seeds)


def _at_100k(task: str, method: str, level: str, at_50k: float, at_100k: float,
             seeds: int = 2) -> Cell:
    """Evaluated at 0 (success 0), 50k and 100k, the budget: auc = (at_50k / 2 + (at_50k +
    at_100k) / 2) / 2."""
    return _cell(task, method, level, (0, 50 * K, 100 * K), (0.0, at_50k, at_100k), 100 * K,
                 seeds)


def _board_cells() -> dict:
    """PickAndPlace's cells first (the tasks out of their sort order). Per cell: auc,
    final success, success at 50k, steps to 0.8 (reached or not)."""
    cells = [
        # ddpg-her (no demos): never reaches 0.8; PickAndPlace on a 200k budget
        _cell("PickAndPlace", "ddpg-her", "none", (0, 50 * K, 200 * K), (0.0, 0.2, 0.4),
              200 * K),                                       # .25, .4, .2, 200k (no)
        _at_100k("Push", "ddpg-her", "none", 0.6, 0.6),       # .45, .6, .6, 100k (no)
        # gail (no demos): the fastest
        _at_100k("PickAndPlace", "gail", "none", 0.6, 1.0),   # .55, 1, .6, 100k (yes)
        _at_100k("Push", "gail", "none", 1.0, 1.0),           # .75, 1, 1, 50k (yes)
        # ddpg-her-bc: its PickAndPlace/poor cell is one seed short of the protocol's 2
        _at_100k("PickAndPlace", "ddpg-her-bc", "expert", 0.0, 0.2),  # .05, .2, 0, 100k (no)
        _at_100k("PickAndPlace", "ddpg-her-bc", "poor", 0.5, 0.5, seeds=1),
        _at_100k("Push", "ddpg-her-bc", "expert", 0.8, 0.8),  # .6, .8, .8, 50k (yes)
        _at_100k("Push", "ddpg-her-bc", "poor", 0.4, 0.8),    # .4, .8, .4, 100k (yes)
        # bc trains offline (budget 0), on Push/expert only
        _cell("Push", "bc", "expert", (0,), (0.6,), 0),       # .6, .6, .6, -
        # rail-no-vr, an ablation: complete
        _at_100k("PickAndPlace", "rail-no-vr", "expert", 0.4, 0.8),  # .4, .8, .4, 100k (yes)
        _at_100k("PickAndPlace", "rail-no-vr", "poor", 0.2, 0.4),    # .2, .4, .2, 100k (no)
        _at_100k("Push", "rail-no-vr", "expert", 1.0, 1.0),   # .75, 1, 1, 50k (yes)
        _at_100k("Push", "rail-no-vr", "poor", 0.8, 0.8),     # .6, .8, .8, 50k (yes)
    ]
    return {cell.key: cell for cell in cells}


GRID = (("Push", "rail-no-disc", "expert"),)
"""rail-no-disc is planned, with no finished run."""

HEADER = ("| rank | method | auc (higher is better) | final_success (higher is better) "
          "| success_at_50k (higher is better) | steps_to_0.8 (lower is better) "
          "| protocol cells | runs | env steps | status |\n"
          "|---|---|---|---|---|---|---|---|---|---|\n")
NOTES = ("\nProtocol: Push and PickAndPlace x expert and poor demonstrations (a method "
         "without demonstrations: its one cell per task), 2 finished seeds per cell, the "
         "study's budgets; ranked by IQM of `auc`. Each score is the IQM (25% trimmed mean) "
         "over the entry's protocol runs with a 95% percentile interval of a bootstrap over "
         "seeds stratified by cell (task x level). Incomplete entries (rank `-`) lack a "
         "protocol cell or its seeds; their scores cover only the cells listed, so they are "
         "not ranked against complete ones. The per-cell tables are "
         "`paper/tables/final_success_<task>.md`.\n"
         f"\n{METRIC_NOTE}\n")
# IQMs by hand (2 seeds per cell, so each cell's value twice, pooled; of 4 runs the middle
# 2 are kept, of 6 the middle 4, of 8 the middle 4):
# gail: auc (.55 + .75) / 2 = .65; final 1; at 50k (.6 + 1) / 2 = .8; steps (50k + 100k) / 2
#   = 75k, 4 of 4 runs reached 0.8.
# ddpg-her: auc (.25 + .45) / 2 = .35; final (.4 + .6) / 2 = .5; at 50k (.2 + .6) / 2 = .4;
#   no run reached 0.8: printed as more than the largest budget, 200k.
# ddpg-her-bc (its 3 full cells, 6 runs): auc of .05 .05 .4 .4 .6 .6 -> (.05 + .4 + .4 + .6)
#   / 4 = .3625; final of .2 .2 .8 .8 .8 .8 -> .65; at 50k of 0 0 .4 .4 .8 .8 -> .4; steps of
#   50k 50k 100k x 4 -> 87.5k, printed 88k; 4 of 6 reached.
# bc: .6 on every rate; no env steps, so no steps-to-threshold.
# rail-no-vr (8 runs): auc of .2 .2 .4 .4 .6 .6 .75 .75 -> .5; final of .4 .4 .8 x 4 1 1 ->
#   .8; at 50k of .2 .2 .4 .4 .8 .8 1 1 -> .6; steps of 50k x 4 100k x 4 -> 75k, 6 of 8.
BOARD = (
    "### Leaderboard\n\n" + HEADER
    + "| 1 | gail | 0.65 [0.65, 0.65] | 1.00 [1.00, 1.00] | 0.80 [0.80, 0.80] "
      "| 75k [75k, 75k] (4/4 reached) | Push: none; PickAndPlace: none | 4 | 100k "
      "| complete |\n"
    + "| 2 | ddpg-her | 0.35 [0.35, 0.35] | 0.50 [0.50, 0.50] | 0.40 [0.40, 0.40] "
      "| >200k (0/4 reached) | Push: none; PickAndPlace: none | 4 | 100k, 200k "
      "| complete |\n"
    + "| - | ddpg-her-bc | 0.36 [0.36, 0.36] | 0.65 [0.65, 0.65] | 0.40 [0.40, 0.40] "
      "| 88k [88k, 88k] (4/6 reached) | Push: expert, poor; PickAndPlace: expert | 6 | 100k "
      "| lacks PickAndPlace/poor (1 seeds) |\n"
    + "| - | bc | 0.60 [0.60, 0.60] | 0.60 [0.60, 0.60] | 0.60 [0.60, 0.60] "
      "| - (no env steps) | Push: expert | 2 | 0k "
      "| lacks Push/poor (0 seeds), PickAndPlace/expert (0 seeds), PickAndPlace/poor "
      "(0 seeds) |\n"
    + NOTES
    + "\n### Leaderboard of RAIL's ablations and controls (one switch from rail)\n\n" + HEADER
    + "| 1 | rail-no-vr | 0.50 [0.50, 0.50] | 0.80 [0.80, 0.80] | 0.60 [0.60, 0.60] "
      "| 75k [75k, 75k] (6/8 reached) | Push: expert, poor; PickAndPlace: expert, poor | 8 "
      "| 100k | complete |\n"
    + "| - | rail-no-disc | no runs | no runs | no runs | no runs | - | 0 | - "
      "| lacks Push/expert (0 seeds), Push/poor (0 seeds), PickAndPlace/expert (0 seeds), "
      "PickAndPlace/poor (0 seeds) |\n"
    + NOTES)


def test_the_whole_board_prints_as_written_out() -> None:
    """Both groups, each with a complete and an incomplete entry; the protocol read off the
    table (its tasks in their sort order, 2 seeds: no cell has 3)."""
    cells = _board_cells()
    protocol = protocol_of(cells, GRID)
    assert protocol == Protocol(tasks=("Push", "PickAndPlace"), min_seeds=2)
    entries = leaderboard_entries(cells, GRID, seed=0, reps=REPS)  # protocol: the same
    # complete ones by auc (.65, .5, .35), then incomplete ones in method order
    assert [e.method for e in entries] == ["gail", "rail-no-vr", "ddpg-her", "rail-no-disc",
                                           "ddpg-her-bc", "bc"]
    assert entries[2].budgets == (100 * K, 200 * K) and entries[2].reached == {
        "steps_to_0.8": (0, 4)}
    text = "\n".join(to_markdown(table) for table in leaderboard_tables(entries, protocol))
    assert text == BOARD


def test_a_board_of_methods_alone_prints_one_table() -> None:
    cells = {key: cell for key, cell in _board_cells().items() if key[1] == "gail"}
    (table,) = leaderboard_tables(leaderboard_entries(cells, seed=0, reps=REPS),
                                  protocol_of(cells))
    assert table.title == "Leaderboard"
    assert [row[:2] for row in table.rows] == [("1", "gail")]
    ablations = {key: cell for key, cell in _board_cells().items() if key[1] == "rail-no-vr"}
    (table,) = leaderboard_tables(leaderboard_entries(ablations, seed=0, reps=REPS))
    assert table.title.startswith("Leaderboard of RAIL's ablations")


def test_the_protocol_is_read_off_the_table_and_its_grid() -> None:
    one_seed = {("Reach", "ddpg-her", "none"): _at_100k("Reach", "ddpg-her", "none", 0.5, 0.5,
                                                         seeds=1)}
    assert protocol_of(one_seed) == Protocol(tasks=("Reach",), min_seeds=1)  # a smoke study
    # no finished run: the grid's tasks, sorted (Push before PickAndPlace), and 3 seeds
    planned = [("Reach", "gail", "none"), ("PickAndPlace", "gail", "none"),
               ("Push", "gail", "none")]
    assert protocol_of({}, planned) == Protocol(tasks=("Push", "PickAndPlace", "Reach"),
                                                min_seeds=MIN_SEEDS)
    assert protocol_of({}) == PROTOCOL and PROTOCOL.tasks == ("Push", "PickAndPlace")
    # a planned task no run finished joins the default protocol: every entry then lacks it
    push = {("Push", "gail", "none"): _at_100k("Push", "gail", "none", 1.0, 1.0, seeds=3)}
    (gail,) = leaderboard_entries(push, [("PickAndPlace", "gail", "none")], seed=0, reps=REPS)
    assert gail.missing == ("PickAndPlace/none (0 seeds)",)
    assert gail.cells == (("Push", "gail", "none"),) and gail.runs == 3


def test_a_lower_is_better_primary_metric_ranks_the_fewest_env_steps_first() -> None:
    """gail reaches 0.8 at 50k, ddpg-her at 100k (ddpg-her comes first in method order)."""
    cells = {c.key: c for c in (_at_100k("Push", "ddpg-her", "none", 0.5, 0.9),
                                _at_100k("Push", "gail", "none", 0.9, 0.9))}
    protocol = Protocol(tasks=("Push",), primary="steps_to_0.8", metrics=("steps_to_0.8",),
                        min_seeds=2)
    entries = leaderboard_entries(cells, seed=0, reps=REPS, protocol=protocol)
    assert [(e.method, e.scores["steps_to_0.8"].point) for e in entries] == [
        ("gail", 50 * K), ("ddpg-her", 100 * K)]
    (table,) = leaderboard_tables(entries, protocol)
    assert [row[:3] for row in table.rows] == [
        ("1", "gail", "50k [50k, 50k] (2/2 reached)"),
        ("2", "ddpg-her", "100k [100k, 100k] (2/2 reached)")]


# --- the bootstrap's key ---------------------------------------------------------------------

SPREAD = {"Push": (0.1, 0.3, 0.35, 0.9), "PickAndPlace": (0.0, 0.2, 0.6, 0.65)}
"""Four seeds per cell, all different: each draw of the bootstrap gives its own interval."""
FEW = 40
"""Resamples: few, so that the interval's ends depend on which draws were made."""


def _spread(method: str, tasks: Sequence[str] = ("Push", "PickAndPlace")) -> dict:
    out = {}
    for task in tasks:
        finals = np.asarray(SPREAD[task])
        curves = tuple(make_curve([0, 100 * K], [0.0, f], 100 * K) for f in finals)
        out[(task, method, "none")] = Cell(task, method, "none", (0, 1, 2, 3), finals, None,
                                           100 * K, curves)
    return out


def _drawn(*keys: str, strata: Sequence[Sequence[float]], reps: int = FEW) -> Interval:
    """The IQM interval of ``strata`` drawn by keyed_generator(3, *keys)."""
    return interval_estimate([np.asarray(s) for s in strata], "iqm", reps=reps,
                             rng=keyed_generator(3, *keys))


def test_each_interval_is_drawn_from_its_method_metric_and_cells() -> None:
    """The draws of an entry's interval on a metric come from keyed_generator(seed,
    "leaderboard", method, metric, each cell as task/method/level): renaming the method or
    the cells draws another interval, the one that key gives."""
    protocol = Protocol(tasks=("Push", "PickAndPlace"), primary="final_success",
                        metrics=("final_success", "auc"), min_seeds=4)
    strata = (SPREAD["Push"], SPREAD["PickAndPlace"])
    # IQM: the middle 4 of 0 .1 .2 .3 .35 .6 .65 .9 -> (.2 + .3 + .35 + .6) / 4 = .3625; auc of
    # a run rising from 0 to f at the budget is f / 2
    point = (0.2 + 0.3 + 0.35 + 0.6) / 4
    board = {}
    for method in ("ddpg-her", "gail"):
        (entry,) = leaderboard_entries(_spread(method), seed=3, reps=FEW, protocol=protocol)
        board[method] = entry
        cells = (f"Push/{method}/none", f"PickAndPlace/{method}/none")
        final = _drawn("leaderboard", method, "final_success", *cells, strata=strata)
        auc = _drawn("leaderboard", method, "auc", *cells,
                     strata=[cell.values("auc") for cell in _spread(method).values()])
        assert entry.scores == {"final_success": final, "auc": auc}
        assert final.point == pytest.approx(point) and auc.point == pytest.approx(point / 2)
        # each part of the key matters: without it (or changed) the ends differ
        for other in (("leaderboard", method, *cells), ("leaderboard", "final_success", *cells),
                      (method, "final_success", *cells), ("LEADERBOARD", method,
                                                          "final_success", *cells),
                      ("leaderboard", method, "final_success"),
                      ("leaderboard", method, "final_success", "Push", method, "none",
                       "PickAndPlace", method, "none")):
            assert _drawn(*other, strata=strata) != final, other
        assert _drawn("leaderboard", method, "final_success", *cells, strata=strata,
                      reps=50_000) != final  # the resamples asked for, not the default
    assert board["ddpg-her"].scores["final_success"] != board["gail"].scores["final_success"]
    # one task only: another key (and other scores), whatever the other cells hold
    (push,) = leaderboard_entries(_spread("gail", ("Push",)), seed=3, reps=FEW,
                                  protocol=Protocol(tasks=("Push",), primary="final_success",
                                                    metrics=("final_success",), min_seeds=4))
    assert push.scores["final_success"] == _drawn("leaderboard", "gail", "final_success",
                                                  "Push/gail/none", strata=[SPREAD["Push"]])
    # another root seed, other draws
    (again,) = leaderboard_entries(_spread("gail"), seed=4, reps=FEW, protocol=protocol)
    assert again.scores["final_success"] != board["gail"].scores["final_success"]
    assert again.scores["final_success"].point == board["gail"].scores["final_success"].point
