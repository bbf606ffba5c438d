"""What the tuning protocol's studies found, from their storage: ``railbench tune report``.

Writes, each file atomically:

- ``<tuned>/<task>/<method>.toml`` per method whose study is done (the protocol's trial
  count complete or pruned, none running; until then the table says how far it is and no
  file is written): the best trial's parameters (``benchmark.tune.study.write_tuned``), with the
  protocol recorded in ``[tuning.protocol]``, and its importance plot; for each task in
  the method's ``transfer_to``, ``<tuned>/<task2>/<method>.toml``, the same parameters
  marked ``applied_to_task`` (tuned on ``task``);
- ``<out>/tuning.md``: method | trials complete/pruned/failed | core-hours | the reference
  parameters' objective | the best objective | the chosen parameters;
- ``<out>/history.png``: the best objective so far against the trial number, every method
  on one axis (the reference, trial 0, is each line's start);
- ``<out>/search-spaces.md``: each method's searched parameters and ranges.

Core-hours are the wall-clock time of the trials' workers (each trains on one core), counted
over every attempt of every trial, failed and pruned ones included: per trial directory, the
larger of its attempts' recorded wall (``ATTEMPT_WALL_ATTR``, kept in the storage, so it
survives a snapshot and a lost machine) and its runs' curves (the last evaluation's
``wall_s``). Trials run before attempts were recorded count by their kept runs only (a
snapshot keeps finished runs; a pruned or lost run's time is gone): such a study's figure
is a lower bound, shown ``>=``.
"""

from __future__ import annotations

import dataclasses
import io
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmark.common.fileio import atomic_write_bytes, atomic_write_text
from benchmark.study.tuned_params import DEFAULT_TUNED_ROOT, tuned_params_path
from benchmark.tune.protocol import TuningProtocol, search_space_table, tune_config
from benchmark.tune.search import ATTEMPT_WALL_ATTR, TuneConfig
from benchmark.tune.study import describe_storage, open_storage, reference_trial, write_tuned

DEFAULT_OUT = Path("results/tuning")


@dataclasses.dataclass(frozen=True)
class MethodSummary:
    """One method's study, as the table shows it."""

    method: str
    complete: int
    pruned: int
    failed: int
    running: int
    core_hours: float
    core_hours_lower_bound: bool
    """Whether some trial predates recorded attempt walls (``core_hours`` then undercounts)."""
    reference_value: float | None
    best_value: float | None
    best_trial: int | None
    best_params: dict[str, Any] | None
    history: list[tuple[int, float]]
    """(trial number, best complete objective up to it) of every complete trial."""
    code: list[str]
    """The trials' runs' code: ``<commit>`` (``+dirty`` when not from a clean tree), each
    segment of every run counted."""

    def unfinished(self, trials: int) -> str | None:
        """Why the study is not done with the protocol's ``trials`` (None once it is):
        fewer complete or pruned trials than that, or a trial still running."""
        finished = self.complete + self.pruned
        if finished < trials:
            return f"{finished} of {trials} trials finished"
        if self.running:
            return f"{self.running} trial(s) still running"
        return None


def run_core_hours(trial_directory: Path) -> float:
    """Wall-clock hours of the runs in one trial's directory (last evaluation's wall_s)."""
    total = 0.0
    for curve in sorted(trial_directory.glob("*/curve.jsonl")):
        lines = curve.read_text().splitlines()
        if lines:
            total += float(json.loads(lines[-1]).get("wall_s", 0.0))
    return total / 3600


def trials_core_hours(trials: Sequence[Any], study_dir: Path) -> tuple[float, bool]:
    """Core-hours of a study's trials and whether that is only a lower bound: per trial
    directory (a retry shares its first attempt's), the larger of the attempts' recorded
    walls summed and the directory's runs' walls. Surplus trials (never run) and waiting
    ones (a retry not started yet: its attributes are its failed attempt's copy) are
    skipped."""
    from optuna.trial import TrialState

    attempts: dict[str, float] = {}
    lower_bound = False
    for trial in trials:
        directory = trial.user_attrs.get("directory")
        if directory is None or trial.user_attrs.get("surplus") \
                or trial.state == TrialState.WAITING:
            continue
        wall = trial.user_attrs.get(ATTEMPT_WALL_ATTR)
        lower_bound |= wall is None
        attempts[directory] = attempts.get(directory, 0.0) + float(wall or 0.0)
    hours = sum(max(seconds / 3600, run_core_hours(study_dir / directory))
                for directory, seconds in sorted(attempts.items()))
    return hours, lower_bound


def run_code(trial_directory: Path) -> set[str]:
    """Commits (``+dirty`` if uncommitted) of every segment of the runs of one trial;
    ``unknown`` for a segment run outside a git checkout (its recorded commit is None)."""
    found = set()
    for run_file in sorted(trial_directory.glob("*/run.json")):
        record = json.loads(run_file.read_text())
        for segment in record.get("segments") or [{"provenance": record["provenance"]}]:
            git = segment["provenance"].get("git") or {}
            commit = git.get("commit") or "unknown"
            found.add(commit[:12] + ("+dirty" if git.get("dirty") else ""))
    return found


def summarize(study: Any, config: TuneConfig) -> MethodSummary:
    """The table row and history of one study."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    by_state = {state: [t for t in trials if t.state == state] for state in TrialState}
    failed = [t for t in by_state[TrialState.FAIL] if not t.user_attrs.get("surplus")]
    directories = {t.user_attrs["directory"] for t in trials if "directory" in t.user_attrs}
    hours, lower_bound = trials_core_hours(trials, config.study_dir)
    complete = sorted(by_state[TrialState.COMPLETE], key=lambda t: t.number)
    history, best = [], None
    for trial in complete:
        best = trial.value if best is None else max(best, trial.value)
        history.append((trial.number, float(best)))
    reference = reference_trial(study)
    best_trial = max(complete, key=lambda t: (t.value, -t.number)) if complete else None
    return MethodSummary(
        method=config.method, complete=len(complete), pruned=len(by_state[TrialState.PRUNED]),
        failed=len(failed), running=len(by_state[TrialState.RUNNING]), core_hours=hours,
        core_hours_lower_bound=lower_bound,
        reference_value=(None if reference is None or reference.value is None
                         else float(reference.value)),
        best_value=None if best_trial is None else float(best_trial.value),
        best_trial=None if best_trial is None else best_trial.number,
        best_params=None if best_trial is None else dict(best_trial.params), history=history,
        code=sorted(set().union(*(run_code(config.study_dir / name)
                                  for name in sorted(directories)))))


def _number(value: float | None) -> str:
    return "–" if value is None else f"{value:.3f}"


def _params(params: dict[str, Any] | None) -> str:
    if not params:
        return "–"
    shown = []
    for name, value in params.items():
        text = (str(value).lower() if isinstance(value, bool)
                else f"{value:.3g}" if isinstance(value, float) else str(value))
        shown.append(f"`{name}`={text}")
    return ", ".join(shown)


def table_markdown(protocol: TuningProtocol, rows: Sequence[MethodSummary],
                   storage: str) -> str:
    """``tuning.md``: the protocol in one paragraph, then one row per method."""
    lines = [
        f"# Tuning on {protocol.task} (`{protocol.path}`, sha256 {protocol.digest})", "",
        f"> Generated by `railbench tune report` from {describe_storage(storage)}; do not "
        "edit, rerun it.", "",
        f"Objective: `{protocol.objective}` of each run over the trial budget "
        f"({protocol.budget_fraction:g} of the method's `{protocol.grid}` budget), averaged "
        f"over the runs at {', '.join(protocol.demo_levels)} demonstrations with tuning "
        f"seed(s) {', '.join(map(str, protocol.seeds))}. {protocol.trials} trials per "
        "method; trial 0 is the reference parameters. Core-hours: wall-clock time of the "
        "trials' one-core workers, every attempt of every trial counted; `>=`: some trials "
        "ran before attempts' time was recorded and count by their kept runs only (the "
        "time of their pruned and lost runs is not in the figure).", "",
        "| method | trial budget (env steps) | trials complete/pruned/failed | core-hours "
        "| reference objective | best objective (trial) | chosen parameters |",
        "|---|---|---|---|---|---|---|"]
    started = {row.method: row for row in rows}
    for method in protocol.methods:
        steps = protocol.budgets[method].budget_env_steps
        budget = str(steps) if steps else "offline (epochs)"
        if method not in started:
            lines.append(f"| {method} | {budget} | not started | 0.00 | – | – | none yet |")
            continue
        row = started[method]
        running = f" (+{row.running} running)" if row.running else ""
        best = "–" if row.best_value is None else f"{row.best_value:.3f} ({row.best_trial})"
        why = row.unfinished(protocol.trials)
        chosen = (_params(row.best_params) if why is None
                  else f"none yet (tuning unfinished: {why}; best so far {best})")
        if why is not None:
            best = "–"
        lines.append(f"| {row.method} | {budget} | "
                     f"{row.complete}/{row.pruned}/{row.failed}{running} | "
                     f"{'>=' if row.core_hours_lower_bound else ''}{row.core_hours:.2f} | "
                     f"{_number(row.reference_value)} | {best} | "
                     f"{chosen} |")
    code = sorted(set().union(*(row.code for row in rows)))
    lines += ["", f"Trial runs' code (commit of every run segment): "
                  f"{', '.join(f'`{c}`' for c in code) if code else 'none yet'}."]
    return "\n".join(lines) + "\n"


def history_png(protocol: TuningProtocol, rows: Sequence[MethodSummary]) -> bytes:
    """Best objective so far against the trial number, one line per method."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.4, 4.0), layout="constrained")
    axes = figure.add_subplot()
    for row in rows:
        if row.history:
            numbers, values = zip(*row.history, strict=True)
            axes.step(numbers, values, where="post", marker="o", label=row.method)
    axes.set_xlabel("trial number (0: the reference parameters)")
    axes.set_ylabel(f"best {protocol.objective} so far")
    axes.set_xlim(-0.5, max(protocol.trials - 0.5, 0.5))
    axes.set_ylim(0, 1)
    axes.set_title(f"Tuning on {protocol.task}: {protocol.trials} trials per method",
                   fontsize=10)
    if any(row.history for row in rows):
        axes.legend(fontsize=8)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120)
    return buffer.getvalue()


def write_transfer(source: Path, method: str, task: str, tuned_root: Path) -> Path:
    """``<tuned_root>/<task>/<method>.toml``: ``source``'s parameters, for another task."""
    import tomllib

    from benchmark.tune.output import toml_dumps

    document = tomllib.loads(source.read_text())
    document["tuning"]["applied_to_task"] = task
    document["tuning"]["transferred_from"] = str(source)
    path = tuned_params_path(task, method, None, tuned_root)
    header = (f"# Hyper-parameters of {method} tuned on {document['tuning']['task']}, used on "
              f"{task} (a copy of {source.name}, written by `railbench tune report`).\n")
    atomic_write_text(path, header + toml_dumps(document))
    return path


def report(protocol: TuningProtocol, *, storage: str, runs_dir: Path | str,
           out_dir: Path | str = DEFAULT_OUT, tuned_root: Path | str = DEFAULT_TUNED_ROOT,
           command: Sequence[str] | None = None) -> list[Path]:
    """Write every output of the module docstring; the paths written."""
    import optuna

    from benchmark.common import provenance

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out_dir, tuned_root = Path(out_dir), Path(tuned_root)
    # once, before anything is written: a later method's file would see the earlier ones'
    # rewrites as uncommitted changes and record a clean tree as dirty
    facts = provenance.collect(command)
    written: list[Path] = []
    rows = []
    for method in protocol.methods:
        config = tune_config(protocol, method, storage=storage, out_dir=runs_dir,
                             tuned_root=tuned_root)
        try:
            study = optuna.load_study(study_name=config.resolved_study_name,
                                      storage=open_storage(storage))
        except KeyError:
            print(f"{method}: no study {config.resolved_study_name!r} in "
                  f"{describe_storage(storage)} yet", file=sys.stderr)
            continue
        row = summarize(study, config)
        rows.append(row)
        why = row.unfinished(protocol.trials)
        if why is not None:  # a tuned file from part of the budget would read as the result
            print(f"{method}: no tuned file yet ({why})", file=sys.stderr)
            continue
        result = write_tuned(study, config, protocol_record=protocol.record(),
                             provenance_facts=facts)
        if result.tuned_file is None:
            continue
        if result.rewritten:
            written += [result.tuned_file, result.importance_plot]
        else:
            print(f"{method}: {result.tuned_file} unchanged (the study is as it was)",
                  file=sys.stderr)
        for task in protocol.transfer_to.get(method, ()):
            written.append(write_transfer(result.tuned_file, method, task, tuned_root))
    written.append(atomic_write_text(out_dir / "tuning.md",
                                     table_markdown(protocol, rows, storage)))
    written.append(atomic_write_bytes(out_dir / "history.png", history_png(protocol, rows)))
    written.append(atomic_write_text(out_dir / "search-spaces.md",
                                     search_space_table(protocol)))
    return written
