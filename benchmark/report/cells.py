"""The results table, read for the paper: finished runs, their learning curves and final
success, and the grid of cells (task x method x demonstration level) they fall in.

Every paper output reads the table built by :mod:`benchmark.report.results` through this module,
so the choices made here hold for all of them:

- only runs whose ``run_state`` is ``done`` count (an unfinished run would pull its cell
  down; a failed one says nothing about the method);
- a run's *final success* is :func:`final_success` (one function, one choice), and its
  curve (:func:`run_curve`) ends at that value, so every metric of
  :mod:`benchmark.report.metrics` reads the same final point;
- a method that uses no demonstrations has one cell per task, at level ``none``;
- the grid is every cell of the table (whatever its runs' states) plus every cell an
  optional study spec plans, so that a planned cell without finished runs is printed as
  ``no runs``, never dropped.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd

import tasks
from benchmark.demos.quality import LEVELS
from benchmark.report.metrics import Curve, Metric, get_metric, make_curve
from benchmark.report.stats import Interval, interval_estimate, keyed_generator

REQUIRED_COLUMNS = ("study", "task", "method", "demo_level", "seed", "env_steps",
                    "success_rate", "run_state")
"""Columns every paper output needs (written by ``railbench results build``)."""
FINAL_SUCCESS_COLUMNS = ("final_success_rate", "diag_final_success_rate")
"""A run's own final-success record, preferred to its last evaluation when present."""
DONE = "done"
NO_DEMOS = "none"
"""The level of a method that uses no demonstrations."""
METHOD_ORDER = ("rail", "rail-no-vr", "rail-no-hc", "rail-no-vr-no-hc", "rail-fixed-w",
                "rail-no-disc", "ddpg-her-bc", "ddpg-her", "gail", "gail-her", "bc")
"""Row order of the tables (others follow, alphabetically)."""
LEVEL_ORDER = (*LEVELS, NO_DEMOS)

CellKey = tuple[str, str, str]
"""(task, method, demo level)."""


def check_columns(results: pd.DataFrame, required: Iterable[str] = REQUIRED_COLUMNS) -> None:
    """Raise ``ValueError`` naming every required column the table lacks."""
    missing = [column for column in required if column not in results.columns]
    if missing:
        raise ValueError(f"results table: missing column(s) {', '.join(missing)} (it has "
                         f"{', '.join(map(str, results.columns))}); build it with "
                         "`railbench results build DIR`")


def select_study(results: pd.DataFrame, study: str | None = None) -> pd.DataFrame:
    """The rows of one study: ``study``, or the only one the table holds. Two studies'
    runs of one cell may differ in budget or protocol, so they are never pooled."""
    check_columns(results)
    studies = sorted(results["study"].dropna().astype(str).unique())
    if study is None:
        if len(studies) > 1:
            raise ValueError(f"results table holds several studies ({', '.join(studies)}); "
                             "choose one (--study)")
        return results
    if study not in studies:
        raise ValueError(f"results table: no study {study!r}; it holds {', '.join(studies)}")
    return results[results["study"] == study]


def level_label(level: object) -> str:
    """The demo level as printed: the level, or ``none`` for a method without demos."""
    return NO_DEMOS if level is None or pd.isna(level) else str(level)


def method_sort_key(method: str) -> tuple[int, str]:
    return (METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER),
            method)


def level_sort_key(level: str) -> tuple[int, str]:
    return (LEVEL_ORDER.index(level) if level in LEVEL_ORDER else len(LEVEL_ORDER), level)


def task_sort_key(task: str) -> tuple[int, str]:
    names = tasks.TASK_NAMES
    return (names.index(task) if task in names else len(names), task)


def cell_sort_key(key: CellKey) -> tuple:
    task, method, level = key
    return (task_sort_key(task), method_sort_key(method), level_sort_key(level))


def _with_labels(results: pd.DataFrame) -> pd.DataFrame:
    labelled = results.copy()
    labelled["demo_level"] = [level_label(level) for level in labelled["demo_level"]]
    return labelled


def _run_keys(results: pd.DataFrame) -> list[str]:
    """Columns that identify one run: the cell, the seed, and the run id where recorded."""
    keys = ["task", "method", "demo_level", "seed"]
    return [*keys, "run_id"] if "run_id" in results.columns else keys


def final_success(run: pd.DataFrame) -> float:
    """The final success of one run, given its rows: its own final-success record
    (:data:`FINAL_SUCCESS_COLUMNS`) if the table has one, else ``success_rate`` at its last
    ``env_steps``. The one place this choice is made."""
    last = run.loc[run["env_steps"].idxmax()]
    for column in FINAL_SUCCESS_COLUMNS:
        if column in run.columns and pd.notna(last[column]):
            return float(last[column])
    return float(last["success_rate"])


def run_curve(run: pd.DataFrame) -> Curve:
    """One run's learning curve (:class:`benchmark.report.metrics.Curve`): success at each
    evaluated env step, the last point replaced by :func:`final_success`, and the run's
    budget (its last evaluated env step where the table records no budget)."""
    budget = _optional_int(run.iloc[0], "budget_env_steps")
    curve = make_curve(run["env_steps"], run["success_rate"],
                       int(run["env_steps"].max()) if budget is None else budget)
    success = curve.success.copy()
    success[-1] = final_success(run)
    return Curve(curve.env_steps, success, curve.budget)


def final_success_table(results: pd.DataFrame) -> pd.DataFrame:
    """One row per finished run: task, method, demo_level (``none`` without demos), seed,
    demo_success_rate, budget_env_steps, env_steps (of its last evaluation),
    final_success, curve (:func:`run_curve`), and git_commit/git_dirty where recorded;
    sorted by cell and seed."""
    check_columns(results)
    done = _with_labels(results[results["run_state"] == DONE])
    rows = []
    for key, run in done.groupby(_run_keys(done), sort=True, dropna=False):
        task, method, level, seed = key[:4]
        first = run.iloc[0]
        rows.append({
            "task": str(task), "method": str(method), "demo_level": str(level),
            "seed": int(seed),
            "demo_success_rate": _optional_float(first, "demo_success_rate"),
            "budget_env_steps": _optional_int(first, "budget_env_steps"),
            "env_steps": int(run["env_steps"].max()),
            "final_success": final_success(run),
            "curve": run_curve(run),
            "git_commit": first.get("git_commit") if "git_commit" in run.columns else None,
            "git_dirty": first.get("git_dirty") if "git_dirty" in run.columns else None,
        })
    columns = ["task", "method", "demo_level", "seed", "demo_success_rate",
               "budget_env_steps", "env_steps", "final_success", "curve", "git_commit",
               "git_dirty"]
    table = pd.DataFrame(rows, columns=columns)
    if table.empty:
        return table
    order = sorted(range(len(table)), key=lambda i: (
        cell_sort_key(tuple(table.loc[i, ["task", "method", "demo_level"]])),
        table.loc[i, "seed"]))
    return table.iloc[order].reset_index(drop=True)


def _optional_float(row: pd.Series, column: str) -> float | None:
    value = row.get(column)
    return None if value is None or pd.isna(value) else float(value)


def _optional_int(row: pd.Series, column: str) -> int | None:
    value = row.get(column)
    return None if value is None or pd.isna(value) else int(value)


@dataclasses.dataclass(frozen=True)
class Cell:
    """The finished runs of one task x method x demo level."""

    task: str
    method: str
    level: str
    seeds: tuple[int, ...]
    """Seeds of the finished runs, ascending."""
    finals: np.ndarray
    """Final success per seed, in the order of ``seeds``."""
    demo_success: float | None
    """The demonstrations' measured success (None without demos or when unrecorded)."""
    budget_env_steps: int | None
    curves: tuple[Curve, ...] = ()
    """Each seed's learning curve, in the order of ``seeds`` (what every metric reads)."""

    @property
    def key(self) -> CellKey:
        return (self.task, self.method, self.level)

    @property
    def runs(self) -> int:
        return len(self.seeds)

    def values(self, metric: str | Metric) -> np.ndarray:
        """One value per seed of a metric (:mod:`benchmark.report.metrics`) by name."""
        metric = get_metric(metric) if isinstance(metric, str) else metric
        if metric.name == "final_success":
            return self.finals
        if len(self.curves) != len(self.seeds):
            raise ValueError(f"cell {'/'.join(self.key)}: no learning curves to compute "
                             f"{metric.name} from")
        values = []
        for seed, curve in zip(self.seeds, self.curves, strict=True):
            try:
                values.append(metric(curve))
            except ValueError as error:  # say which run: the curve alone cannot
                raise ValueError(f"cell {'/'.join(self.key)} seed {seed}: {metric.name}: "
                                 f"{error}") from error
        return np.array(values, dtype=float)

    def reached(self, metric: str | Metric) -> int:
        """How many seeds reached a steps-to-threshold metric's threshold (all seeds for
        an uncensored metric)."""
        metric = get_metric(metric) if isinstance(metric, str) else metric
        return sum(metric.reached(curve) for curve in self.curves) if metric.censored \
            else self.runs


def cells(finals: pd.DataFrame) -> dict[CellKey, Cell]:
    """The cells of :func:`final_success_table`'s rows. Raises ``ValueError`` when a cell
    holds two runs of one seed (two budgets or configs in one study): counting both would
    pass two correlated runs off as independent seeds."""
    out: dict[CellKey, Cell] = {}
    for (task, method, level), group in finals.groupby(["task", "method", "demo_level"],
                                                       sort=False):
        seeds = group["seed"].tolist()
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"cell {task}/{method}/{level}: several finished runs of one "
                             f"seed ({sorted(seeds)}); select one study or budget")
        demo = group["demo_success_rate"].dropna()
        budgets = sorted({int(b) for b in group["budget_env_steps"].dropna()})
        if len(budgets) > 1:
            raise ValueError(f"cell {task}/{method}/{level}: runs of different budgets "
                             f"{budgets}; select one study")
        key = (str(task), str(method), str(level))
        out[key] = Cell(*key, seeds=tuple(int(s) for s in seeds),
                        finals=group["final_success"].to_numpy(dtype=float),
                        demo_success=float(demo.mean()) if len(demo) else None,
                        budget_env_steps=budgets[0] if budgets else None,
                        curves=tuple(group["curve"]) if "curve" in group.columns else ())
    return out


def spec_cells(spec: object) -> list[CellKey]:
    """The cells a study spec (:class:`benchmark.study.spec.StudySpec`) plans: per task and
    method, its demo levels, or ``none`` for a method without demos."""
    from benchmark.study.spec import expand_runs

    planned: dict[CellKey, None] = {}  # the grid's order, each cell once
    for run in expand_runs(spec):
        planned[(run.spec.task, run.spec.method, level_label(run.spec.demo_level))] = None
    return list(planned)


def grid(results: pd.DataFrame, planned: Sequence[CellKey] = ()) -> list[CellKey]:
    """Every cell of the table (runs in any state) and of ``planned``, in table order."""
    check_columns(results)
    labelled = _with_labels(results)
    seen = {(str(t), str(m), str(lv)) for t, m, lv in
            labelled[["task", "method", "demo_level"]].drop_duplicates().itertuples(
                index=False)}
    return sorted(seen | set(planned), key=cell_sort_key)


def demo_success_by_level(results: pd.DataFrame) -> dict[tuple[str, str], float]:
    """(task, level) -> the demonstrations' measured success, from every run that records
    it (whatever its state: it describes the dataset, not the run)."""
    check_columns(results)
    if "demo_success_rate" not in results.columns:
        return {}
    labelled = _with_labels(results.dropna(subset=["demo_success_rate"]))
    means = labelled.groupby(["task", "demo_level"])["demo_success_rate"].mean()
    return {(str(task), str(level)): float(value) for (task, level), value in means.items()}


def unfinished_runs(results: pd.DataFrame) -> dict[CellKey, dict[str, int]]:
    """Per cell, the runs left out because not done: state -> count."""
    check_columns(results)
    labelled = _with_labels(results[results["run_state"] != DONE])
    out: dict[CellKey, dict[str, int]] = {}
    for key, run in labelled.groupby(_run_keys(labelled), sort=True, dropna=False):
        cell = (str(key[0]), str(key[1]), str(key[2]))
        state = str(run["run_state"].iloc[0])
        out.setdefault(cell, {}).setdefault(state, 0)
        out[cell][state] += 1
    return out


@dataclasses.dataclass(frozen=True)
class CellCurves:
    """The evaluation curves of a cell's finished runs on their common env steps."""

    env_steps: np.ndarray
    seeds: tuple[int, ...]
    values: np.ndarray
    """``values[seed, point]`` of the column read (success_rate or a diagnostic)."""


def cell_curves(results: pd.DataFrame, key: CellKey, column: str = "success_rate",
                ) -> CellCurves | None:
    """Curves of ``column`` for the finished runs of one cell, on the env steps every run
    evaluated at, with rows where the column is missing dropped (diagnostics start after
    the first update). None when no finished run has the column."""
    check_columns(results, (*REQUIRED_COLUMNS, column))
    done = _with_labels(results[results["run_state"] == DONE])
    task, method, level = key
    rows = done[(done["task"] == task) & (done["method"] == method)
                & (done["demo_level"] == level)].dropna(subset=[column])
    if rows.empty:
        return None
    by_seed = {int(seed): run.groupby("env_steps")[column].last()
               for seed, run in rows.groupby("seed", sort=True)}
    steps = sorted(set.intersection(*(set(series.index) for series in by_seed.values())))
    if not steps:
        return None
    values = np.array([[series[s] for s in steps] for series in by_seed.values()], dtype=float)
    return CellCurves(np.asarray(steps, dtype=np.int64), tuple(by_seed), values)


@dataclasses.dataclass(frozen=True)
class CellSummary:
    """A cell's metric: mean and IQM over its seeds with 95% bootstrap intervals."""

    cell: Cell
    mean: Interval
    iqm: Interval
    metric: str = "final_success"
    reached: int | None = None
    """Seeds that reached the threshold of a steps-to-threshold metric (else None)."""


def metric_key(metric: str) -> str:
    """The bootstrap generator's key of a metric (``final`` for final success, as before
    the other metrics existed, so its intervals did not move)."""
    return "final" if metric == "final_success" else metric


def summarize(cell: Cell, *, seed: int, reps: int, metric: str = "final_success",
              ) -> CellSummary:
    """Mean and IQM of a cell's metric over seeds, with percentile intervals of a
    bootstrap over its seeds (the cell is one stratum), each from its own generator keyed
    by the cell and metric, so a cell's interval does not depend on which other cells
    exist."""
    values = cell.values(metric)
    key = metric_key(metric)
    mean = interval_estimate([values], "mean", reps=reps,
                             rng=keyed_generator(seed, key, *cell.key, "mean"))
    iqm = interval_estimate([values], "iqm", reps=reps,
                            rng=keyed_generator(seed, key, *cell.key, "iqm"))
    censored = get_metric(metric).censored
    return CellSummary(cell, mean, iqm, metric, cell.reached(metric) if censored else None)
