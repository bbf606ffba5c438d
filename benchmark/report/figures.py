"""The paper's figures: learning curves, robustness to demonstration quality, convergence
diagnostics; PNG and PDF, seaborn's style over matplotlib.

Rendering is pinned so that a rerun gives the same bytes where the backends allow it:
fixed rcParams (font, sizes, DPI), no date or software version in the files' metadata,
and every band drawn from a generator keyed by what it shows.
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from benchmark.common.fileio import atomic_write_bytes
from benchmark.report.cells import (
    NO_DEMOS,
    Cell,
    CellKey,
    CellSummary,
    cell_curves,
    level_sort_key,
    method_sort_key,
)
from benchmark.report.stats import DEFAULT_PROFILE_REPS, curve_interval, iqm, keyed_generator
from benchmark.report.tables import DIAGNOSTICS, RAIL_FAMILY_PREFIX

RC_PARAMS: Mapping[str, Any] = {
    "font.family": "DejaVu Sans",  # ships with matplotlib: the same glyphs everywhere
    "font.size": 8.0,
    "axes.titlesize": 8.5,
    "axes.labelsize": 8.0,
    "legend.fontsize": 6.5,
    "xtick.labelsize": 7.0,
    "ytick.labelsize": 7.0,
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "pdf.fonttype": 42,
    "svg.hashsalt": "railbench",
    "path.simplify": False,
}
PNG_METADATA = {"Software": None}
PDF_METADATA = {"Creator": None, "Producer": None, "CreationDate": None}
LEVEL_STYLES = {"expert": "-", "good": "-.", "medium": ":", "poor": "--", NO_DEMOS: "-"}
DIAGNOSTIC_PANELS = ("diag_d_expert", "diag_d_agent", "diag_imitation_weight",
                     "diag_critic_loss", "diag_discriminator_loss", "diag_q_mean")


@contextmanager
def _style() -> Iterator[Any]:
    """seaborn's whitegrid theme and our rcParams, for the figures drawn inside only (the
    global rcParams are left as they were)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    with sns.axes_style("whitegrid"), sns.plotting_context("paper"), plt.rc_context(
            dict(RC_PARAMS)):
        yield plt


def method_colors(methods: Sequence[str]) -> dict[str, tuple[float, float, float]]:
    """One colour per method, the same in every figure of a run (by method order)."""
    import seaborn as sns

    ordered = sorted(set(methods), key=method_sort_key)
    palette = sns.color_palette("colorblind", max(len(ordered), 1))
    return {method: tuple(palette[i % len(palette)]) for i, method in enumerate(ordered)}


def save_figure(figure: Any, stem: Path) -> list[Path]:
    """``stem.png`` and ``stem.pdf``, written atomically, without dates or versions."""
    paths = []
    for suffix, metadata in ((".png", PNG_METADATA), (".pdf", PDF_METADATA)):
        buffer = io.BytesIO()
        figure.savefig(buffer, format=suffix[1:], metadata=metadata)
        paths.append(atomic_write_bytes(stem.with_suffix(suffix), buffer.getvalue()))
    return paths


def _steps_formatter(value: float, _position: int) -> str:
    if abs(value) >= 1e6:
        return f"{value / 1e6:g}M"
    if abs(value) >= 1e3:
        return f"{value / 1e3:g}k"
    return f"{value:g}"


def _format_axis(axis: Any) -> None:
    from matplotlib.ticker import FuncFormatter

    axis.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))


def _legend_below(figure: Any, legend: Mapping[str, Any], *, columns: int,
                  row_height: float) -> None:
    """One legend for the whole figure under its panels, the panels laid out above it (and
    under the figure's title, which ``tight_layout`` makes room for)."""
    if legend:
        figure.legend(list(legend.values()), list(legend), loc="lower center",
                      ncol=min(len(legend), columns), frameon=False)
    rows_of_legend = -(-len(legend) // columns)
    figure.tight_layout(rect=(0, min(0.3, row_height * rows_of_legend + 0.01), 1, 1))


def _save_and_close(plt: Any, figure: Any, out_stem: Path) -> list[Path]:
    paths = save_figure(figure, out_stem)
    plt.close(figure)
    return paths


def _suptitle(figure: Any, text: str) -> None:
    """``text`` as the figure's title, wrapped to the figure's width."""
    width, _ = figure.get_size_inches()
    figure.suptitle(textwrap.fill(text, width=max(40, int(width * 72 / 4.6))), fontsize=8.5)


def _and(items: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} and {items[-1]}"


def _lone_method_notes(methods_at: Mapping[str, set[str]]) -> dict[str, str]:
    """Per demo level at which one method alone trained with env steps while another level
    of the same comparison holds several: a note saying so, and where the others ran (so a
    panel with rail alone does not read as a figure with the other curves missing)."""
    if max((len(methods) for methods in methods_at.values()), default=0) < 2:
        return {}
    notes = {}
    for level, methods in methods_at.items():
        if len(methods) != 1:
            continue
        (only,) = methods
        others = set().union(*methods_at.values()) - methods
        where = sorted({lv for lv, ms in methods_at.items() if ms & others}, key=level_sort_key)
        count = (f"other {len(others)} such methods" if len(others) > 1
                 else f"other one, {next(iter(others))},")
        notes[level] = (f"only {only} trained with env steps\nat {level} demos: the {count}\n"
                        f"ran at {_and(where)} demos only")
    return notes


def _panel_note(axis: Any, text: str) -> Any:
    """A boxed note inside a panel, right of centre and under the curves' plateau."""
    return axis.text(0.97, 0.38, text, transform=axis.transAxes, ha="right", va="center",
                     fontsize=6.0, color="0.2", zorder=5,
                     bbox={"boxstyle": "round,pad=0.3", "facecolor": "white", "alpha": 0.9,
                           "edgecolor": "0.6", "linewidth": 0.5})


# --- learning curves ---------------------------------------------------------------------


SEED_LABEL_GAP = 0.055
"""Least vertical distance between two seed-count labels of one panel, in success units
(a panel's y axis spans 1.06 of them in about 2 inches; a label is 5.5 points tall)."""
SUCCESS_LIMITS = (-0.03, 1.03)


def _seeds(count: int) -> str:
    return f"{count} seed{'s' if count != 1 else ''}"


def spread_labels(positions: Sequence[float], gap: float, low: float = -np.inf,
                  high: float = np.inf) -> list[float]:
    """Positions for labels wanted at ``positions`` (same order) such that no two are closer
    than ``gap`` and their order is kept (ties in the order given): labels that would
    crowd form a run ``gap`` apart centred on their wanted positions' mean, moved inside
    [low, high] where it fits."""
    order = sorted(range(len(positions)), key=lambda i: (positions[i], i))
    groups: list[tuple[list[float], float]] = []  # (wanted positions, start of the run)
    for index in order:
        wanted, start = [float(positions[index])], float(positions[index])
        while True:
            span = gap * (len(wanted) - 1)
            start = max(low, min(start, high - span)) if span <= high - low else low
            if not groups or groups[-1][1] + gap * len(groups[-1][0]) <= start + 1e-12:
                break
            previous, _ = groups.pop()
            wanted = previous + wanted
            start = float(np.mean(wanted)) - gap * (len(wanted) - 1) / 2
        groups.append((wanted, start))
    placed = [start + gap * k for wanted, start in groups for k in range(len(wanted))]
    out = [0.0] * len(positions)
    for index, position in zip(order, placed, strict=True):
        out[index] = position
    return out


def _seed_labels(figure: Any, axis: Any, ends: Sequence[tuple[float, float, str, Any]]) -> None:
    """Each curve's seed count just right of its end ``(x, y, text, colour)``, spread
    vertically (:func:`spread_labels`) so that no two overlap."""
    from matplotlib.transforms import offset_copy

    shifted = offset_copy(axis.transData, fig=figure, x=2, y=0, units="points")
    ys = spread_labels([y for _, y, _, _ in ends], SEED_LABEL_GAP, *SUCCESS_LIMITS)
    for (x, _, text, color), y in zip(ends, ys, strict=True):
        axis.text(x, y, text, transform=shifted, fontsize=5.5, color=color, va="center",
                  ha="left", gid="seed-label")


def _build_learning_curves(plt: Any, task: str, results: pd.DataFrame,
                           cells: Mapping[CellKey, Cell], *, seed: int,
                           reps: int = DEFAULT_PROFILE_REPS) -> Any:
    """:func:`learning_curves_figure`'s figure (drawn inside :func:`_style`)."""
    own = {key: cell for key, cell in cells.items() if key[0] == task}
    trained = {k: c for k, c in own.items() if (c.budget_env_steps or 0) > 0}
    untrained = {k: c for k, c in own.items() if (c.budget_env_steps or 0) == 0}
    budgets = sorted({c.budget_env_steps or 0 for c in trained.values()})
    panels: dict[int, list[str]] = {}
    notes: dict[int, dict[str, str]] = {}
    for budget in budgets:
        levels = {k[2] for k, c in trained.items() if c.budget_env_steps == budget}
        panels[budget] = sorted(levels - {NO_DEMOS}, key=level_sort_key) or [NO_DEMOS]
        notes[budget] = _lone_method_notes({level: {
            k[1] for k, c in trained.items() if c.budget_env_steps == budget and k[2] == level}
            for level in levels - {NO_DEMOS}})
    if not panels:  # only methods without env steps: one panel of their levels' lines
        panels = {0: sorted({k[2] for k in untrained}, key=level_sort_key)[:1] or [NO_DEMOS]}
    columns = sorted({lv for levels in panels.values() for lv in levels}, key=level_sort_key)
    colors = method_colors([m for _, m, _ in own])
    demo_of = {k[2]: c.demo_success for k, c in own.items() if c.demo_success is not None}
    figure, axes = plt.subplots(len(panels), len(columns), squeeze=False,
                                figsize=(3.6 * len(columns), 2.7 * len(panels) + 1.2))
    legend: dict[str, Any] = {}
    for row, (budget, levels) in enumerate(panels.items()):
        for column, level in enumerate(columns):
            axis = axes[row][column]
            if level not in levels:
                axis.axis("off")
                continue
            panel = [k for k, c in trained.items() if c.budget_env_steps == budget
                     and k[2] in (level, NO_DEMOS)]
            ends = []
            for key in sorted(panel, key=lambda k: method_sort_key(k[1])):
                curves = cell_curves(results, key)
                if curves is None:
                    continue
                band = curve_interval(curves.values, "iqm", reps=reps,
                                      rng=keyed_generator(seed, "curve", *key))
                color = colors[key[1]]
                no_demos = " (no demos)" if key[2] == NO_DEMOS else ""
                line, = axis.plot(curves.env_steps, band.point, color=color, linewidth=1.2)
                axis.fill_between(curves.env_steps, band.low, band.high, color=color,
                                  alpha=0.2, linewidth=0)
                legend.setdefault(f"{key[1]}{no_demos}", line)
                ends.append((curves.env_steps[-1], band.point[-1], _seeds(len(curves.seeds)),
                             color))
            _seed_labels(figure, axis, ends)
            for key, cell in sorted(untrained.items(), key=lambda kc: method_sort_key(kc[0][1])):
                if key[2] in (level, NO_DEMOS):
                    line = axis.axhline(iqm([cell.finals]), color=colors[key[1]],
                                        linestyle=":", linewidth=1.5)
                    legend.setdefault(f"{key[1]} (no env steps: final IQM)", line)
            demo = demo_of.get(level)
            if demo is not None:
                line = axis.axhline(demo, color="0.4", linestyle="--", linewidth=0.9)
                legend.setdefault("demonstrations' own success", line)
            if level in notes.get(budget, {}):
                _panel_note(axis, notes[budget][level])
            axis.set_ylim(*SUCCESS_LIMITS)
            axis.set_xlim(0, budget or 1)
            _format_axis(axis)
            demos = ("no demos" if level == NO_DEMOS else f"{level} demos"
                     + (f" ({demo:.2f} success)" if demo is not None else ""))
            axis.set_title(f"{task}, {demos}, {_steps_formatter(budget, 0)} env steps")
            axis.set_xlabel("env steps")
            axis.set_ylabel("success rate, IQM over seeds (95% CI)")
    _suptitle(figure, (
        f"{task}: learning curves. Every method over its own whole env-step budget (a row "
        "per budget), all methods of a demo level in one panel; line: IQM over seeds, band: "
        "its 95% CI, seed count at each curve's end. (The sample-efficiency figure instead "
        "cuts every method at rail's budget and shows RAIL's ablations apart from the "
        "baselines.)"))
    _legend_below(figure, legend, columns=4, row_height=0.035)
    return figure


def learning_curves_figure(task: str, results: pd.DataFrame, cells: Mapping[CellKey, Cell],
                           out_stem: Path, *, seed: int,
                           reps: int = DEFAULT_PROFILE_REPS) -> list[Path]:
    """Success against env steps, a panel per env-step budget (rows) and demo level
    (columns) that some method trained at: IQM over seeds with its 95% pointwise band (a
    bootstrap over whole curves), each curve's seed count at its end (spread so that none
    overlap). Methods without demos appear in every panel of their budget; methods without
    env steps (bc) are dotted horizontal lines at their IQM; the dashed grey line is the
    demonstrations' own success; a panel where one method alone trained says so."""
    with _style() as plt:
        figure = _build_learning_curves(plt, task, results, cells, seed=seed, reps=reps)
        return _save_and_close(plt, figure, out_stem)


# --- sample efficiency ------------------------------------------------------------------


def _build_sample_efficiency(plt: Any, task: str, results: pd.DataFrame,
                             cells: Mapping[CellKey, Cell], *, seed: int,
                             reps: int = DEFAULT_PROFILE_REPS) -> Any | None:
    """:func:`sample_efficiency_figure`'s figure (drawn inside :func:`_style`), None without
    a rail run."""
    own = {key: cell for key, cell in cells.items() if key[0] == task}
    rail_budget = max((c.budget_env_steps or 0 for k, c in own.items()
                       if k[1] == RAIL_FAMILY_PREFIX), default=0)
    if not rail_budget:
        return None
    compared = {k[2] for k in own if k[1] != RAIL_FAMILY_PREFIX and k[2] != NO_DEMOS}
    levels = sorted(compared or {k[2] for k in own if k[1] == RAIL_FAMILY_PREFIX},
                    key=level_sort_key)
    family = [m for m in {k[1] for k in own} if m.startswith(RAIL_FAMILY_PREFIX)]
    baselines = [RAIL_FAMILY_PREFIX] + [m for m in {k[1] for k in own} if m not in family]
    rows = (("RAIL and its ablations", sorted(family, key=method_sort_key)),
            ("rail and the baselines", sorted(set(baselines), key=method_sort_key)))
    colors = method_colors([m for _, m, _ in own])
    demo_of = {k[2]: c.demo_success for k, c in own.items() if c.demo_success is not None}
    notes = _lone_method_notes({level: {k[1] for k, c in own.items() if k[2] == level
                                        and (c.budget_env_steps or 0) > 0}
                                for level in levels if level != NO_DEMOS})
    longer = sorted({k[1] for k, c in own.items() if (c.budget_env_steps or 0) > rail_budget},
                    key=method_sort_key)
    figure, axes = plt.subplots(2, len(levels), squeeze=False,
                                figsize=(3.6 * len(levels), 6.2))
    legend: dict[str, Any] = {}
    for row, (label, methods) in enumerate(rows):
        for column, level in enumerate(levels):
            axis = axes[row][column]
            for method in methods:
                key = (task, method, level) if (task, method, level) in own else (
                    task, method, NO_DEMOS)
                cell = own.get(key)
                if cell is None:
                    continue
                if not cell.budget_env_steps:
                    line = axis.axhline(iqm([cell.finals]), color=colors[method],
                                        linestyle=":", linewidth=1.5)
                    legend.setdefault(f"{method} (no env steps)", line)
                    continue
                curves = cell_curves(results, key)
                if curves is None:
                    continue
                keep = curves.env_steps <= rail_budget
                band = curve_interval(curves.values[:, keep], "iqm", reps=reps,
                                      rng=keyed_generator(seed, "efficiency", *key))
                steps = curves.env_steps[keep]
                line, = axis.plot(steps, band.point, color=colors[method], linewidth=1.2)
                axis.fill_between(steps, band.low, band.high, color=colors[method],
                                  alpha=0.18, linewidth=0)
                suffix = " (no demos)" if key[2] == NO_DEMOS else ""
                legend.setdefault(f"{method}{suffix}", line)
            demo = demo_of.get(level)
            if demo is not None:
                line = axis.axhline(demo, color="0.4", linestyle="--", linewidth=0.9)
                legend.setdefault("demonstrations' own success", line)
            if level in notes:
                _panel_note(axis, notes[level])
            axis.set_ylim(*SUCCESS_LIMITS)
            axis.set_xlim(0, rail_budget)
            _format_axis(axis)
            axis.set_title(f"{task}, {level} demos: {label}")
            axis.set_xlabel("env steps")
            axis.set_ylabel("success, IQM over seeds (95% CI)")
    budget = _steps_formatter(rail_budget, 0)
    cut = (f" ({_and(longer)}, trained longer, cut there)" if longer else "")
    _suptitle(figure, (
        f"{task}: sample efficiency at equal env steps. Every method on rail's "
        f"{budget}-env-step axis{cut}; top row: RAIL v its ablations, bottom row: rail v the "
        "baselines; line: IQM over seeds, band: its 95% CI. (The learning-curves figure "
        "instead shows every method over its own whole budget, all methods in one panel, "
        "with seed counts.)"))
    _legend_below(figure, legend, columns=5, row_height=0.03)
    return figure


def sample_efficiency_figure(task: str, results: pd.DataFrame, cells: Mapping[CellKey, Cell],
                             out_stem: Path, *, seed: int,
                             reps: int = DEFAULT_PROFILE_REPS) -> list[Path]:
    """rliable's sample-efficiency curve: IQM success over seeds against env steps with a
    95% pointwise bootstrap band, a column per demo level at which a RAIL control or a
    baseline ran, the RAIL family in the top row and the baselines (with rail for
    reference) in the bottom one, all on rail's env-step axis (methods with a longer budget,
    gail, are cut there: the comparison at equal env steps); bc (no env steps) is a dotted
    line at its IQM; a column where one method alone trained says so."""
    with _style() as plt:
        figure = _build_sample_efficiency(plt, task, results, cells, seed=seed, reps=reps)
        return [] if figure is None else _save_and_close(plt, figure, out_stem)


# --- interval estimates -----------------------------------------------------------------


def _iqm_is_censored(runs: int, reached: int) -> bool:
    """Whether a cell's IQM of a steps-to-threshold metric holds a censored run: those
    score the budget, the largest value, so they are cut first, ``int(runs / 4)`` of them
    (:func:`benchmark.report.stats.iqm`); any more make the IQM a lower bound."""
    return runs - reached > int(0.25 * runs)


def _build_metric_intervals(plt: Any, task: str, cells: Mapping[CellKey, Cell],
                            summaries_by_metric: Mapping[str, Mapping[CellKey, CellSummary]],
                            ) -> Any:
    """:func:`metric_intervals_figure`'s figure (drawn inside :func:`_style`)."""
    from matplotlib.lines import Line2D
    from matplotlib.transforms import blended_transform_factory, offset_copy

    from benchmark.report.metrics import get_metric

    keys = sorted((k for k in cells if k[0] == task),
                  key=lambda k: (method_sort_key(k[1]), level_sort_key(k[2])))
    colors = method_colors([k[1] for k in keys])
    rail_budget = max((c.budget_env_steps or 0 for k, c in cells.items()
                       if k[0] == task and k[1] == RAIL_FAMILY_PREFIX), default=0)
    offline = sorted({k[1] for k in keys if cells[k].budget_env_steps == 0}, key=method_sort_key)
    metrics = [get_metric(name) for name in summaries_by_metric]
    # the metrics whose value for an offline method is its one evaluation, not what it
    # measures for the others (an area under a curve over training)
    hollow = [m.name for m in metrics if not m.censored and m.name != "final_success"]
    censored = [m for m in metrics if m.censored]
    notes: dict[str, Any] = {}
    if offline and hollow:
        methods = _and(offline)
        notes[f"{methods} {'is' if len(offline) == 1 else 'are'} offline (0 env steps): "
              f"{'its' if len(offline) == 1 else 'their'} {_and(hollow)} "
              f"{'is' if len(hollow) == 1 else 'are'} its one evaluation (hollow marker)"] = \
            Line2D([], [], color="0.3", marker="o", markersize=3.5, markerfacecolor="white",
                   linestyle="none")
    for metric in censored:
        notes[f"{metric.name}: not reached (censored): a run that never reaches "
              f"{metric.threshold:g} success counts as its budget, so the IQM is at least "
              "this; 'k/n reached' counts the seeds that did"] = \
            Line2D([], [], color="0.3", marker=">", markersize=4.5, linestyle="none")
    legend_inches = 0.15 * len(notes) + (0.1 if notes else 0.0)
    height = 0.9 + 0.17 * len(keys) + legend_inches
    figure, axes = plt.subplots(1, len(summaries_by_metric), squeeze=False,
                                figsize=(3.2 * len(summaries_by_metric), height))
    for column, (metric, summary) in enumerate(zip(metrics, summaries_by_metric.values(),
                                                   strict=True)):
        axis = axes[0][column]
        left = blended_transform_factory(axis.transAxes, axis.transData)
        before = offset_copy(axis.transData, fig=figure, x=-4, y=0, units="points")
        for row, key in enumerate(keys):
            s = summary.get(key)
            if s is None:
                continue
            budget = s.cell.budget_env_steps
            color = colors[key[1]]
            if metric.censored and (not budget or budget > rail_budget):
                # env steps on rail's axis only: say why a row is empty
                why = ("offline: no env steps" if budget == 0 else "no budget recorded"
                       if budget is None else
                       f"{_steps_formatter(budget, 0)} env-step budget: in the tables")
                axis.text(0.02, row, why, transform=left, fontsize=6, color="0.35",
                          style="italic", va="center", ha="left", gid="row-note")
                continue
            marker, face = "o", color
            if metric.censored:
                reached = s.cell.reached(metric)
                if _iqm_is_censored(s.cell.runs, reached):
                    marker = ">"
                if reached < s.cell.runs:
                    axis.text(s.iqm.low, row, f"{reached}/{s.cell.runs} reached",
                              transform=before, fontsize=5.5, color="0.3", va="center",
                              ha="right", gid="reached-label")
            elif budget == 0 and metric.name in hollow:
                face = "white"
            axis.errorbar([s.iqm.point], [row], xerr=[[s.iqm.point - s.iqm.low],
                                                      [s.iqm.high - s.iqm.point]],
                          color=color, marker=marker, markersize=4.5 if marker == ">" else 3,
                          markerfacecolor=face, markeredgecolor=color, capsize=2,
                          linewidth=1.2)
        axis.set_yticks(range(len(keys)), labels=[f"{m} / {lv}" for _, m, lv in keys]
                        if column == 0 else [""] * len(keys))
        axis.set_ylim(len(keys) - 0.5, -0.5)  # the first row on top, every column alike
        axis.set_title(f"{task}: {metric.name} ({metric.sign_note})")
        if metric.censored:
            _format_axis(axis)
            axis.set_xlabel(f"env steps to {metric.threshold:g} success (IQM, 95% CI)")
        else:
            axis.set_xlabel("IQM over seeds, 95% CI")
    if notes:
        figure.legend(list(notes.values()), list(notes), loc="lower center", ncol=1,
                      frameon=False)
    figure.tight_layout(rect=(0, legend_inches / height, 1, 1))
    return figure


def metric_intervals_figure(task: str, cells: Mapping[CellKey, Cell],
                            summaries_by_metric: Mapping[str, Mapping[CellKey, CellSummary]],
                            out_stem: Path) -> list[Path]:
    """rliable's interval estimates: per metric (a column), each method x level cell's IQM
    with its 95% bootstrap interval as a horizontal bar. A steps-to-threshold column (in env
    steps) shows the cells on rail's env-step budget only, the others' rows saying why
    (offline, bc: no env steps; a longer budget, gail: in the tables); a right-pointing
    triangle marks an IQM that holds runs which never reached the threshold (a lower
    bound), and 'k/n reached' the seeds that did. An offline method's hollow marker in
    another speed metric says that its value is its one evaluation."""
    with _style() as plt:
        figure = _build_metric_intervals(plt, task, cells, summaries_by_metric)
        return _save_and_close(plt, figure, out_stem)


# --- robustness -----------------------------------------------------------------------------


def robustness_figure(task: str, summary: Mapping[CellKey, CellSummary],
                      out_stem: Path) -> list[Path]:
    """Final success (IQM over seeds, 95% interval bars) against the demonstrations'
    measured success, one line per method; the diagonal y = x is the demonstrator itself
    (above it: better than the demonstrations); methods without demos are horizontal
    lines with their interval as a band."""
    own = {k: s for k, s in summary.items() if k[0] == task}
    methods = sorted({m for _, m, _ in own}, key=method_sort_key)
    colors = method_colors(methods)
    with _style() as plt:
        figure, axis = plt.subplots(figsize=(7.0, 4.2))
        axis.plot([0, 1], [0, 1], color="0.3", linestyle="--", linewidth=1.0,
                  label="demonstrations' own success (y = x)")
        with_demos = [m for m in methods if any(
            k[1] == m and s.cell.demo_success is not None for k, s in own.items())]
        for index, method in enumerate(with_demos):
            points = sorted((s.cell.demo_success, s) for k, s in own.items()
                            if k[1] == method and s.cell.demo_success is not None)
            # A small offset per method keeps error bars at the same level apart.
            shift = 0.008 * (index - (len(with_demos) - 1) / 2)
            x = np.array([p for p, _ in points]) + shift
            y = np.array([s.iqm.point for _, s in points])
            error = np.array([[s.iqm.point - s.iqm.low for _, s in points],
                              [s.iqm.high - s.iqm.point for _, s in points]])
            seeds = "/".join(str(s.cell.runs) for _, s in points)
            axis.errorbar(x, y, yerr=error, color=colors[method], marker="o", markersize=3.5,
                          linewidth=1.2, capsize=2.5, label=f"{method} ({seeds} seeds)")
        for method in methods:
            if method in with_demos:
                continue
            for key, s in own.items():
                if key[1] == method:
                    axis.axhline(s.iqm.point, color=colors[method], linestyle=":",
                                 linewidth=1.2, label=f"{method}, no demos ({s.cell.runs} "
                                                      "seeds)")
                    axis.axhspan(s.iqm.low, s.iqm.high, color=colors[method], alpha=0.12,
                                 linewidth=0)
        levels = {}
        for s in own.values():
            if s.cell.demo_success is not None:
                levels.setdefault(s.cell.level, s.cell.demo_success)
        if levels:  # the levels' names on the top axis, at their measured success
            ordered = sorted(levels.items(), key=lambda item: item[1])
            top = axis.secondary_xaxis("top")
            top.set_xticks([success for _, success in ordered],
                           labels=[level for level, _ in ordered])
            top.tick_params(labelsize=6.5, colors="0.35", length=2)
        axis.set(xlim=(-0.02, 1.04), ylim=(-0.03, 1.03),
                 xlabel="demonstrations' measured success",
                 ylabel="final success (IQM over seeds, 95% CI)",
                 title=f"{task}: robustness to demonstration quality")
        axis.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=True)
        figure.tight_layout()
        paths = save_figure(figure, out_stem)
        plt.close(figure)
    return paths


# --- convergence diagnostics ----------------------------------------------------------------


def diagnostics_figure(task: str, results: pd.DataFrame, cells: Mapping[CellKey, Cell],
                       out_stem: Path) -> list[Path] | None:
    """The RAIL family's diagnostics against env steps, a panel each: the discriminator's
    output on demonstration and on agent transitions, the imitation weight, the critic and
    discriminator losses, the critic's mean Q (with its bound where recorded). Mean over
    seeds, band = range over seeds; colour = method, line style = demo level. None when no
    RAIL-family run of the task records a diagnostic."""
    keys = sorted((k for k in cells if k[0] == task and k[1].startswith(RAIL_FAMILY_PREFIX)),
                  key=lambda k: (method_sort_key(k[1]), level_sort_key(k[2])))
    panels = [c for c in DIAGNOSTIC_PANELS if c in results.columns]
    if not keys or not panels:
        return None
    colors = method_colors([k[1] for k in keys])
    drawn = False
    with _style() as plt:
        columns = 3
        rows = -(-len(panels) // columns)
        figure, axes = plt.subplots(rows, columns, squeeze=False,
                                    figsize=(3.2 * columns, 2.5 * rows + 0.6))
        for index, column in enumerate(panels):
            axis = axes[index // columns][index % columns]
            for key in keys:
                curves = cell_curves(results, key, column)
                if curves is None:
                    continue
                drawn = True
                values = curves.values
                axis.plot(curves.env_steps, values.mean(axis=0), color=colors[key[1]],
                          linestyle=LEVEL_STYLES.get(key[2], "-"), linewidth=1.1,
                          label=f"{key[1]}, {key[2]} ({_seeds(len(curves.seeds))})")
                axis.fill_between(curves.env_steps, values.min(axis=0), values.max(axis=0),
                                  color=colors[key[1]], alpha=0.12, linewidth=0)
                if column == "diag_q_mean" and "diag_q_upper_bound" in results.columns:
                    bound = cell_curves(results, key, "diag_q_upper_bound")
                    if bound is not None:
                        axis.plot(bound.env_steps, bound.values.mean(axis=0),
                                  color=colors[key[1]], linestyle=(0, (1, 3)), linewidth=0.9)
            title = DIAGNOSTICS[column]
            if column == "diag_q_mean":
                title += (" (dotted: its bound)" if "diag_q_upper_bound" in results.columns
                          else " (no bound recorded)")
            axis.set_title(title)
            axis.set_xlabel("env steps")
            _format_axis(axis)
            if column in ("diag_d_expert", "diag_d_agent", "diag_imitation_weight"):
                axis.set_ylim(-0.03, 1.03)
        for index in range(len(panels), rows * columns):
            axes[index // columns][index % columns].axis("off")
        handles, labels = axes[0][0].get_legend_handles_labels()
        if handles:
            figure.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4),
                          frameon=False, bbox_to_anchor=(0.5, 0.0))
        figure.suptitle(f"{task}: RAIL-family diagnostics over training "
                        "(mean over seeds, band: range)")
        figure.tight_layout(rect=(0, 0.08 + 0.02 * (len(keys) // 4), 1, 0.97))
        paths = save_figure(figure, out_stem) if drawn else None
        plt.close(figure)
    return paths
