"""Joining the leaderboard: a registered method's study under the standard protocol, planned
(:func:`plan_entry`) and run (:func:`run_entry`); ``railbench leaderboard --method`` then
builds its results table and ranks it beside every table of that protocol
(``results/leaderboard.md``; the ranking: :mod:`benchmark.report.leaderboard`).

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

from benchmark.study.pricing import MeasuredSpeeds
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
    # A method the profile has (bc's budget 0, gail's budget and evaluation) keeps its
    # settings there; any other runs at the profile's defaults.
    entry = dataclasses.replace(base.methods.get(method, MethodEntry()),
                                demo_levels=tuple(levels), demo_levels_per_task={}, tasks=None)
    return dataclasses.replace(
        base, methods={method: entry},
        plugins=tuple(dict.fromkeys((*base.plugins, *plugins))),
        description=f"{method} under the {base.name} protocol, for the leaderboard")


@dataclasses.dataclass(frozen=True)
class EntryPlan:
    """What joining the leaderboard takes: the protocol's cells and seeds for one method,
    its runs, their price at measured speeds, and where they are written."""

    method: str
    profile: str
    uses_demos: bool
    cells: tuple[tuple[str, str | None], ...]
    """(task, demo level) the method runs at (level None: a method without demos)."""
    seeds: tuple[int, ...]
    runs_to_train: int
    """Runs not yet done in the entry's folder nor in the profile's committed record."""
    runs_reused: int
    """Runs the committed record holds (copied in, not trained)."""
    runs: int
    core_hours: float
    """The price of the runs to train that could be priced."""
    unpriced: int
    """Runs to train with no measured speed to price them at."""
    priced_from: tuple[str, ...]
    """Where each task's speed was measured (the method's own runs, or a stand-in)."""
    out: Path
    reference: Path | None
    """The reference methods' results table it is ranked against (None: trained first)."""

    def lines(self) -> list[str]:
        seeds = ", ".join(map(str, self.seeds))
        per_cell = f"{len(self.cells)} cells x {len(self.seeds)} seeds ({seeds})"
        why = ("each task at the expert and poor demonstrations" if self.uses_demos
               else "each task once: the method uses no demonstrations")
        cells = ", ".join(f"{task}/{level}" if level else task for task, level in self.cells)
        return [
            f"leaderboard entry {self.method} under the {self.profile} protocol: {per_cell} = "
            f"{self.runs} runs ({why})",
            f"  cells: {cells}",
            f"  to train: {self.runs_to_train} runs, "
            + (f"{self.unpriced} of them unpriced, the rest " if self.unpriced else "")
            + f"about {_hours_text(self.core_hours)} at measured speeds "
            f"({'; '.join(self.priced_from) or 'nothing to price'})"
            + (f"; {self.runs_reused} more are copied from the record" if self.runs_reused
               else ""),
            f"  writes: {self.out}/ (spec.toml, runs/, results.parquet)",
            "  ranked against: " + (str(self.reference) if self.reference is not None else
                                    f"the {self.profile} profile's reference methods, trained "
                                    f"first into {SCRATCH_STUDIES / self.profile} (no record of "
                                    "them yet)"),
        ]


def _hours_text(hours: float) -> str:
    return f"{hours:.1f} core-hours" if hours >= 0.1 else f"{hours * 60:.1f} core-minutes"


SCRATCH_STUDIES = Path("runs/studies")
"""Where the main job (``nox -s ablation``) writes a profile's study, outside the record."""


def reference_table(profile: str | Path) -> Path | None:
    """The results table of the profile's reference methods: the committed record's
    (``results/studies/<name>``), else the main job's (``runs/studies/<name>``); None
    without either."""
    name = load_study_spec(resolve_spec_path(profile)).name
    for root in (Path("results/studies"), SCRATCH_STUDIES):
        table = root / name / "results.parquet"
        if table.exists():
            return table
    return None


def _median(values: Sequence[float]) -> float:
    ordered = sorted(values)
    middle = len(ordered) // 2
    return ordered[middle] if len(ordered) % 2 else (ordered[middle - 1] + ordered[middle]) / 2


def _price(task: str, method: str, budget: int, own: MeasuredSpeeds,
           record: MeasuredSpeeds) -> tuple[float | None, str]:
    """Seconds of one run of ``method`` on ``task``, and where its speed comes from."""
    for speeds, source in ((own, "its own runs"), (record, "its runs in results/")):
        price = speeds.price(task, method, budget, 0)
        if price is not None:
            return price, source
    table = record.per_run if budget == 0 else record.per_step
    means = [sum(v) / len(v) for (t, _), v in table.items() if t == task and v]
    if not means:
        return None, f"unpriced on {task}: no run in results/ to measure"
    return (_median(means) * (1 if budget == 0 else budget),
            f"unmeasured: the median of the record's methods on {task}")


def plan_entry(method: str, plugins: Sequence[str] = (), *,
               profile: str | Path = DEFAULT_PROFILE, root: Path | str = DEFAULT_ROOT
               ) -> EntryPlan:
    """The entry's plan (see :class:`EntryPlan`); trains nothing. A run of the method is
    priced at its own finished runs' speed (in the entry's folder or the record), else, as
    a stand-in, at the median speed of the record's methods on that task (said so)."""
    from benchmark.methods.registry import get_method
    from benchmark.run.directory import read_status
    from benchmark.study.pricing import finished_speeds
    from benchmark.study.runner import run_directory
    from benchmark.study.spec import expand_runs

    spec = entry_spec(method, plugins, profile)
    out = Path(root) / method
    planned = expand_runs(spec)
    own = finished_speeds([out])
    record = finished_speeds([Path("results")])
    record_dir = Path("results/studies") / spec.name
    todo = [p for p in planned if read_status(run_directory(out, p))["state"] != "done"]
    reused = [p for p in todo if read_status(run_directory(record_dir, p))["state"] == "done"]
    todo = [p for p in todo if p not in reused]
    seconds, sources, unpriced = 0.0, {}, 0
    for run in todo:
        price, source = _price(run.spec.task, method, run.spec.budget_env_steps, own, record)
        seconds += price or 0.0
        unpriced += price is None
        sources[run.spec.task] = f"{run.spec.task}: {source}"
    cells = tuple(dict.fromkeys((p.spec.task, p.spec.demo_level) for p in planned))
    return EntryPlan(method, spec.name, get_method(method).uses_demos, cells, spec.seeds,
                     len(todo), len(reused), len(planned), seconds / 3600, unpriced,
                     tuple(sources.values()), out, reference_table(profile))


def train_reference(profile: str | Path = DEFAULT_PROFILE, *, workers: int | None = None,
                    progress: bool = True, max_hours: float | None = None) -> Path | None:
    """With no results table of the profile's reference methods (:func:`reference_table`;
    e.g. the smoke profile), train them first, where the main job would
    (``runs/studies/<name>``), so an entry is ranked within its own protocol: that study
    directory (its results table is the caller's to build). None when a table exists."""
    from benchmark.study.runner import run_study

    if reference_table(profile) is not None:
        return None
    name = load_study_spec(resolve_spec_path(profile)).name
    reference = SCRATCH_STUDIES / name
    run_study(resolve_spec_path(profile), reference, workers=workers, progress=progress,
              max_hours=max_hours, label=f"{name} reference methods")
    return reference


def run_entry(method: str, plugins: Sequence[str] = (), *, profile: str | Path = DEFAULT_PROFILE,
              root: Path | str = DEFAULT_ROOT, workers: int | None = None,
              progress: bool = True, max_hours: float | None = None) -> Path:
    """Train (or resume) the method's leaderboard study; its study directory (whose results
    table the caller builds: ``railbench leaderboard`` does). Runs of the protocol that the
    committed record of the profile (``results/studies/<profile>``) already holds are
    reused, so only missing cells train. Run :func:`train_reference` first."""
    from benchmark.common.fileio import atomic_write_text
    from benchmark.study.runner import run_study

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
    return out


def entry_tables(root: Path | str = DEFAULT_ROOT) -> list[Path]:
    """The results tables of every method that joined the leaderboard."""
    return sorted(Path(root).glob("*/results.parquet"))

