"""The paper's figures (benchmark.report.figures) say what they show: drawn from small
synthetic results tables (the helpers of test_paper), each figure's labels, notes, markers
and titles are read back from the matplotlib objects."""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pandas as pd
import pytest

from benchmark.report import figures
from benchmark.report.paper import prepare
from benchmark.report.tables import summaries
from tests.benchmark.test_paper import final_runs, run_rows, table

TASK = "Push"
REPS = 20
FIGURE_METRICS = ("final_success", "auc", "steps_to_0.8")


def inputs_of(frame: pd.DataFrame):
    return prepare(frame, source="a synthetic table")


@contextmanager
def drawn(build, *args, **kwargs) -> Iterator[Any]:
    """The figure a ``_build_*`` function draws (in the figures' style), closed after."""
    with figures._style() as plt:
        figure = build(plt, *args, **kwargs)
        try:
            yield figure
        finally:
            if figure is not None:
                plt.close(figure)


def panel(figure: Any, title_part: str) -> list[Any]:
    """The panels whose title holds ``title_part``."""
    return [axis for axis in figure.axes if title_part in axis.get_title()]


def texts(axis: Any) -> list[str]:
    return [text.get_text() for text in axis.texts]


def legend_texts(figure: Any) -> list[str]:
    return [text.get_text() for legend in figure.legends for text in legend.get_texts()]


def offline_runs(method: str, level: str, finals: list[float]) -> list[dict]:
    """An offline method's runs: one evaluation each, at env step 0 (budget 0)."""
    return [row for seed, final in enumerate(finals)
            for row in run_rows(method, level, seed, [final], budget=0)]


def grid_study(lone_level: str = "good", others: tuple[str, ...] = ("expert", "poor"),
               offline: str = "bc") -> pd.DataFrame:
    """rail at every level; two more methods with env steps at ``others`` only; an offline
    method (budget 0) at every level; a method without demos; gail with a longer budget."""
    runs = []
    for level in (lone_level, *others):
        runs.append(final_runs("rail", level, [0.85, 0.9, 0.95]))
        runs.append(offline_runs(offline, level, [0.3, 0.2, 0.25]))
    for level in others:
        runs.append(final_runs("rail-no-hc", level, [0.8, 0.85, 0.9]))
        runs.append(final_runs("ddpg-her-bc", level, [0.5, 0.6, 0.7]))
        runs.append(final_runs("gail", level, [0.4, 0.5, 0.6], every=1000))
    runs.append(final_runs("ddpg-her", None, [0.1, 0.05, 0.1]))
    return table(*runs)


# --- 1. a panel where one method alone trained says so --------------------------------------


LONE_NOTE = re.compile(r"only (\S+) trained with env steps\s+at (\S+) demos: the other (\d+) "
                       r"such methods\s+ran at (.+) demos only")


def lone_notes(axis: Any) -> list[re.Match]:
    return [m for m in (LONE_NOTE.search(t) for t in texts(axis)) if m]


@pytest.mark.parametrize(("lone", "others"), [("good", ("expert", "poor")),
                                              ("expert", ("medium", "poor"))])
def test_a_panel_where_one_method_alone_trained_says_so(lone, others):
    inputs = inputs_of(grid_study(lone, others))
    where = " and ".join(others)
    with drawn(figures._build_learning_curves, TASK, inputs.results, inputs.cells, seed=0,
               reps=REPS) as figure:
        (alone,) = panel(figure, f"{lone} demos")
        (note,) = lone_notes(alone)
        # rail alone at this level; rail-no-hc and ddpg-her-bc elsewhere (gail's longer
        # budget is another row, the offline method and the one without demos do not count)
        assert note.groups() == ("rail", lone, "2", where)
        for level in others:
            for axis in panel(figure, f"{level} demos"):
                assert lone_notes(axis) == []
    with drawn(figures._build_sample_efficiency, TASK, inputs.results, inputs.cells, seed=0,
               reps=REPS) as figure:
        column = panel(figure, f"{lone} demos")
        assert len(column) == 2  # RAIL and its ablations; rail and the baselines
        for axis in column:
            (note,) = lone_notes(axis)
            assert note.groups() == ("rail", lone, "3", where)  # gail counts here
        for level in others:
            for axis in panel(figure, f"{level} demos"):
                assert lone_notes(axis) == []


def test_no_note_where_every_level_holds_several_methods():
    frame = pd.concat([grid_study(), table(final_runs("rail-no-hc", "good", [0.8, 0.9]))],
                      ignore_index=True)
    inputs = inputs_of(frame)
    for build in (figures._build_learning_curves, figures._build_sample_efficiency):
        with drawn(build, TASK, inputs.results, inputs.cells, seed=0, reps=REPS) as figure:
            assert all(lone_notes(axis) == [] for axis in figure.axes)


# --- 2. the learning-curve and sample-efficiency figures say how they differ ---------------


def test_curves_and_efficiency_titles_say_how_they_differ():
    inputs = inputs_of(grid_study())
    with drawn(figures._build_learning_curves, TASK, inputs.results, inputs.cells, seed=0,
               reps=REPS) as figure:
        curves = " ".join(figure.get_suptitle().split())
    with drawn(figures._build_sample_efficiency, TASK, inputs.results, inputs.cells, seed=0,
               reps=REPS) as figure:
        efficiency = " ".join(figure.get_suptitle().split())
    assert curves.startswith(f"{TASK}: learning curves")
    assert "every method over its own whole env-step budget (a row per budget)" in \
        curves.lower()
    assert "band: its 95% CI, seed count at each curve's end" in curves
    assert "instead cuts every method at rail's budget" in curves
    # rail's budget is 1100 env steps here (11 evaluations 100 apart), gail's 11000
    assert efficiency.startswith(f"{TASK}: sample efficiency at equal env steps")
    assert "on rail's 1.1k-env-step axis (gail, trained longer, cut there)" in efficiency
    assert "top row: RAIL v its ablations, bottom row: rail v the baselines" in efficiency
    assert "instead shows every method over its own whole budget" in efficiency


# --- 3. seed labels do not overlap ----------------------------------------------------------


def test_spread_labels_keeps_order_and_the_gap():
    gap = 0.05
    assert figures.spread_labels([0.1, 0.5, 0.9], gap) == [0.1, 0.5, 0.9]  # apart: kept
    spread = figures.spread_labels([0.9, 0.1, 0.9, 0.92, 0.12], gap, -0.03, 1.03)
    order = sorted(range(5), key=lambda i: spread[i])
    assert order == [1, 4, 0, 2, 3]  # wanted order, ties in the order given
    ys = sorted(spread)
    assert min(np.diff(ys)) >= gap - 1e-12
    assert max(ys) <= 1.03 + 1e-12  # kept inside the panel where it fits
    assert abs(np.mean(spread[1::3]) - 0.11) < 1e-12  # a crowd centred where it was wanted


def test_seed_labels_in_one_panel_are_at_least_the_gap_apart():
    same = [0.05] + [0.9] * 11  # five methods ending at one success, two more close by
    runs = [run_rows(method, "expert", seed, same) for seed in range(3) for method in
            ("rail", "rail-no-vr", "rail-no-hc", "rail-fixed-w", "rail-no-disc")]
    runs += [run_rows("ddpg-her-bc", "expert", seed, [0.05] + [0.12] * 11)
             for seed in range(2)]
    runs += [run_rows("ddpg-her", None, seed, [0.05] + [0.1] * 11) for seed in range(4)]
    inputs = inputs_of(table(*runs))
    with drawn(figures._build_learning_curves, TASK, inputs.results, inputs.cells, seed=0,
               reps=REPS) as figure:
        (axis,) = panel(figure, "expert demos")
        labels = [t for t in axis.texts if re.fullmatch(r"\d+ seeds?", t.get_text())]
        assert [t.get_text() for t in labels] == ["3 seeds"] * 5 + ["2 seeds", "4 seeds"]
        ys = [t.get_position()[1] for t in labels]
        assert min(np.diff(sorted(ys))) >= figures.SEED_LABEL_GAP - 1e-9
        # the order of the curves' ends is kept: the methods at 0.9 above 0.12 above 0.1
        assert min(ys[:5]) > ys[5] > ys[6]
        assert all(t.get_position()[0] == 1100 for t in labels)  # at the curves' end


# --- 4. and 5. the interval estimates: units, censoring, offline methods -------------------


def intervals_study(offline: str = "bc") -> pd.DataFrame:
    never = [0.05] + [0.1] * 11
    return table(
        final_runs("rail", "expert", [0.85, 0.9, 0.95]),  # reach 0.8 at 100 env steps
        [row for seed in range(3) for row in run_rows("rail-no-vr", "expert", seed, never)],
        # one seed of three never reaches 0.8: the IQM (nothing trimmed) holds its budget
        final_runs("rail-no-hc", "expert", [0.9, 0.9, 0.1]),
        # one of four never does: the IQM trims it
        final_runs("rail-fixed-w", "expert", [0.9, 0.9, 0.9, 0.1]),
        final_runs("gail", "expert", [0.4, 0.5, 0.9], every=1000),
        offline_runs(offline, "expert", [0.3, 0.2, 0.25]),
    )


@contextmanager
def intervals_figure(frame: pd.DataFrame) -> Iterator[tuple[Any, list[str]]]:
    inputs = inputs_of(frame)
    by_metric = {metric: summaries(inputs.cells, seed=0, reps=REPS, metric=metric)
                 for metric in FIGURE_METRICS}
    rows = [f"{m} / {lv}" for _, m, lv in sorted(
        inputs.cells, key=lambda k: (figures.method_sort_key(k[1]),
                                     figures.level_sort_key(k[2])))]
    with drawn(figures._build_metric_intervals, TASK, inputs.cells, by_metric) as figure:
        yield figure, rows


def markers(axis: Any, row: int) -> list[tuple[str, Any]]:
    """(marker, face colour) of the points drawn on one row."""
    return [(line.get_marker(), line.get_markerfacecolor()) for line in axis.lines
            if line.get_marker() not in ("None", "", None, "|")
            and list(line.get_ydata()) == [row]]


def row_texts(axis: Any, row: int) -> list[str]:
    return [t.get_text() for t in axis.texts if t.get_position()[1] == row]


def test_steps_to_axis_is_in_env_steps_and_censored_cells_are_marked():
    with intervals_figure(intervals_study()) as (figure, rows):
        (steps,) = panel(figure, "steps_to_0.8")
        assert "env steps" in steps.get_xlabel()
        for (name,) in (("final_success",), ("auc",)):
            (axis,) = panel(figure, f"{name} (")
            assert "env steps" not in axis.get_xlabel()
        rail, never = rows.index("rail / expert"), rows.index("rail-no-vr / expert")
        some, trimmed = rows.index("rail-no-hc / expert"), rows.index("rail-fixed-w / expert")
        assert [m for m, _ in markers(steps, rail)] == ["o"] and row_texts(steps, rail) == []
        assert [m for m, _ in markers(steps, never)] == [">"]
        assert row_texts(steps, never) == ["0/3 reached"]
        assert [m for m, _ in markers(steps, some)] == [">"]
        assert row_texts(steps, some) == ["2/3 reached"]
        assert [m for m, _ in markers(steps, trimmed)] == ["o"]  # the IQM trims it
        assert row_texts(steps, trimmed) == ["3/4 reached"]
        (censored,) = [t for t in legend_texts(figure) if t.startswith("steps_to_0.8")]
        assert "not reached (censored)" in censored and "never reaches 0.8" in censored
        assert "counts as its budget, so the IQM is at least this" in censored
        handles = {t.get_text(): h for legend in figure.legends
                   for t, h in zip(legend.get_texts(), legend.legend_handles, strict=True)}
        assert handles[censored].get_marker() == ">"
        # a longer budget is not on rail's axis: its row says where its steps are
        assert row_texts(steps, rows.index("gail / expert")) == [
            "11k env-step budget: in the tables"]
        assert markers(steps, rows.index("gail / expert")) == []


@pytest.mark.parametrize("offline", ["bc", "offline-il"])
def test_an_offline_cell_is_marked_and_has_no_steps_to(offline):
    with intervals_figure(intervals_study(offline)) as (figure, rows):
        row, rail = rows.index(f"{offline} / expert"), rows.index("rail / expert")
        (steps,) = panel(figure, "steps_to_0.8")
        assert markers(steps, row) == []
        assert row_texts(steps, row) == ["offline: no env steps"]
        (auc,) = panel(figure, "auc (")
        ((marker, face),) = markers(auc, row)
        assert marker == "o" and face == "white"  # hollow
        ((_, rail_face),) = markers(auc, rail)
        assert rail_face != "white"
        (final,) = panel(figure, "final_success (")
        ((_, final_face),) = markers(final, row)
        assert final_face != "white"  # final success means the same for every method
        (note,) = [t for t in legend_texts(figure) if "offline" in t]
        assert note.startswith(f"{offline} is offline (0 env steps): its auc is its one "
                               "evaluation")


def test_without_an_offline_cell_there_is_no_offline_note():
    frame = intervals_study()
    with intervals_figure(frame[frame["method"] != "bc"]) as (figure, _):
        assert not [t for t in legend_texts(figure) if "offline" in t]


# --- the public functions still write the same files -------------------------------------


def test_the_figure_functions_write_their_files(tmp_path):
    inputs = inputs_of(grid_study())
    by_metric = {metric: summaries(inputs.cells, seed=0, reps=REPS, metric=metric)
                 for metric in FIGURE_METRICS}
    written = [
        *figures.learning_curves_figure(TASK, inputs.results, inputs.cells,
                                        tmp_path / "curves_Push", seed=0, reps=REPS),
        *figures.sample_efficiency_figure(TASK, inputs.results, inputs.cells,
                                          tmp_path / "efficiency_Push", seed=0, reps=REPS),
        *figures.metric_intervals_figure(TASK, inputs.cells, by_metric,
                                         tmp_path / "intervals_Push"),
    ]
    assert [p.name for p in written] == [f"{stem}_Push.{suffix}" for stem in
                                         ("curves", "efficiency", "intervals")
                                         for suffix in ("png", "pdf")]
    assert all(p.stat().st_size > 0 for p in written)
