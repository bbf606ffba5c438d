"""The leaderboard: per task, methods ranked by the IQM of their final success over the
demo levels they ran at and their seeds, with 95% stratified-bootstrap intervals (strata =
demo levels) and the number of runs behind each row.

``railbench leaderboard`` writes it to ``results/leaderboard.md``; ``railbench paper``
puts the same table under ``paper/tables/``. A method added to a study joins it with no
other change.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

from benchmark.report.cells import Cell, CellKey, level_sort_key, method_sort_key, task_sort_key
from benchmark.report.stats import Interval, interval_estimate, keyed_generator, mean
from benchmark.report.tables import NO_RUNS, Table, number, with_interval


@dataclasses.dataclass(frozen=True)
class Entry:
    """One method on one task."""

    task: str
    method: str
    levels: tuple[str, ...]
    """Demo levels of its finished runs (the strata)."""
    runs: int
    iqm: Interval | None
    """None for a planned method without finished runs."""
    mean: float | None
    budgets: tuple[int, ...]


def leaderboard_entries(cells: Mapping[CellKey, Cell], grid: Sequence[CellKey] = (), *,
                        seed: int, reps: int) -> list[Entry]:
    """Entries per task, best first: by IQM descending, ties by method order then name;
    methods of ``grid`` without finished runs last, unranked."""
    entries = []
    for task in sorted({t for t, _, _ in (*cells, *grid)}, key=task_sort_key):
        ranked, unranked = [], []
        for method in sorted({m for t, m, _ in (*cells, *grid) if t == task},
                             key=method_sort_key):
            own = sorted((cell for (t, m, _), cell in cells.items() if t == task and m == method),
                         key=lambda c: level_sort_key(c.level))
            if not own:
                unranked.append(Entry(task, method, (), 0, None, None, ()))
                continue
            strata = [cell.finals for cell in own]
            levels = tuple(cell.level for cell in own)
            interval = interval_estimate(strata, "iqm", reps=reps,
                                         rng=keyed_generator(seed, "leaderboard", task, method,
                                                             *levels))
            budgets = tuple(sorted({c.budget_env_steps for c in own
                                    if c.budget_env_steps is not None}))
            ranked.append(Entry(task, method, levels, sum(c.runs for c in own), interval,
                                mean(strata), budgets))
        ranked.sort(key=lambda e: (-e.iqm.point if e.iqm else 0.0, method_sort_key(e.method)))
        entries += ranked + unranked
    return entries


def leaderboard_table(entries: Sequence[Entry], task: str) -> Table:
    rows, rank = [], 0
    for entry in entries:
        if entry.task != task:
            continue
        if entry.iqm is None:
            rows.append(("-", entry.method, NO_RUNS, NO_RUNS, "-", "0", "-"))
            continue
        rank += 1
        rows.append((str(rank), entry.method, with_interval(entry.iqm),
                     number(entry.mean if entry.mean is not None else float("nan")),
                     ", ".join(entry.levels), str(entry.runs),
                     ", ".join(str(b) for b in entry.budgets) or "-"))
    notes = ("Final success (success at a run's last evaluation, finished runs only). IQM: "
             "25% trimmed mean over every run of the method on the task, pooled over its "
             "demo levels; mean: the mean over levels of the per-level means. 95% CI: "
             "percentile interval of a bootstrap over seeds stratified by demo level. Each "
             "method is ranked over the levels it ran at (`none`: no demonstrations), so "
             "rows with different levels answer different questions; the per-level table "
             "is `paper/tables/final_success_<task>.md`.",)
    return Table(f"Leaderboard: {task}", ("rank", "method", "IQM [95% CI]", "mean",
                                          "demo levels", "runs", "env steps"),
                 tuple(rows), notes)


def leaderboard_tables(entries: Sequence[Entry]) -> list[Table]:
    return [leaderboard_table(entries, task)
            for task in sorted({e.task for e in entries}, key=task_sort_key)]
