"""The paper's tables: final success and learning speed by method x demo level, the
ablation, the convergence diagnostics at the end of training; each a :class:`Table`,
rendered to Markdown and LaTeX. Every table that compares takes its metric by name from
:mod:`benchmark.report.metrics`; :data:`TABLE_METRICS` are the ones the paper prints.

Tables are text built from numbers formatted with fixed precision, so the same results
table gives byte-identical files (a test checks it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from benchmark.report.cells import (
    NO_DEMOS,
    Cell,
    CellKey,
    CellSummary,
    cell_curves,
    level_sort_key,
    method_sort_key,
    summarize,
)
from benchmark.report.metrics import Metric, get_metric
from benchmark.report.stats import (
    Interval,
    difference_interval,
    iqm,
    keyed_generator,
    probability_of_improvement_interval,
)

NO_RUNS = "no runs"
NOT_PLANNED = "-"
SPEED_METRICS = ("auc", "steps_to_0.8")
"""The learning-speed metrics every comparison table prints beside final success."""
TABLE_METRICS = ("final_success", *SPEED_METRICS)
OFFLINE = "- (no env steps)"
"""A steps-to-threshold metric of a method that trains without env steps (bc)."""
ABLATION_CONTROLS: Mapping[str, str] = {
    "rail-no-vr": "variable reward (task reward and weight schedule; imitation reward only)",
    "rail-no-hc": "hindsight copy of the demonstrations",
    "rail-no-vr-no-hc": "variable reward and hindsight copy",
    "rail-fixed-w": "the weight schedule only (task reward kept, constant weight)",
    "rail-no-disc": "the discriminator (w = 0: HER and the demonstration copies)",
}
"""RAIL's controls, and what each removes from it."""
ONE_PART_PAIRS: tuple[tuple[str, str, str], ...] = (
    ("rail", "rail-no-hc", "hindsight copy"),
    ("rail-no-vr", "rail-no-vr-no-hc", "hindsight copy"),
    ("rail", "rail-fixed-w", "weight schedule"),
    ("rail-fixed-w", "rail-no-vr", "task reward"),
    ("rail-fixed-w", "rail-no-disc", "discriminator"),
)
"""(with, without, part): the pairs of RAIL variants that differ in one part only (a test
checks each against ``benchmark.methods.rail.parts_kept`` and that none is missing). Some
of RAIL's controls remove two parts at once (``rail-no-disc`` drops the discriminator and,
with it, the schedule of its weight); these pairs isolate one."""
DIAGNOSTICS: Mapping[str, str] = {
    "diag_d_expert": "D(demo)",
    "diag_d_agent": "D(agent)",
    "diag_imitation_weight": "imitation weight",
    "diag_critic_loss": "critic loss",
    "diag_discriminator_loss": "discriminator loss",
    "diag_q_mean": "Q mean",
    "diag_q_upper_bound": "Q bound",
}
"""The convergence diagnostics of the RAIL family, as labelled."""
RAIL_FAMILY_PREFIX = "rail"


@dataclasses.dataclass(frozen=True)
class Table:
    """A titled table of text cells, with notes printed under it."""

    title: str
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for row in self.rows:
            if len(row) != len(self.header):
                raise ValueError(f"table {self.title!r}: row {row} has {len(row)} cells for "
                                 f"{len(self.header)} columns")


# --- formatting --------------------------------------------------------------------------


def number(value: float, signed: bool = False) -> str:
    """Two decimals; no ``-0.00``."""
    value = 0.0 if round(value, 2) == 0 else value
    return f"{value:+.2f}" if signed else f"{value:.2f}"


def with_interval(interval: Interval, signed: bool = False) -> str:
    """``0.92 [0.85, 1.00]``: the estimate and its 95% interval."""
    return (f"{number(interval.point, signed)} [{number(interval.low, signed)}, "
            f"{number(interval.high, signed)}]")


def cell_interval(interval: Interval, runs: int) -> str:
    """:func:`with_interval`, except for a single seed, which has no spread to resample."""
    return with_interval(interval) if runs > 1 else f"{number(interval.point)} (1 seed: no CI)"


def difference_text(interval: Interval, runs_a: int, runs_b: int) -> str:
    """A signed difference with its interval, except where a side has a single seed: its
    resamples hold that seed fixed, so the interval would show only the other side's spread
    (with one seed on each, zero width), which reads as certainty."""
    if min(runs_a, runs_b) > 1:
        return with_interval(interval, signed=True)
    return f"{number(interval.point, signed=True)} (1 seed on a side: no CI)"


def _as_metric(metric: str | Metric) -> Metric:
    return get_metric(metric) if isinstance(metric, str) else metric


def steps_text(value: float, signed: bool = False) -> str:
    """Env steps as ``45k`` / ``1.20M`` (``+35k`` signed; no ``-0k``)."""
    size = abs(value)
    text = f"{size / 1e6:.2f}M" if size >= 1e6 else f"{size / 1e3:.0f}k"
    if text in ("0k", "0.00M"):
        return "+0k" if signed else "0k"
    sign = "-" if value < 0 else ("+" if signed else "")
    return sign + text


def metric_number(metric: str | Metric, value: float, signed: bool = False) -> str:
    """A metric's value in its unit: env steps for steps-to-threshold, else a rate."""
    return steps_text(value, signed) if _as_metric(metric).censored else number(value, signed)


def metric_interval(metric: str | Metric, interval: Interval, signed: bool = False) -> str:
    """:func:`with_interval` in the metric's unit."""
    return (f"{metric_number(metric, interval.point, signed)} "
            f"[{metric_number(metric, interval.low, signed)}, "
            f"{metric_number(metric, interval.high, signed)}]")


def summary_text(summary: CellSummary) -> str:
    """A cell's IQM [95% CI] in its metric's unit, with the seeds behind it; for a
    censored metric how many seeds reached the threshold, ``>budget`` where none did."""
    metric, runs = get_metric(summary.metric), summary.cell.runs
    if metric.censored and not summary.cell.budget_env_steps:
        return OFFLINE
    if metric.censored and summary.reached == 0:
        budget = summary.cell.budget_env_steps or 0
        return f">{steps_text(budget)} (0/{runs} reached)"
    text = (metric_interval(metric, summary.iqm) if runs > 1 else
            f"{metric_number(metric, summary.iqm.point)} (1 seed: no CI)")
    if metric.censored:
        return f"{text} ({summary.reached}/{runs} reached)"
    return text + (f" ({runs})" if runs > 1 else "")


def metric_heading(metric: str | Metric) -> str:
    """``auc (higher is better)``: the metric's name and sign convention."""
    metric = _as_metric(metric)
    return f"{metric.name} ({metric.sign_note})"


METRIC_NOTE = ("Metrics (`benchmark/report/metrics.py`): `final_success` = success of the "
               "final evaluation (100 test episodes at the budget); `auc` = area under the "
               "success curve over [0, budget] divided by the budget (trapezoid over the "
               "20-episode evaluations, the final evaluation as the point at the budget); "
               "`steps_to_0.8` = env steps of the first evaluation with success >= 0.8, a run "
               "that never reaches it counted at its budget (right-censored), so its IQM "
               "over seeds is that of min(T, budget) (with 3 seeds, the restricted mean), "
               "printed with how many seeds reached it and as `>budget` where none did; "
               "lower is better. `success_at_50k` = success of the last evaluation at or "
               "before 50k env steps.")


def demos_label(level: str, demo_success: float | None) -> str:
    if level == NO_DEMOS:
        return "none"
    return level if demo_success is None else f"{level} ({number(demo_success)})"


def _markdown_cell(text: str) -> str:
    return text.replace("|", "\\|")


def to_markdown(table: Table) -> str:
    """A ``###`` heading, a pipe table, then its notes as paragraphs."""
    lines = [f"### {table.title}", "",
             "| " + " | ".join(map(_markdown_cell, table.header)) + " |",
             "|" + "---|" * len(table.header)]
    lines += ["| " + " | ".join(map(_markdown_cell, row)) + " |" for row in table.rows]
    for note in table.notes:
        lines += ["", note]
    return "\n".join(lines) + "\n"


_LATEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                  "^": r"\textasciicircum{}", "`": "", "−": "-", "≥": r"$\geq$",
                  "≤": r"$\leq$", "×": r"$\times$"}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_ESCAPES.get(char, char) for char in text)


def to_latex(table: Table) -> str:
    """A ``table`` float with a booktabs ``tabular`` (``\\usepackage{booktabs}``) and the
    notes in small type under it."""
    columns = "l" * len(table.header)
    lines = [r"\begin{table}[t]", r"\centering", r"\small",
             rf"\caption{{{latex_escape(table.title)}}}",
             rf"\begin{{tabular}}{{{columns}}}", r"\toprule",
             " & ".join(latex_escape(cell) for cell in table.header) + r" \\", r"\midrule"]
    lines += [" & ".join(latex_escape(cell) for cell in row) + r" \\" for row in table.rows]
    lines += [r"\bottomrule", r"\end{tabular}"]
    lines += [rf"\par\smallskip\footnotesize {latex_escape(note)}" for note in table.notes]
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


# --- final success -------------------------------------------------------------------------


def summaries(cells: Mapping[CellKey, Cell], *, seed: int, reps: int,
              metric: str = "final_success") -> dict[CellKey, CellSummary]:
    """:func:`benchmark.report.cells.summarize` of every cell, for one metric."""
    return {key: summarize(cell, seed=seed, reps=reps, metric=metric)
            for key, cell in cells.items()}


def _budget(cells: Sequence[Cell]) -> str:
    budgets = sorted({c.budget_env_steps for c in cells if c.budget_env_steps is not None})
    return ", ".join(str(b) for b in budgets) or "-"


def _matrix_rows(task: str, keys: Sequence[CellKey], methods: Sequence[str],
                 levels: Sequence[str], summary: Mapping[CellKey, CellSummary],
                 ) -> tuple[tuple[str, ...], ...]:
    rows = []
    for method in methods:
        row = [method]
        for level in levels:
            key = (task, method, level)
            if key not in keys:
                row.append(NOT_PLANNED)
            elif key not in summary:
                row.append(NO_RUNS)
            else:
                row.append(summary_text(summary[key]))
        rows.append(tuple(row))
    return tuple(rows)


def final_success_tables(task: str, grid: Sequence[CellKey],
                         summary: Mapping[CellKey, CellSummary],
                         unfinished: Mapping[CellKey, Mapping[str, int]],
                         demo_success: Mapping[tuple[str, str], float] | None = None,
                         speed: Mapping[str, Mapping[CellKey, CellSummary]] | None = None,
                         ) -> list[Table]:
    """For one task: the method x level matrix of final success IQM [95% CI] (seeds), one
    such matrix per learning-speed metric of ``speed`` (metric -> summaries), and the long
    table with the mean, the IQM and every seed's final success (and, with ``speed``, every
    seed's value of each speed metric). Planned cells without finished runs print
    ``no runs``. ``demo_success``: (task, level) -> the demonstrations' measured success
    (default: what the finished runs record)."""
    speed = dict(speed or {})
    keys = [key for key in grid if key[0] == task]
    methods = sorted({m for _, m, _ in keys}, key=method_sort_key)
    levels = sorted({lv for _, _, lv in keys}, key=level_sort_key)
    recorded = {(k[0], k[2]): s.cell.demo_success for k, s in summary.items()
                if s.cell.demo_success is not None}
    known = {**recorded, **(demo_success or {})}
    demo_of = {lv: known.get((task, lv)) for lv in levels}
    matrix_header = ("method", *(demos_label(lv, demo_of[lv]) for lv in levels))

    long_rows = []
    for key in keys:
        _, method, level = key
        if key in summary:
            s = summary[key]
            per_seed = [", ".join(metric_number(name, v) for v in s.cell.values(name))
                        for name in speed]
            long_rows.append((method, demos_label(level, s.cell.demo_success),
                              _budget([s.cell]), str(s.cell.runs),
                              cell_interval(s.mean, s.cell.runs),
                              cell_interval(s.iqm, s.cell.runs),
                              ", ".join(number(v) for v in s.cell.finals), *per_seed))
        else:
            long_rows.append((method, demos_label(level, demo_of.get(level)), "-", "0", NO_RUNS,
                              NO_RUNS, "", *([""] * len(speed))))
    notes = [f"`{NOT_PLANNED}`: the method was not run and is not planned at that level; "
             f"`{NO_RUNS}`: planned (or run) but no run finished. Levels: the demonstrations' "
             "quality, with their measured success in parentheses; `none`: the method uses "
             "no demonstrations."]
    left_out = [f"{m}/{lv}: " + ", ".join(f"{n} {state}" for state, n in sorted(s.items()))
                for (t, m, lv), s in sorted(unfinished.items()) if t == task]
    if left_out:
        notes.append("Unfinished runs left out: " + "; ".join(left_out) + ".")
    tables = [Table(f"{task}: final success, IQM [95% CI] (seeds), method x demonstrations",
                    matrix_header, _matrix_rows(task, keys, methods, levels, summary),
                    tuple(notes))]
    for name, metric_summary in speed.items():
        tables.append(Table(f"{task}: {metric_heading(name)}, IQM [95% CI], method x "
                            "demonstrations", matrix_header,
                            _matrix_rows(task, keys, methods, levels, metric_summary),
                            (METRIC_NOTE,)))
    tables.append(Table(f"{task}: final success per method and demonstrations",
                        ("method", "demos (demonstrator's success)", "env steps", "seeds",
                         "mean [95% CI]", "IQM [95% CI]", "final success per seed",
                         *(f"{name} per seed" for name in speed)),
                        tuple(long_rows)))
    return tables


# --- ablation ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Method X against Y over the cells where both have finished runs, on one metric."""

    method: str
    control: str
    cells: tuple[tuple[Cell, Cell], ...]
    """(X's cell, Y's cell) per common task x level, in grid order."""
    iqm_difference: Interval | None
    """The IQM difference in X's favour over the cells (strata), None without common cells:
    IQM(X) - IQM(Y) for a metric where higher is better, IQM(Y) - IQM(X) where lower is
    (env steps X saves), so a positive difference always favours X."""
    improvement: Interval | None
    """P(X better than Y) averaged over the cells, None without common cells."""
    metric: str = "final_success"
    control_metric: str | None = None
    """Y's metric when it differs from X's (e.g. GAIL's success at rail's budget)."""

    @property
    def min_seeds(self) -> int:
        return min((min(x.runs, y.runs) for x, y in self.cells), default=0)

    def cells_text(self) -> str:
        return ", ".join(f"{x.task}/{x.level} ({x.runs} v {y.runs} seeds)"
                         for x, y in self.cells) or "none"

    def values(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """X's and Y's per-seed values per common cell, in the metrics' own units."""
        return ([a.values(self.metric) for a, _ in self.cells],
                [b.values(self.control_metric or self.metric) for _, b in self.cells])

    def difference_text(self) -> str:
        """``IQM rail - X`` (or ``X - rail`` for a lower-is-better metric)."""
        if get_metric(self.metric).higher_is_better:
            return f"IQM {self.method} - {self.control}"
        return f"IQM {self.control} - {self.method}"


def compare(cells: Mapping[CellKey, Cell], method: str, control: str, *, seed: int,
            reps: int, task: str | None = None, level: str | None = None,
            metric: str = "final_success", control_metric: str | None = None) -> Comparison:
    """X = ``method`` against Y = ``control`` on every (task, level) where both have
    finished runs (optionally one task / level), on ``metric`` (Y on ``control_metric``
    when given): the IQM difference in X's favour with its stratified-bootstrap interval
    (strata = task x level, X and Y resampled independently) and the probability of
    improvement with its interval. A lower-is-better metric is compared on its negated
    values, so the difference is Y - X and P is P(X < Y)."""
    pairs = []
    for key, cell in cells.items():
        t, m, lv = key
        other = cells.get((t, control, lv))
        if (m == method and other is not None and (task is None or t == task)
                and (level is None or lv == level)):
            pairs.append((cell, other))
    if not pairs:
        return Comparison(method, control, (), None, None, metric, control_metric)
    sign = 1.0 if get_metric(metric).higher_is_better else -1.0
    x = [sign * a.values(metric) for a, _ in pairs]
    y = [sign * b.values(control_metric or metric) for _, b in pairs]
    label = ",".join(f"{a.task}/{a.level}" for a, _ in pairs)
    keys = () if metric == "final_success" and control_metric is None else (
        metric, control_metric or metric)
    difference = difference_interval(x, y, "iqm", reps=reps,
                                     rng=keyed_generator(seed, "iqm-diff", method, control,
                                                         label, *keys))
    improvement = probability_of_improvement_interval(
        x, y, reps=reps, rng=keyed_generator(seed, "poi", method, control, label, *keys))
    return Comparison(method, control, tuple(pairs), difference, improvement, metric,
                      control_metric)


def _comparison_rows(task: str, cells: Mapping[CellKey, Cell],
                     summary: Mapping[CellKey, CellSummary], method: str, control: str,
                     *, seed: int, reps: int, metric: str = "final_success",
                     ) -> list[tuple[str, ...]]:
    """``method`` against ``control`` on one task and metric, a row per demo level of
    ``method`` and one over all of them (with several): metric, demos, seeds, both IQMs,
    the IQM difference in ``method``'s favour and P(method better), each with its 95%
    interval; a side without runs prints ``no runs``."""
    levels = sorted({lv for t, m, lv in cells if t == task and m == method},
                    key=level_sort_key)
    if not levels:
        return [(metric, "-", "-", NO_RUNS, "-", "-", "-")]
    rows = []
    for level in [*levels, *([None] if len(levels) > 1 else [])]:
        comparison = compare(cells, method, control, seed=seed, reps=reps, task=task,
                             level=level, metric=metric)
        demos = "all levels" if level is None else level
        if comparison.iqm_difference is None or comparison.improvement is None:
            own = cells.get((task, method, level)) if level is not None else None
            rows.append((metric, demos, f"{own.runs} v 0" if own else "-",
                         metric_number(metric, iqm([own.values(metric)])) if own else "-",
                         NO_RUNS, "-", "-"))
            continue
        xs, ys = comparison.values()
        seeds = " + ".join(f"{a.runs} v {b.runs}" for a, b in comparison.cells)
        rows.append((metric, demos, seeds, metric_number(metric, iqm(xs)),
                     metric_number(metric, iqm(ys)),
                     metric_interval(metric, comparison.iqm_difference, signed=True),
                     with_interval(comparison.improvement)))
    return rows


_INTERVAL_NOTE = (
    "IQM over seeds (and, for `all levels`, over the levels where both have runs, pooled); "
    "intervals: 95% percentile intervals of a stratified bootstrap (strata = demo levels; "
    "the two methods' runs resampled independently). A side with a single seed per level "
    "has nothing to resample: the interval then shows the other side's spread only, and no "
    "claim rests on it (the claims need 3 seeds per cell). Sign convention: a positive "
    "difference favours the first method (for `steps_to_0.8`, lower is better, so the "
    "difference is control - method: the env steps the first method saves), and P(... "
    "better) counts a lower `steps_to_0.8` as better.")


def ablation_table(task: str, cells: Mapping[CellKey, Cell],
                   summary: Mapping[CellKey, CellSummary], *, seed: int, reps: int,
                   method: str = "rail", metrics: Sequence[str] = TABLE_METRICS) -> Table:
    """``method`` against each of :data:`ABLATION_CONTROLS` on one task, per metric of
    ``metrics`` and per demo level of ``method`` and over all of them: IQMs, the IQM
    difference and P(method better), with 95% intervals; a control without runs prints
    ``no runs``."""
    header = ("control", "removes", "metric", "demos", f"seeds ({method} v control)",
              f"IQM {method}", "IQM control",
              f"IQM difference in {method}'s favour [95% CI]",
              f"P({method} better) [95% CI]")
    rows = [(control, removes, *row)
            for control, removes in ABLATION_CONTROLS.items()
            for metric in metrics
            for row in _comparison_rows(task, cells, summary, method, control, seed=seed,
                                        reps=reps, metric=metric)]
    notes = (_INTERVAL_NOTE + f" P({method} better): the probability that a {method} "
             "run beats a control run at the same level, ties counting one half, averaged "
             "over levels.", METRIC_NOTE)
    return Table(f"{task}: ablation of {method}", header, tuple(rows), notes)


def one_part_table(task: str, cells: Mapping[CellKey, Cell],
                   summary: Mapping[CellKey, CellSummary], *, seed: int,
                   reps: int, metrics: Sequence[str] = TABLE_METRICS) -> Table:
    """Each of :data:`ONE_PART_PAIRS` on one task: the variant with the part against the
    variant without it, per metric, laid out as :func:`ablation_table`."""
    header = ("part", "with", "without", "metric", "demos", "seeds (with v without)",
              "IQM with", "IQM without", "IQM difference in with's favour [95% CI]",
              "P(with better) [95% CI]")
    rows = [(part, with_, without, *row)
            for with_, without, part in ONE_PART_PAIRS
            for metric in metrics
            for row in _comparison_rows(task, cells, summary, with_, without, seed=seed,
                                        reps=reps, metric=metric)]
    notes = ("Each pair differs in the one part named, by its effect on training: "
             "`rail-fixed-w` v `rail-no-vr` adds the task reward to a fixed-weight imitation "
             "reward; `rail-fixed-w` v `rail-no-disc` adds the fixed-weight imitation reward "
             "to the task reward.",
             _INTERVAL_NOTE + " P(with better): the probability that a run with the part "
             "beats one without it at the same level, ties counting one half, averaged over "
             "levels.", METRIC_NOTE)
    return Table(f"{task}: one part at a time", header, tuple(rows), notes)


# --- convergence diagnostics -----------------------------------------------------------------


def diagnostics_table(task: str, results: pd.DataFrame, grid: Sequence[CellKey]) -> Table:
    """The RAIL family's diagnostics at the last evaluation of each finished run: mean over
    seeds, and the range over seeds."""
    columns = [c for c in DIAGNOSTICS if c in results.columns]
    header = ("method", "demos", "seeds", "env steps", *(DIAGNOSTICS[c] for c in columns))
    rows = []
    for key in grid:
        t, method, level = key
        if t != task or not method.startswith(RAIL_FAMILY_PREFIX):
            continue
        values, seeds, steps = [], "0", "-"
        for column in columns:
            curves = cell_curves(results, key, column)
            if curves is None:
                values.append("-")
                continue
            last = curves.values[:, -1]
            seeds, steps = str(len(curves.seeds)), str(int(curves.env_steps[-1]))
            values.append(f"{last.mean():.3g} ({np.min(last):.3g} to {np.max(last):.3g})")
        if all(v == "-" for v in values):
            values = [NO_RUNS] * len(columns)
        rows.append((method, level, seeds, steps, *values))
    notes = ["Mean over seeds at the last evaluation (range over seeds). D: the "
             "discriminator's output (probability of 'demonstration') on demonstration and "
             "agent transitions; the imitation weight w of the variable reward."]
    if "diag_q_upper_bound" not in results.columns:
        notes.append("No run records a Q bound (`diag_q_upper_bound`), so Q is not checked "
                     "against one.")
    return Table(f"{task}: convergence diagnostics of the RAIL family at the end of training",
                 header, tuple(rows), tuple(notes))


# --- ablation summary ----------------------------------------------------------------------


def ablation_summary_table(cells: Mapping[CellKey, Cell], tasks: Sequence[str], *, seed: int,
                           reps: int, method: str = "rail",
                           metrics: Sequence[str] = TABLE_METRICS) -> Table:
    """Per control and task, over the levels both ran: the IQM difference in ``method``'s
    favour on each metric (the `all levels` rows of :func:`ablation_table`, same draws)."""
    header = ("control", "removes", *(f"{task}: {metric}" for task in tasks
                                      for metric in metrics))
    rows = []
    for control, removes in ABLATION_CONTROLS.items():
        row = [control, removes]
        for task in tasks:
            for metric in metrics:
                comparison = compare(cells, method, control, seed=seed, reps=reps, task=task,
                                     metric=metric)
                row.append(NO_RUNS if comparison.iqm_difference is None else
                           metric_interval(metric, comparison.iqm_difference, signed=True))
        rows.append(tuple(row))
    notes = (f"IQM difference in {method}'s favour [95% CI] over the demo levels both ran "
             f"(the `all levels` rows of `paper/tables/ablation_<task>.md`, which also give "
             f"each level, the seeds and P({method} better)). Positive favours {method}; for "
             "`steps_to_0.8` it is the env steps it saves.", METRIC_NOTE)
    return Table(f"What each part of {method} does: {method} against each control",
                 header, tuple(rows), notes)
