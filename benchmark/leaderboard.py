"""Join the leaderboard: run a registered method under the standard protocol, then rebuild
``results/leaderboard.md`` from every results table that shares that protocol.

The protocol is a profile's (``reduced`` by default: Push at 200k env steps and
PickAndPlace at 150k, 3 seeds, the expert and poor demonstrations, the same evaluation),
so a new method is ranked on the runs the reference methods were ranked on. Its study
lives in ``runs/leaderboard/<method>/`` (``--entries``; the committed entries:
``results/studies/leaderboard/<method>/``) with the spec it ran (the profile's, with only
this method), resumable like any study::

    railbench leaderboard --method my-method [--plugin my_package.methods]
    nox -s leaderboard -- --method my-method

A method from another package registers through the ``railbench.methods`` entry point
(or a ``--plugin`` module that registers on import).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from benchmark.study.spec import (
    MethodEntry,
    StudySpec,
    import_plugins,
    load_study_spec,
    resolve_spec_path,
    study_spec_toml,
)

DEFAULT_PROFILE = "reduced"
DEFAULT_ROOT = Path("results/studies/leaderboard")
"""Where the studies of methods that joined the leaderboard live, one folder each."""
LEVELS = ("expert", "poor")
"""Demo levels every entry runs at (methods without demonstrations: none)."""


def entry_spec(method: str, plugins: Sequence[str] = (), profile: str | Path = DEFAULT_PROFILE,
               levels: Sequence[str] = LEVELS) -> StudySpec:
    """The profile's protocol with ``method`` as its only method (same study name, so the
    entry's runs pool with the profile's runs of the other methods)."""
    import_plugins(tuple(plugins))
    base = load_study_spec(resolve_spec_path(profile))
    return dataclasses.replace(
        base, methods={method: MethodEntry(demo_levels=tuple(levels))},
        plugins=tuple(dict.fromkeys((*base.plugins, *plugins))),
        description=f"{method} under the {base.name} protocol, for the leaderboard")


def run_entry(method: str, plugins: Sequence[str] = (), *, profile: str | Path = DEFAULT_PROFILE,
              root: Path | str = DEFAULT_ROOT, workers: int | None = None,
              progress: bool = True, max_hours: float | None = None) -> Path:
    """Train (or resume) the method's leaderboard study and build its results table; the
    table's path. Runs of the protocol that the committed record of the profile
    (``results/studies/<profile>``) already holds are reused, so only missing cells train."""
    from benchmark.common.fileio import atomic_write_text
    from benchmark.results import build_results_table
    from benchmark.study import run_study

    spec = entry_spec(method, plugins, profile)
    out = Path(root) / method
    spec_file = atomic_write_text(out / "spec.toml", study_spec_toml(
        spec, f"Written by `railbench leaderboard --method {method}`: the {spec.name} "
              "profile's protocol with this method only."))
    # The protocol's cells already in the committed record (same run ids) are copied, not
    # trained again: only the method's missing protocol cells train.
    record = Path("results/studies") / spec.name
    report = run_study(spec_file, out, workers=workers, progress=progress, max_hours=max_hours,
                       reuse=[record] if record.exists() else [],
                       label=f"leaderboard entry {method}")
    failed = report.status.counts.get("failed", 0)
    if failed:
        raise RuntimeError(f"{failed} run(s) of {method} failed; see "
                           f"`railbench study status {out}`")
    return build_results_table(out)


def combined_results(paths: Sequence[Path | str]) -> pd.DataFrame:
    """The rows of several results tables of one protocol, as one table."""
    from benchmark.results import read_results_table

    tables = [read_results_table(path) for path in paths if Path(path).exists()]
    if not tables:
        raise FileNotFoundError(f"no results table among {', '.join(map(str, paths))}")
    return pd.concat(tables, ignore_index=True)


def entry_tables(root: Path | str = DEFAULT_ROOT) -> list[Path]:
    """The results tables of every method that joined the leaderboard."""
    return sorted(Path(root).glob("*/results.parquet"))


def leaderboard_inputs(paths: Sequence[Path | str], study: str | None = None,
                       spec: str | None = "auto"):
    """The paper module's inputs from several tables of one protocol (the profile's study
    and the entries'), their files and checksums named in the provenance; ``spec``'s
    planned cells join the grid as ``no runs`` (see ``paper.planned_cells``)."""
    import hashlib

    from benchmark.report import cells
    from benchmark.report.paper import planned_cells, prepare

    present = [Path(path) for path in paths if Path(path).exists()]
    results = combined_results(present)
    cells.check_columns(results)
    selected = cells.select_study(results, study)
    source = ", ".join(f"`{path.as_posix()}` (sha256 "
                       f"{hashlib.sha256(path.read_bytes()).hexdigest()[:16]})"
                       for path in present)
    planned, label = planned_cells(spec, selected)
    return prepare(selected, source=source, planned=planned, spec_label=label)
