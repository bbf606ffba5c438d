"""Each comparison of the committed power plan (:mod:`benchmark.report.power`), judged once
at its planned n: ``python -m benchmark.report.power_verdicts``.

A comparison is judged only when every cell it reads has finished seeds 0..n-1, and then on
exactly those seeds: the first n, never more (seeds past n that a cell ran for another
comparison are left out), never fewer (no verdict while waiting: no peeking and stopping
early). The verdict follows the claims' rules (:mod:`benchmark.report.claims`): the
comparison rule with its equivalence margin, or for (a) the robustness margin. The
bootstrap draws are the plan's, keyed by the same cells, so the same code on the first 3
seeds gives the plan's 3-seed interval again; the judgement checks that it does before it
judges.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from benchmark.report import cells as cells_module
from benchmark.report.cells import Cell, CellKey
from benchmark.report.claims import (
    AT_RAILS_BUDGET,
    METHOD,
    MIN_SEEDS,
    ROBUSTNESS_MARGIN,
    Verdict,
    at_rails_budget,
    comparison_verdict,
    robustness_claim,
)
from benchmark.report.power import PLAN_SCHEMA_VERSION
from benchmark.report.stats import Interval, difference_interval, keyed_generator
from benchmark.report.tables import Table, compare, metric_interval

PLAN_FIELDS = ("label", "key", "control", "metric", "scope", "pairs", "n",
               "interval_at_3_seeds", "decides_by")
WAITING = "waiting"
"""The state of a comparison whose cells have not all finished their first n seeds."""


class PlanFileError(ValueError):
    """A power_plan.json that is not a plan this code reads (the message says why)."""


def load_plan(path: Path | str) -> dict[str, Any]:
    """The committed plan (``power_plan.json``), checked: its schema version and each
    comparison's fields."""
    path = Path(path)
    try:
        plan = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise PlanFileError(f"{path}: not readable as a plan ({error})") from None
    if not isinstance(plan, dict) or plan.get("schema_version") != PLAN_SCHEMA_VERSION:
        found = plan.get("schema_version") if isinstance(plan, dict) else None
        raise PlanFileError(f"{path}: schema_version {found!r}; this code reads "
                            f"{PLAN_SCHEMA_VERSION}")
    for part in ("comparisons", "deferred"):
        for number, item in enumerate(plan.get(part, [])):
            missing = [f for f in PLAN_FIELDS if f not in item]
            if missing:
                raise PlanFileError(f"{path}: {part}[{number}] lacks {', '.join(missing)}")
    return plan


def first_seeds(cell: Cell, n: int) -> Cell | None:
    """The cell on its seeds 0..n-1, or None unless it has finished all of them."""
    if not set(range(n)) <= set(cell.seeds):
        return None
    keep = [i for i, seed in enumerate(cell.seeds) if seed < n]
    return dataclasses.replace(
        cell, seeds=tuple(cell.seeds[i] for i in keep), finals=cell.finals[keep],
        curves=tuple(cell.curves[i] for i in keep) if cell.curves else ())


@dataclasses.dataclass(frozen=True)
class Judged:
    """One planned comparison's state: waiting for seeds, or its verdict at n."""

    item: Mapping[str, Any]
    seeds_done: int
    """The fewest of seeds 0..n-1 finished by any of its cells."""
    interval: Interval | None
    verdict: Verdict | None


def _pair_keys(item: Mapping[str, Any]) -> list[CellKey]:
    keys: list[CellKey] = []
    for a, b in item["pairs"]:
        keys += [tuple(a), tuple(b)]  # rail's cell, then the control's: the plan's order
    return keys


def _judge_cells(item: Mapping[str, Any], cells: Mapping[CellKey, Cell], *, seed: int,
                 reps: int) -> tuple[Interval, Verdict]:
    """The comparison's interval and verdict on exactly these cells."""
    if item["key"] == "a":
        ((low, expert),) = item["pairs"]
        task, _, level = low
        name = "robust" if item["metric"] == "final_success" else f"robust-{item['metric']}"
        interval = difference_interval(
            [cells[tuple(low)].values(item["metric"])],
            [cells[tuple(expert)].values(item["metric"])], "iqm", reps=reps,
            rng=keyed_generator(seed, name, task, level))
        return interval, robustness_claim(cells, seed=seed, reps=reps,
                                          metric=item["metric"]).verdict
    own, control_metric = item["metric"], None
    if own == AT_RAILS_BUDGET:
        own, control_metric = "final_success", at_rails_budget(cells, item["control"])
    comparison = compare(cells, METHOD, item["control"], seed=seed, reps=reps, metric=own,
                         control_metric=control_metric)
    if comparison.iqm_difference is None:
        raise ValueError(f"{item['label']}: no pair of cells to compare")
    return comparison.iqm_difference, comparison_verdict(comparison, True)


def judge(item: Mapping[str, Any], cells: Mapping[CellKey, Cell], *, seed: int = 0,
          reps: int) -> Judged:
    """``item`` of the plan judged at its n on ``cells`` (every finished run of its
    cells), or waiting. Refuses (``ValueError``) cells whose first 3 seeds do not give the
    plan's 3-seed interval: then the plan was not made from these runs."""
    keys = _pair_keys(item)
    missing = [key for key in keys if key not in cells]
    if missing:
        raise ValueError(f"{item['label']}: no finished runs of cell(s) "
                         f"{', '.join('/'.join(k) for k in missing)}")
    at_three = {key: first_seeds(cells[key], MIN_SEEDS) for key in keys}
    if any(cell is None for cell in at_three.values()):
        raise ValueError(f"{item['label']}: a cell lacks its first {MIN_SEEDS} seeds")
    interval, _ = _judge_cells(item, at_three, seed=seed, reps=reps)  # type: ignore[arg-type]
    planned = Interval(**item["interval_at_3_seeds"])
    if interval != planned:
        raise ValueError(f"{item['label']} ({item['scope']}, {item['metric']}): the first "
                         f"{MIN_SEEDS} seeds give {interval}, the plan says {planned}; the "
                         "plan was not made from these runs")
    n = item["n"]
    if n is None:
        return Judged(item, MIN_SEEDS, None, None)
    done = min(sum(s < n for s in cells[key].seeds) for key in keys)
    restricted = {key: first_seeds(cells[key], n) for key in keys}
    if any(cell is None for cell in restricted.values()):
        return Judged(item, done, None, None)
    interval, verdict = _judge_cells(item, restricted, seed=seed,  # type: ignore[arg-type]
                                     reps=reps)
    return Judged(item, n, interval, verdict)


def pooled_table(results: Sequence[pd.DataFrame]) -> pd.DataFrame:
    """The grid's and the plan's results tables as one study (``reduced+power``): a cell
    then holds a task x method x level's seeds from both (the plan's runs are the grid's
    protocol at further seeds, with the ids the grid would give them)."""
    table = pd.concat(list(results), ignore_index=True)
    cells_module.check_columns(table)
    return table.assign(study="+".join(sorted({str(s) for s in table["study"].dropna()})))


def pooled_cells(table: pd.DataFrame) -> dict[CellKey, Cell]:
    """The cells of :func:`pooled_table`'s finished runs."""
    return cells_module.cells(cells_module.final_success_table(table))


def _state_text(judged: Judged) -> str:
    item = judged.item
    if item["n"] is None:
        return "no seeds planned (undecidable within 10)"
    if judged.verdict is None:
        return f"{WAITING}: {judged.seeds_done} of {item['n']} seeds"
    metric = "final_success" if item["metric"] == AT_RAILS_BUDGET else item["metric"]
    threshold = f" (margin -{ROBUSTNESS_MARGIN:.2f})" if item["key"] == "a" else ""
    return (f"{judged.verdict.verdict}{threshold}: "
            f"{metric_interval(metric, judged.interval, signed=True)}")


def verdicts_table(plan: Mapping[str, Any], judged: Sequence[Judged]) -> Table:
    rows = []
    for entry in judged:
        item = entry.item
        metric = "final_success" if item["metric"] == AT_RAILS_BUDGET else item["metric"]
        rows.append((item["label"], item["scope"], item["metric"],
                     metric_interval(metric, Interval(**item["interval_at_3_seeds"]),
                                     signed=True),
                     "-" if item["n"] is None else str(item["n"]), _state_text(entry)))
    for item in plan.get("deferred", []):
        metric = "final_success" if item["metric"] == AT_RAILS_BUDGET else item["metric"]
        rows.append((item["label"], item["scope"], item["metric"],
                     metric_interval(metric, Interval(**item["interval_at_3_seeds"]),
                                     signed=True),
                     str(item["n"]), "deferred by the plan's budget: not judged"))
    notes = ("Each comparison is judged once, on exactly seeds 0..n-1 of each of its cells "
             "(python -m benchmark.report.power_verdicts); until all have finished it waits "
             "and says how many have. The verdicts follow the claims' rules, the plan's "
             "rule is in power_plan.md.",)
    return Table("Power plan: each comparison at its planned n",
                 ("comparison", "tasks", "metric", "at 3 seeds [95% CI]", "planned n",
                  "at n: verdict [95% CI]"), tuple(rows), notes)


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """Judge the committed plan's comparisons on the grid's and the plan's runs and write
    power_verdicts.md/.tex."""
    import argparse

    from benchmark.report.paper import prepare, provenance, write_tables
    from benchmark.report.results import read_results_table
    from benchmark.report.stats import DEFAULT_REPS

    parser = argparse.ArgumentParser(prog=prog, description=main.__doc__)
    parser.add_argument("--plan", type=Path, default=Path("paper/tables/power_plan.json"))
    parser.add_argument("--results", type=Path, nargs="+",
                        default=[Path("results/studies/reduced/results.parquet"),
                                 Path("results/studies/power/results.parquet")],
                        help="the grid's and the plan's results tables (one that does not "
                             "exist yet is skipped: its comparisons wait)")
    parser.add_argument("--out", type=Path, default=Path("runs/power"),
                        help="folder of power_verdicts.md/.tex (default: runs/power; the "
                             "committed one: paper/tables)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reps", type=int, default=DEFAULT_REPS)
    args = parser.parse_args(argv)
    plan = load_plan(args.plan)
    tables = [read_results_table(path) for path in args.results if path.exists()]
    if not tables:
        raise SystemExit(f"none of {', '.join(map(str, args.results))} exists")
    table = pooled_table(tables)
    cells = pooled_cells(table)
    judged = [judge(item, cells, seed=args.seed, reps=args.reps)
              for item in plan["comparisons"]]
    inputs = prepare(table, source=", ".join(f"`{p.as_posix()}`" for p in args.results
                                             if p.exists()))
    lines = provenance(inputs, seed=args.seed, reps=args.reps,
                       command="python -m benchmark.report.power_verdicts", bands=False)
    for path in write_tables(args.out / "power_verdicts", "Power plan verdicts", lines,
                             [verdicts_table(plan, judged)]):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
