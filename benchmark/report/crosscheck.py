"""The cross-check table: do the reduced study's numbers transfer from our tasks to the
Gymnasium-Robotics Fetch envs they reproduce (``ablations/fetch-crosscheck.toml``)?

Per cell (a method at a demonstration level on a Fetch env, paired with the same method and
level on our task, ``tasks.registry``'s ``counterpart``): ``final_success`` and ``auc``
(:mod:`benchmark.report.metrics`) on each side, as the IQM over seeds with its 95%
stratified-bootstrap interval, and the difference (ours - Fetch) with its own interval
(:func:`benchmark.report.stats.difference_interval`). The verdict follows the rule fixed
before the runs (:func:`verdict`): "transfers" if the difference's interval lies within
+-:data:`MARGIN` on both metrics, "differs" if it lies entirely outside on either, else
"inconclusive". Every interval draws from its own generator, keyed by the cell, the metric
and the side (:func:`benchmark.report.stats.keyed_generator`), so the table is the same
whichever other cells it holds.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

import tasks
from benchmark.report import claims
from benchmark.report.cells import check_columns, run_curve
from benchmark.report.metrics import get_metric
from benchmark.report.stats import (
    Interval,
    difference_interval,
    interval_estimate,
    keyed_generator,
    settled,
)
from benchmark.report.tables import NO_RUNS, Table, cell_interval, difference_text

CrossCell = tuple[str, str, str]
"""(Fetch env, method, demonstration level)."""

CELLS: tuple[CrossCell, ...] = (
    ("FetchPush-v4", "rail", "expert"),
    ("FetchPush-v4", "rail", "poor"),
    ("FetchPush-v4", "rail-no-disc", "poor"),
    ("FetchPush-v4", "ddpg-her-bc", "expert"),
    ("FetchPickAndPlace-v4", "rail", "poor"),
    ("FetchPickAndPlace-v4", "ddpg-her-bc", "expert"),
)
"""The pre-registered cells of ``ablations/fetch-crosscheck.toml`` (a test checks that the
spec plans exactly these), in the table's order."""
METRICS: tuple[str, ...] = ("final_success", "auc")
"""The metrics compared; the verdict needs both."""
MARGIN = 0.10
"""Half width of the band a difference must lie in to count as transferring."""
MIN_SEEDS = claims.MIN_SEEDS
"""Fewer finished seeds on a side than this: no verdict (the claims' minimum: the issue's 3
seeds a cell; a bootstrap over two seeds knows little of the spread)."""
TRANSFERS, DIFFERS, INCONCLUSIVE = "transfers", "differs", "inconclusive"
TOO_FEW_SEEDS = "too few seeds"
SUMMARY_START = "Cross-check result:"
"""How the table's one-sentence summary begins (the README's generated block quotes it)."""
RULE_NOTE = (f"Verdict (fixed before the runs, ablations/fetch-crosscheck.toml): "
             f"\"{TRANSFERS}\" if the 95% interval of the difference (ours - Fetch) lies "
             f"within +-{MARGIN:.2f} on both final_success and auc, \"{DIFFERS}\" if it lies "
             f"entirely outside +-{MARGIN:.2f} on either, else \"{INCONCLUSIVE}\".")


def verdict(differences: Sequence[Interval], margin: float = MARGIN) -> str:
    """The pre-registered rule over the differences' intervals, one per metric of
    :data:`METRICS` (the rule needs both), each :func:`~benchmark.report.stats.settled`."""
    if len(differences) != len(METRICS):
        raise ValueError(f"verdict: needs one interval per metric ({', '.join(METRICS)}); "
                         f"got {len(differences)}")
    differences = [settled(d) for d in differences]
    if any(d.low > margin or d.high < -margin for d in differences):
        return DIFFERS
    if all(-margin <= d.low and d.high <= margin for d in differences):
        return TRANSFERS
    return INCONCLUSIVE


def _end_text(end: float, margin: float) -> str:
    """An interval end past the margin as the table prints it (2 decimals), or with 3 where
    2 would show it at the margin (0.1033 is "+0.103", not "+0.10")."""
    return f"{end:+.2f}" if abs(round(end, 2)) > margin else f"{end:+.3f}"


def margin_crossings(differences: Sequence[Interval], margin: float = MARGIN) -> list[str]:
    """What keeps a cell from a verdict: per metric of :data:`METRICS`, the ends of its
    difference's interval past +-``margin`` (``"final_success to -0.11"``; the rule's
    :func:`~benchmark.report.stats.settled` ends, printed as the table prints them unless
    that shows the margin itself); empty when every interval lies within the margin."""
    found = []
    for metric, difference in zip(METRICS, map(settled, differences), strict=True):
        ends = [_end_text(end, margin) for end in (difference.low, difference.high)
                if abs(end) > margin]
        if ends:
            found.append(f"{metric} to {' and '.join(ends)}")
    return found


def cell_scores(results: pd.DataFrame, task: str, method: str, level: str,
                metrics: Sequence[str] = METRICS) -> dict[str, np.ndarray]:
    """Per metric, one value per finished run of a cell (sorted by seed), from the run's
    curve (``benchmark.report.cells.run_curve``); empty arrays when the cell has none."""
    check_columns(results)
    rows = results[(results["task"] == task) & (results["method"] == method)
                   & (results["demo_level"].astype("string") == level)
                   & (results["run_state"] == "done")]
    keys = ["seed", "run_id"] if "run_id" in rows.columns else ["seed"]
    curves = [run_curve(run) for _, run in rows.groupby(keys, sort=True)]
    return {metric: np.asarray([get_metric(metric).function(curve) for curve in curves],
                               dtype=float) for metric in metrics}


def summary_sentence(verdicts: Sequence[str]) -> str:
    """The table in one sentence: how many cells transfer, differ, are inconclusive, and
    how many cannot be judged yet (a side with no runs or too few seeds)."""
    counts = {name: sum(v == name for v in verdicts)
              for name in (TRANSFERS, DIFFERS, INCONCLUSIVE)}
    pending = len(verdicts) - sum(counts.values())
    judged = (f"{counts[TRANSFERS]} transfer (both metrics' differences within "
              f"+-{MARGIN:.2f}), {counts[DIFFERS]} differ, {counts[INCONCLUSIVE]} "
              "inconclusive")
    tail = (f"; {pending} not judged yet (fewer than {MIN_SEEDS} finished seeds on a side)"
            if pending else "")
    return (f"{SUMMARY_START} of the {len(verdicts)} cells run on Gymnasium-Robotics Fetch, "
            f"{judged}{tail}.")


def _side_text(scores: np.ndarray, interval: Interval | None) -> str:
    if interval is None:
        return NO_RUNS
    return cell_interval(interval, scores.size) + (f" ({scores.size})" if scores.size > 1
                                                    else "")


def crosscheck_table(ours: pd.DataFrame, fetch: pd.DataFrame, seed: int,
                     reps: int) -> Table:
    """The side-by-side table of the cross-check: ``ours`` is one study's results table on
    our tasks (the paper's: the reduced study), ``fetch`` the cross-check study's; ``seed``
    and ``reps`` set the bootstrap. A cell missing on either side prints "no runs"."""
    studies = sorted(ours["study"].astype(str).unique()) if "study" in ours.columns else []
    if len(studies) > 1:
        raise ValueError(f"crosscheck: our side holds several studies ({', '.join(studies)}); "
                         "give one (railbench paper --study NAME)")
    ours_name = (f"the {studies[0]} study" if studies else "the given results table")
    header = ("cell (ours v Fetch)", "method", "demos",
              *(f"{metric} {side}" for metric in METRICS
                for side in ("ours", "Fetch", "ours - Fetch")), "verdict")
    rows = []
    unsettled = []
    for fetch_task, method, level in CELLS:
        ours_task = tasks.get_registration(fetch_task).counterpart
        if ours_task is None:
            raise ValueError(f"{fetch_task}: its registration names no counterpart task")
        texts: list[str] = []
        differences: list[Interval] = []
        enough = True
        scored = {"ours": cell_scores(ours, ours_task, method, level),
                  "Fetch": cell_scores(fetch, fetch_task, method, level)}
        for metric in METRICS:
            key = (fetch_task, method, level, metric)
            sides = {}
            for side in ("ours", "Fetch"):
                scores = scored[side][metric]
                interval = (interval_estimate([scores], "iqm",
                                              rng=keyed_generator(seed, *key, side),
                                              reps=reps) if scores.size else None)
                sides[side] = scores
                texts.append(_side_text(scores, interval))
            if not (sides["ours"].size and sides["Fetch"].size):
                texts.append(NO_RUNS)
                enough = False
                continue
            difference = difference_interval([sides["ours"]], [sides["Fetch"]], "iqm",
                                             rng=keyed_generator(seed, *key, "difference"),
                                             reps=reps)
            differences.append(difference)
            texts.append(difference_text(difference, sides["ours"].size,
                                         sides["Fetch"].size))
            enough = enough and min(sides["ours"].size, sides["Fetch"].size) >= MIN_SEEDS
        if len(differences) < len(METRICS):
            judged = NO_RUNS
        elif not enough:
            judged = TOO_FEW_SEEDS
        else:
            judged = verdict(differences)
            if judged == INCONCLUSIVE:
                unsettled.append(f"{ours_task} {method} {level} "
                                 f"({'; '.join(margin_crossings(differences))})")
        rows.append((f"{ours_task} v {fetch_task}", method, level, *texts, judged))
    notes = (
        summary_sentence([row[-1] for row in rows]),
        "IQM over seeds [95% stratified-bootstrap interval] (seeds); the difference's "
        f"interval resamples both sides' seeds independently. Ours: {ours_name}; Fetch: "
        "the cross-check study, the same protocol, "
        "budgets, demonstrations' levels and method configs on Gymnasium-Robotics "
        "FetchPush-v4 / FetchPickAndPlace-v4.",
        RULE_NOTE,
        f"A verdict needs at least {MIN_SEEDS} finished seeds on each side; bootstrap: "
        f"{reps} resamples, root seed {seed}.",
    ) + ((f"Inconclusive, the interval ends past +-{MARGIN:.2f}: {', '.join(unsettled)}.",)
         if unsettled else ())
    return Table("Cross-check: our tasks v Gymnasium-Robotics Fetch", header, tuple(rows),
                 notes)
