"""The leaderboard: methods ranked on one stated protocol, by learning speed.

The protocol (:class:`Protocol`, :data:`PROTOCOL`) is a fixed set of cells every entry
must have: both tasks x the expert and poor demonstrations (a method without
demonstrations: its one cell per task), :data:`MIN_SEEDS` finished seeds each, at the
study's budgets. An entry's score on a metric is the IQM over all its protocol runs, with a
95% bootstrap interval stratified by cell (task x level). Complete entries are ranked by the
primary metric (``auc``: this paper's claims are about learning speed); an entry that
lacks a protocol cell is listed as *incomplete* with what it lacks, scored on the cells it
has, and not ranked against complete ones. RAIL's ablations and controls (``rail-*``) are
one switch from ``rail`` and get a table of their own, apart from the methods.

``railbench leaderboard`` writes it to ``results/leaderboard.md``; ``railbench paper``
puts the same tables under ``paper/tables/``. A method added to a study joins it with no
other change.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

from benchmark.report.cells import NO_DEMOS, Cell, CellKey, method_sort_key, task_sort_key
from benchmark.report.metrics import get_metric
from benchmark.report.stats import Interval, interval_estimate, keyed_generator
from benchmark.report.tables import (
    METRIC_NOTE,
    NO_RUNS,
    OFFLINE,
    RAIL_FAMILY_PREFIX,
    Table,
    metric_heading,
    metric_interval,
    steps_text,
)

MIN_SEEDS = 3
"""Finished seeds a protocol cell needs."""


@dataclasses.dataclass(frozen=True)
class Protocol:
    """The cells every leaderboard entry is scored on."""

    tasks: tuple[str, ...] = ("Push", "PickAndPlace")
    levels: tuple[str, ...] = ("expert", "poor")
    """Demo levels of a method with demonstrations (one ``none`` cell otherwise)."""
    primary: str = "auc"
    """The metric that ranks complete entries."""
    metrics: tuple[str, ...] = ("auc", "final_success", "success_at_50k", "steps_to_0.8")
    """Columns, in order (the primary first)."""
    min_seeds: int = MIN_SEEDS

    def cells_of(self, method: str, uses_demos: bool) -> list[tuple[str, str]]:
        """(task, level) cells the method must have."""
        levels = self.levels if uses_demos else (NO_DEMOS,)
        return [(task, level) for task in self.tasks for level in levels]

    def describe(self) -> str:
        return (f"{' and '.join(self.tasks)} x {' and '.join(self.levels)} demonstrations "
                f"(a method without demonstrations: its one cell per task), "
                f"{self.min_seeds} finished seeds per cell, the study's budgets; ranked by "
                f"IQM of `{self.primary}`")


PROTOCOL = Protocol()
"""The reduced study's protocol."""


def protocol_of(cells: Mapping[CellKey, Cell], grid: Sequence[CellKey] = ()) -> Protocol:
    """The protocol a results table is ranked on: its tasks x expert and poor, and
    :data:`MIN_SEEDS` seeds per cell (fewer only where no cell of the table has as many,
    e.g. a one-seed smoke study, and then said in the table's note)."""
    tasks = tuple(sorted({t for t, _, _ in (*cells, *grid)}, key=task_sort_key))
    most = max((cell.runs for cell in cells.values()), default=MIN_SEEDS)
    return dataclasses.replace(PROTOCOL, tasks=tasks or PROTOCOL.tasks,
                               min_seeds=max(1, min(MIN_SEEDS, most)))


@dataclasses.dataclass(frozen=True)
class Entry:
    """One method on the protocol."""

    method: str
    group: str
    """``methods`` or ``rail ablations and controls``."""
    cells: tuple[CellKey, ...]
    """The protocol cells it has (with enough seeds), in protocol order."""
    missing: tuple[str, ...]
    """What it lacks: ``task/level (n seeds)`` per protocol cell short of seeds."""
    runs: int
    scores: Mapping[str, Interval]
    """Metric -> IQM [95% CI] over its protocol runs (empty without any)."""
    reached: Mapping[str, tuple[int, int]]
    """For a steps-to-threshold metric: (runs that reached it, runs)."""
    budgets: tuple[int, ...]

    @property
    def complete(self) -> bool:
        return not self.missing


METHODS = "methods"
ABLATIONS = "rail ablations and controls"


def _group(method: str) -> str:
    return ABLATIONS if method.startswith(RAIL_FAMILY_PREFIX + "-") else METHODS


def leaderboard_entries(cells: Mapping[CellKey, Cell], grid: Sequence[CellKey] = (), *,
                        seed: int, reps: int, protocol: Protocol | None = None,
                        ) -> list[Entry]:
    """Every method of ``cells`` and ``grid`` on ``protocol`` (default
    :func:`protocol_of` the table): complete entries first, best first by the primary
    metric (ties by method order), then incomplete ones in method order."""
    protocol = protocol or protocol_of(cells, grid)
    methods = sorted({m for _, m, _ in (*cells, *grid)}, key=method_sort_key)
    entries = []
    for method in methods:
        levels = {lv for _, m, lv in (*cells, *grid) if m == method}
        uses_demos = levels != {NO_DEMOS}
        have, missing = [], []
        for task, level in protocol.cells_of(method, uses_demos):
            cell = cells.get((task, method, level))
            runs = cell.runs if cell else 0
            if runs >= protocol.min_seeds:
                have.append(cell)
            else:
                missing.append(f"{task}/{level} ({runs} seeds)")
        scores, reached = {}, {}
        for name in protocol.metrics if have else ():
            metric = get_metric(name)
            strata = [cell.values(metric) for cell in have]
            scores[name] = interval_estimate(
                strata, "iqm", reps=reps,
                rng=keyed_generator(seed, "leaderboard", method, name,
                                    *("/".join(c.key) for c in have)))
            if metric.censored:
                reached[name] = (sum(c.reached(metric) for c in have),
                                 sum(c.runs for c in have))
        budgets = tuple(sorted({c.budget_env_steps for c in have
                                if c.budget_env_steps is not None}))
        entries.append(Entry(method, _group(method), tuple(c.key for c in have),
                             tuple(missing), sum(c.runs for c in have), scores, reached,
                             budgets))
    primary = get_metric(protocol.primary)
    sign = -1.0 if primary.higher_is_better else 1.0
    complete = sorted((e for e in entries if e.complete),
                      key=lambda e: (sign * e.scores[protocol.primary].point,
                                     method_sort_key(e.method)))
    return complete + [e for e in entries if not e.complete]


def _score_text(entry: Entry, name: str) -> str:
    if name not in entry.scores:
        return NO_RUNS
    metric = get_metric(name)
    if metric.censored and not any(entry.budgets):
        return OFFLINE
    if metric.censored:
        hit, runs = entry.reached[name]
        if hit == 0:
            return f">{steps_text(max(entry.budgets, default=0))} (0/{runs} reached)"
        return f"{metric_interval(metric, entry.scores[name])} ({hit}/{runs} reached)"
    return metric_interval(metric, entry.scores[name])


def _cells_text(entry: Entry) -> str:
    tasks = sorted({t for t, _, _ in entry.cells}, key=task_sort_key)
    return "; ".join(f"{t}: " + ", ".join(lv for tt, _, lv in entry.cells if tt == t)
                     for t in tasks) or "-"


def leaderboard_table(entries: Sequence[Entry], group: str = METHODS,
                      protocol: Protocol = PROTOCOL) -> Table:
    """One group's table: complete entries ranked, then incomplete ones with what they
    lack, scored on the protocol cells they have."""
    rows, rank = [], 0
    for entry in entries:
        if entry.group != group:
            continue
        if entry.complete:
            rank += 1
        rows.append((str(rank) if entry.complete else "-", entry.method,
                     *(_score_text(entry, name) for name in protocol.metrics),
                     _cells_text(entry), str(entry.runs),
                     ", ".join(steps_text(b) for b in entry.budgets) or "-",
                     "complete" if entry.complete else "lacks " + ", ".join(entry.missing)))
    notes = (f"Protocol: {protocol.describe()}. Each score is the IQM (25% trimmed mean) over "
             "the entry's protocol runs with a 95% percentile interval of a bootstrap over "
             "seeds stratified by cell (task x level). Incomplete entries (rank `-`) lack "
             "a protocol cell or its seeds; their scores cover only the cells listed, so "
             "they are not ranked against complete ones. The per-cell tables are "
             "`paper/tables/final_success_<task>.md`.", METRIC_NOTE)
    title = ("Leaderboard" if group == METHODS else
             "Leaderboard of RAIL's ablations and controls (one switch from rail)")
    return Table(title, ("rank", "method", *(metric_heading(m) for m in protocol.metrics),
                         "protocol cells", "runs", "env steps", "status"), tuple(rows),
                 notes)


def leaderboard_tables(entries: Sequence[Entry], protocol: Protocol = PROTOCOL) -> list[Table]:
    groups = [g for g in (METHODS, ABLATIONS) if any(e.group == g for e in entries)]
    return [leaderboard_table(entries, group, protocol) for group in groups]
