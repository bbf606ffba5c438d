"""A study trained again, beside the committed record: per cell, the rerun's runs against
the record's, with intervals.

``railbench compare RERUN [RECORD] --out runs/compare/<name>.md``: for every task x method x
demonstration level the rerun has finished runs of, each metric (final success and AUC by
default, :mod:`benchmark.report.metrics`) as the IQM over seeds with its stratified
bootstrap 95% interval on each side, and the difference rerun - record with its own
interval (:func:`benchmark.report.stats.difference_interval`: the two sides' seeds
resampled independently). A cell whose difference interval holds 0 is ``consistent``;
one whose interval excludes it ``differs``; with fewer than 2 seeds on a side there is no
seed-to-seed spread to judge by, and the verdict says so. Seeds both sides ran are also
compared one by one: a run repeats its recorded numbers exactly only on the CPU model it
was recorded on (floating-point kernels differ between models), so each side's CPU
models stand in the table.

A study of another name is compared only where every finished run it holds is one of the
record's (the same run id), as the showcase's runs are the grid's cells trained again.

Runs the rerun directory holds as copies of another study's runs (``study run`` without
``--no-reuse`` copies the record's; :func:`copy_of`) are not reruns and are left out, and
counted.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from benchmark.common import provenance
from benchmark.common.fileio import atomic_write_text
from benchmark.report import cells as cell_table
from benchmark.report.metrics import get_metric
from benchmark.report.stats import (
    DEFAULT_REPS,
    Interval,
    difference_interval,
    interval_estimate,
    keyed_generator,
)
from benchmark.report.tables import cell_interval, difference_text

DEFAULT_METRICS = ("final_success", "auc")
STATISTIC = "iqm"
"""The aggregate over seeds (the paper's tables use it too)."""
MIN_SEEDS = 2
"""Seeds a side needs for its interval to carry seed-to-seed spread (and a verdict)."""


@dataclasses.dataclass(frozen=True)
class StudyRuns:
    """The finished runs read from one directory, one row per evaluation."""

    root: Path
    table: pd.DataFrame
    """Rows as :func:`benchmark.report.results.run_rows` builds them (finished runs only)."""
    copies: int
    """Finished runs left out as copies of another study's runs."""
    name: str | None
    """The study's name (its ``study.json``), None for a plain folder of runs."""


def copy_of(directory: Path, sources: Sequence[Path | str]) -> bool:
    """Whether a finished run is a copy of another study's run, not trained on its own
    (:func:`benchmark.study.runner.is_copy`). A marked copy (``copied_from``) is one when
    its source lies in one of ``sources``, or when no source holds a run of its name with
    another curve: a marked run whose same-named run in a source has another curve was
    trained on its own and then adopted from the folder it trained in (the showcase's runs
    are the grid's cells trained again), and is not a copy."""
    import json

    from benchmark.study.runner import COPIED_FROM, is_copy

    if not is_copy(directory, sources):
        return False
    marked = json.loads((directory / "run.json").read_text()).get(COPIED_FROM)
    if not marked:
        return True  # unmarked: is_copy found a twin of the same provenance and curve
    origin = Path(marked).resolve()
    if any(origin.is_relative_to(Path(source).resolve()) for source in sources):
        return True
    curve = (directory / "curve.jsonl").read_bytes()
    twins = [twin for source in sources
             if (twin := Path(source) / "runs" / directory.name / "curve.jsonl").exists()]
    return not twins or any(twin.read_bytes() == curve for twin in twins)


def read_runs(root: Path | str, *,
              copies_of: Sequence[Path | str] | None = None) -> StudyRuns:
    """The finished runs of a study directory (the runs its index lists) or of any folder
    of run directories; with ``copies_of`` (possibly empty), the runs copied from another
    study are left out (:func:`copy_of`: marked as copies, or with
    the curve of the same-named run of one of these study directories)."""
    import json

    from benchmark.report.results import run_rows
    from benchmark.run.directory import find_run_directories, read_status

    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder")
    index_path = root / "study.json"
    if index_path.exists():
        index = json.loads(index_path.read_text())
        name = str(index.get("name"))
        directories = [root / run["directory"] for run in index.get("runs", [])
                       if (root / run["directory"] / "run.json").exists()]
    else:
        name, directories = None, find_run_directories(root)
    rows, copies = [], 0
    for directory in directories:
        if read_status(directory)["state"] != "done":
            continue
        if copies_of is not None and copy_of(directory, copies_of):
            copies += 1
            continue
        rows.extend(run_rows(directory, name or root.name, root))
    return StudyRuns(root, pd.DataFrame(rows), copies, name)


@dataclasses.dataclass(frozen=True)
class MetricComparison:
    """One metric of one cell: each side's IQM with its interval, and their difference."""

    metric: str
    rerun: Interval
    record: Interval | None
    difference: Interval | None
    verdict: str


@dataclasses.dataclass(frozen=True)
class SeedPair:
    """One seed both sides ran: its final success on each side, and whether its whole
    curve (success at every evaluation) is identical."""

    seed: int
    rerun: float
    record: float
    identical: bool


@dataclasses.dataclass(frozen=True)
class CellComparison:
    """One task x method x demo level of the rerun, beside the record."""

    key: tuple[str, str, str]
    rerun_seeds: tuple[int, ...]
    record_seeds: tuple[int, ...]
    metrics: tuple[MetricComparison, ...]
    pairs: tuple[SeedPair, ...]
    cpus: tuple[str, str]
    """The CPU models each side's runs of the cell were trained on (rerun, record)."""


def _verdict(difference: Interval, rerun_seeds: int, record_seeds: int) -> str:
    if min(rerun_seeds, record_seeds) < MIN_SEEDS:
        return f"no verdict (< {MIN_SEEDS} seeds on a side)"
    return "consistent" if difference.low <= 0.0 <= difference.high else "differs"


def _cpus(table: pd.DataFrame, key: tuple[str, str, str]) -> str:
    if table.empty or "cpu" not in table.columns:
        return "unknown"
    task, method, level = key
    labels = [cell_table.level_label(v) for v in table["demo_level"]]
    rows = table[(table["task"] == task) & (table["method"] == method)
                 & (pd.Series(labels, index=table.index) == level)]
    models = sorted({str(cpu) for cpu in rows["cpu"] if isinstance(cpu, str) and cpu})
    return ", ".join(models) or "unknown"


def _curves_identical(a, b) -> bool:
    return (np.array_equal(a.env_steps, b.env_steps)
            and np.array_equal(a.success, b.success))


def compare_studies(rerun: StudyRuns, record: StudyRuns,
                    metrics: Sequence[str] = DEFAULT_METRICS, *, seed: int = 0,
                    reps: int = DEFAULT_REPS) -> list[CellComparison]:
    """Per cell of the rerun (in the tables' order), each metric side by side."""
    if rerun.table.empty:
        raise ValueError(f"{rerun.root}: no finished runs of its own to compare"
                         + (f" ({rerun.copies} finished runs are copies of another "
                            "study's; train with `railbench study run ... --no-reuse`)"
                            if rerun.copies else ""))
    for name in metrics:
        get_metric(name)  # an unknown name fails before any work, naming the known ones
    ours = cell_table.cells(cell_table.final_success_table(rerun.table))
    theirs = cell_table.cells(cell_table.final_success_table(record.table)) \
        if not record.table.empty else {}
    comparisons = []
    for key in sorted(ours, key=cell_table.cell_sort_key):
        mine, recorded = ours[key], theirs.get(key)
        results = []
        for name in metrics:
            values = mine.values(name)
            rng = keyed_generator(seed, "rerun", *key, name)
            mine_interval = interval_estimate([values], STATISTIC, rng=rng, reps=reps)
            if recorded is None:
                results.append(MetricComparison(name, mine_interval, None, None,
                                                "no record runs"))
                continue
            record_values = recorded.values(name)
            record_interval = interval_estimate(
                [record_values], STATISTIC, rng=keyed_generator(seed, "record", *key, name),
                reps=reps)
            difference = difference_interval(
                [values], [record_values], STATISTIC,
                rng=keyed_generator(seed, "difference", *key, name), reps=reps)
            results.append(MetricComparison(name, mine_interval, record_interval, difference,
                                            _verdict(difference, mine.runs, recorded.runs)))
        pairs = []
        if recorded is not None:
            by_seed = dict(zip(recorded.seeds, range(len(recorded.seeds)), strict=True))
            for index, run_seed in enumerate(mine.seeds):
                if run_seed in by_seed:
                    other = by_seed[run_seed]
                    pairs.append(SeedPair(
                        run_seed, float(mine.finals[index]), float(recorded.finals[other]),
                        _curves_identical(mine.curves[index], recorded.curves[other])))
        comparisons.append(CellComparison(
            key, mine.seeds, recorded.seeds if recorded is not None else (),
            tuple(results), tuple(pairs),
            (_cpus(rerun.table, key), _cpus(record.table, key))))
    return comparisons


def _interval(interval: Interval | None, seeds: Sequence[int]) -> str:
    return "-" if interval is None else cell_interval(interval, len(seeds))


def _difference(interval: Interval | None, comparison: CellComparison) -> str:
    if interval is None:
        return "-"
    return difference_text(interval, len(comparison.rerun_seeds), len(comparison.record_seeds))


def _seeds(seeds: Sequence[int]) -> str:
    return ",".join(map(str, seeds)) or "-"


def render(comparisons: Sequence[CellComparison], rerun: StudyRuns, record: StudyRuns,
           metrics: Sequence[str] = DEFAULT_METRICS, *, reps: int = DEFAULT_REPS,
           command: Sequence[str] | None = None) -> str:
    """The side-by-side as Markdown, with the comparison's own provenance."""
    lines = ["# A rerun beside the record", "",
             "> Generated by `railbench compare`; do not edit, rerun it.", "",
             provenance.to_markdown(provenance.collect(command)), "",
             f"Rerun: `{rerun.root.as_posix()}`"
             + (f" ({rerun.copies} runs copied from another study left out)"
                if rerun.copies else "")
             + f"; record: `{record.root.as_posix()}`. Per cell, the {STATISTIC.upper()} over "
             f"seeds of each side with its stratified-bootstrap 95% interval ({reps} "
             "resamples), and rerun - record with the interval of the difference (the two "
             "sides' seeds resampled independently): `consistent` where it holds 0, "
             f"`differs` where it does not; a side with fewer than {MIN_SEEDS} seeds has no "
             "seed-to-seed spread, so no verdict. A run repeats its recorded numbers exactly "
             "only on the CPU model it was recorded on.", ""]
    for name in metrics:
        metric = get_metric(name)
        lines += [f"## {name}", "", f"{metric.description}; {metric.sign_note}.", "",
                  "| task | method | demos | seeds (rerun; record) | rerun | record | "
                  "rerun - record | verdict |", "|---|---|---|---|---|---|---|---|"]
        for comparison in comparisons:
            result = next(m for m in comparison.metrics if m.metric == name)
            task, method, level = comparison.key
            lines.append(f"| {task} | {method} | {level} | {_seeds(comparison.rerun_seeds)}; "
                         f"{_seeds(comparison.record_seeds)} | "
                         f"{_interval(result.rerun, comparison.rerun_seeds)} | "
                         f"{_interval(result.record, comparison.record_seeds)} | "
                         f"{_difference(result.difference, comparison)} | {result.verdict} |")
        lines.append("")
    lines += ["## Seed by seed", "",
              "Final success of each seed both sides ran, and whether its curve (success at "
              "every evaluation) is identical.", "",
              "| task | method | demos | seed | rerun | record | identical curve | "
              "CPU (rerun; record) |", "|---|---|---|---|---|---|---|---|"]
    for comparison in comparisons:
        task, method, level = comparison.key
        for pair in comparison.pairs:
            lines.append(f"| {task} | {method} | {level} | {pair.seed} | {pair.rerun:.2f} | "
                         f"{pair.record:.2f} | {'yes' if pair.identical else 'no'} | "
                         f"{comparison.cpus[0]}; {comparison.cpus[1]} |")
    return "\n".join(lines) + "\n"


def summary_lines(comparisons: Sequence[CellComparison],
                  metrics: Sequence[str] = DEFAULT_METRICS) -> list[str]:
    """One line per cell for the terminal: each metric's difference and verdict."""
    out = []
    for comparison in comparisons:
        parts = []
        for result in comparison.metrics:
            if result.metric in metrics:
                parts.append(f"{result.metric} "
                             f"{_interval(result.rerun, comparison.rerun_seeds)} v "
                             f"{_interval(result.record, comparison.record_seeds)}: "
                             f"{result.verdict}")
        identical = sum(pair.identical for pair in comparison.pairs)
        same = (f"; {identical}/{len(comparison.pairs)} common seeds identical"
                if comparison.pairs else "")
        out.append(f"{'/'.join(comparison.key)} ({len(comparison.rerun_seeds)} v "
                   f"{len(comparison.record_seeds)} seeds): " + "; ".join(parts) + same)
    return out


def _require_same_runs(rerun: StudyRuns, record: StudyRuns) -> None:
    """Two studies of different names compare only where every finished run of the rerun,
    copies included, is one of the record's (the same run id: the same spec; a showcase
    retrains cells of the grid)."""
    if rerun.table.empty:
        ids: dict[str, str] = {}
    else:
        ids = dict(zip(rerun.table["run_id"], rerun.table["run_directory"], strict=True))
    recorded = set(record.table["run_id"]) if not record.table.empty else set()
    missing = sorted(Path(directory).name for run_id, directory in ids.items()
                     if run_id not in recorded)
    if not ids or missing:
        shown = ", ".join(missing[:3]) + (", ..." if len(missing) > 3 else "")
        why = f"{len(missing)} of its runs are not the record's ({shown})" if missing \
            else "it holds no finished run"
        raise ValueError(f"{rerun.root} holds study {rerun.name!r} but {record.root} holds "
                         f"{record.name!r}, and {why}: compare a study with its own record, "
                         "or with a study that holds the same runs")


def write_comparison(rerun_root: Path | str, record_root: Path | str, out: Path | str,
                     metrics: Sequence[str] = DEFAULT_METRICS, *, seed: int = 0,
                     reps: int = DEFAULT_REPS, command: Sequence[str] | None = None,
                     ) -> tuple[Path, list[CellComparison]]:
    """Read both sides, compare, write the Markdown to ``out``; (path, comparisons)."""
    rerun = read_runs(rerun_root, copies_of=[record_root])
    record = read_runs(record_root)
    if rerun.name and record.name and rerun.name != record.name:
        _require_same_runs(read_runs(rerun_root), record)  # copies included
    comparisons = compare_studies(rerun, record, metrics, seed=seed, reps=reps)
    text = render(comparisons, rerun, record, metrics, reps=reps, command=command)
    return atomic_write_text(out, text), comparisons
