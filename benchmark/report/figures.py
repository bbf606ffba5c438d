"""The paper's figures: learning curves, robustness to demonstration quality, convergence
diagnostics; PNG and PDF, seaborn's style over matplotlib.

Rendering is pinned so that a rerun gives the same bytes where the backends allow it:
fixed rcParams (font, sizes, DPI), no date or software version in the files' metadata,
and every band drawn from a generator keyed by what it shows.
"""

from __future__ import annotations

import io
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


def _save_with_legend_below(plt: Any, figure: Any, legend: Mapping[str, Any], out_stem: Path,
                            *, columns: int, row_height: float) -> list[Path]:
    """One legend for the whole figure under its panels, the panels laid out above it, the
    figure saved and closed."""
    if legend:
        figure.legend(list(legend.values()), list(legend), loc="lower center",
                      ncol=min(len(legend), columns), frameon=False)
    rows_of_legend = -(-len(legend) // columns)
    figure.tight_layout(rect=(0, min(0.3, row_height * rows_of_legend + 0.01), 1, 1))
    paths = save_figure(figure, out_stem)
    plt.close(figure)
    return paths


# --- learning curves ---------------------------------------------------------------------


def _seeds(count: int) -> str:
    return f"{count} seed{'s' if count != 1 else ''}"


def learning_curves_figure(task: str, results: pd.DataFrame, cells: Mapping[CellKey, Cell],
                           out_stem: Path, *, seed: int,
                           reps: int = DEFAULT_PROFILE_REPS) -> list[Path]:
    """Success against env steps, a panel per env-step budget (rows) and demo level
    (columns) that some method trained at: IQM over seeds with its 95% pointwise band (a
    bootstrap over whole curves). Methods without demos appear in every panel of their
    budget; methods without env steps (bc) are dotted horizontal lines at their IQM; the
    dashed grey line is the demonstrations' own success."""
    own = {key: cell for key, cell in cells.items() if key[0] == task}
    trained = {k: c for k, c in own.items() if (c.budget_env_steps or 0) > 0}
    untrained = {k: c for k, c in own.items() if (c.budget_env_steps or 0) == 0}
    budgets = sorted({c.budget_env_steps or 0 for c in trained.values()})
    panels: dict[int, list[str]] = {}
    for budget in budgets:
        levels = {k[2] for k, c in trained.items() if c.budget_env_steps == budget}
        panels[budget] = sorted(levels - {NO_DEMOS}, key=level_sort_key) or [NO_DEMOS]
    if not panels:  # only methods without env steps: one panel of their levels' lines
        panels = {0: sorted({k[2] for k in untrained}, key=level_sort_key)[:1] or [NO_DEMOS]}
    columns = sorted({lv for levels in panels.values() for lv in levels}, key=level_sort_key)
    colors = method_colors([m for _, m, _ in own])
    demo_of = {k[2]: c.demo_success for k, c in own.items() if c.demo_success is not None}
    with _style() as plt:
        figure, axes = plt.subplots(len(panels), len(columns), squeeze=False,
                                    figsize=(3.6 * len(columns), 2.7 * len(panels) + 0.9))
        legend: dict[str, Any] = {}
        for row, (budget, levels) in enumerate(panels.items()):
            for column, level in enumerate(columns):
                axis = axes[row][column]
                if level not in levels:
                    axis.axis("off")
                    continue
                panel = [k for k, c in trained.items() if c.budget_env_steps == budget
                         and k[2] in (level, NO_DEMOS)]
                for key in sorted(panel, key=lambda k: method_sort_key(k[1])):
                    curves = cell_curves(results, key)
                    if curves is None:
                        continue
                    band = curve_interval(curves.values, "iqm", reps=reps,
                                          rng=keyed_generator(seed, "curve", *key))
                    color = colors[key[1]]
                    no_demos = " (no demos)" if key[2] == NO_DEMOS else ""
                    line, = axis.plot(curves.env_steps, band.point, color=color,
                                      linewidth=1.2)
                    axis.fill_between(curves.env_steps, band.low, band.high, color=color,
                                      alpha=0.2, linewidth=0)
                    legend.setdefault(f"{key[1]}{no_demos}", line)
                    axis.annotate(_seeds(len(curves.seeds)), (curves.env_steps[-1],
                                                             band.point[-1]),
                                  xytext=(2, 0), textcoords="offset points", fontsize=5.5,
                                  color=color, va="center")
                for key, cell in sorted(untrained.items(),
                                        key=lambda kc: method_sort_key(kc[0][1])):
                    if key[2] in (level, NO_DEMOS):
                        line = axis.axhline(iqm([cell.finals]), color=colors[key[1]],
                                            linestyle=":", linewidth=1.5)
                        legend.setdefault(f"{key[1]} (no env steps: final IQM)", line)
                demo = demo_of.get(level)
                if demo is not None:
                    line = axis.axhline(demo, color="0.4", linestyle="--", linewidth=0.9)
                    legend.setdefault("demonstrations' own success", line)
                axis.set_ylim(-0.03, 1.03)
                axis.set_xlim(0, budget or 1)
                _format_axis(axis)
                demos = ("no demos" if level == NO_DEMOS else f"{level} demos"
                         + (f" ({demo:.2f} success)" if demo is not None else ""))
                axis.set_title(f"{task}, {demos}, {_steps_formatter(budget, 0)} env steps")
                axis.set_xlabel("env steps")
                axis.set_ylabel("success rate, IQM over seeds")
        paths = _save_with_legend_below(plt, figure, legend, out_stem, columns=4,
                                        row_height=0.035)
    return paths


# --- sample efficiency ------------------------------------------------------------------


def sample_efficiency_figure(task: str, results: pd.DataFrame, cells: Mapping[CellKey, Cell],
                             out_stem: Path, *, seed: int,
                             reps: int = DEFAULT_PROFILE_REPS) -> list[Path]:
    """rliable's sample-efficiency curve: IQM success over seeds against env steps with a
    95% pointwise bootstrap band, a column per demo level at which a RAIL control or a
    baseline ran, the RAIL family in the top row and the baselines (with rail for
    reference) in the bottom one, all on rail's env-step axis (methods with a longer budget,
    gail, are cut there: the comparison at equal env steps); bc (no env steps) is a dotted
    line at its IQM."""
    own = {key: cell for key, cell in cells.items() if key[0] == task}
    rail_budget = max((c.budget_env_steps or 0 for k, c in own.items()
                       if k[1] == RAIL_FAMILY_PREFIX), default=0)
    if not rail_budget:
        return []
    compared = {k[2] for k in own if k[1] != RAIL_FAMILY_PREFIX and k[2] != NO_DEMOS}
    levels = sorted(compared or {k[2] for k in own if k[1] == RAIL_FAMILY_PREFIX},
                    key=level_sort_key)
    family = [m for m in {k[1] for k in own} if m.startswith(RAIL_FAMILY_PREFIX)]
    baselines = [RAIL_FAMILY_PREFIX] + [m for m in {k[1] for k in own} if m not in family]
    rows = (("RAIL and its ablations", sorted(family, key=method_sort_key)),
            ("rail and the baselines", sorted(set(baselines), key=method_sort_key)))
    colors = method_colors([m for _, m, _ in own])
    demo_of = {k[2]: c.demo_success for k, c in own.items() if c.demo_success is not None}
    with _style() as plt:
        figure, axes = plt.subplots(2, len(levels), squeeze=False,
                                    figsize=(3.6 * len(levels), 5.8))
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
                axis.set_ylim(-0.03, 1.03)
                axis.set_xlim(0, rail_budget)
                _format_axis(axis)
                axis.set_title(f"{task}, {level} demos: {label}")
                axis.set_xlabel("env steps")
                axis.set_ylabel("success, IQM over seeds (95% CI)")
        paths = _save_with_legend_below(plt, figure, legend, out_stem, columns=5,
                                        row_height=0.03)
    return paths


def metric_intervals_figure(task: str, cells: Mapping[CellKey, Cell],
                            summaries_by_metric: Mapping[str, Mapping[CellKey, CellSummary]],
                            out_stem: Path) -> list[Path]:
    """rliable's interval estimates: per metric (a column), each method x level cell's IQM
    with its 95% bootstrap interval as a horizontal bar; a steps-to-threshold column shows
    the cells on rail's env-step budget only (none for bc, which takes no env steps, nor
    for a longer-budget method such as gail, whose steps are in the tables)."""
    from benchmark.report.metrics import get_metric

    keys = sorted((k for k in cells if k[0] == task),
                  key=lambda k: (method_sort_key(k[1]), level_sort_key(k[2])))
    colors = method_colors([k[1] for k in keys])
    with _style() as plt:
        figure, axes = plt.subplots(1, len(summaries_by_metric), squeeze=False,
                                    figsize=(3.2 * len(summaries_by_metric),
                                             0.9 + 0.17 * len(keys)))
        for column, (name, summary) in enumerate(summaries_by_metric.items()):
            axis = axes[0][column]
            metric = get_metric(name)
            rail_budget = max((c.budget_env_steps or 0 for k, c in cells.items()
                               if k[0] == task and k[1] == RAIL_FAMILY_PREFIX), default=0)
            for row, key in enumerate(keys):
                s = summary.get(key)
                budget = s.cell.budget_env_steps if s is not None else None
                if s is None or (metric.censored and (not budget or budget > rail_budget)):
                    continue  # env steps on rail's axis only (bc has none, gail more)
                axis.errorbar([s.iqm.point], [row], xerr=[[s.iqm.point - s.iqm.low],
                                                          [s.iqm.high - s.iqm.point]],
                              color=colors[key[1]], marker="o", markersize=3, capsize=2,
                              linewidth=1.2)
            axis.set_yticks(range(len(keys)), labels=[f"{m} / {lv}" for _, m, lv in keys]
                            if column == 0 else [""] * len(keys))
            axis.invert_yaxis()
            if metric.censored:
                _format_axis(axis)
            axis.set_title(f"{task}: {name} ({metric.sign_note})")
            axis.set_xlabel("IQM over seeds, 95% CI")
        figure.tight_layout()
        paths = save_figure(figure, out_stem)
        plt.close(figure)
    return paths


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
