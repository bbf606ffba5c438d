"""The study runner: a spec's grid of runs, run once each, resumably, on an executor.

A study directory holds::

    OUT/study.json                 the spec (text and digest) and the run index
    OUT/runs/<label>-<run_id>/     one run directory per grid cell (benchmark.run)
    OUT/runs/<...>/claim.lock      held (flock) by the process training that run (by the
                                   driver while a Ray worker trains it elsewhere)

Rerunning the same command skips runs that are done, resumes interrupted ones from
their last checkpoint and leaves failed ones alone (``retry_failed`` runs them again).
Each run is claimed with an exclusive ``flock`` on its ``claim.lock`` by the process
that trains it; the operating system releases the lock when that process ends, however
it ends (SIGKILL included), so two runners on one study directory never train the same
run at the same time, and a run whose trainer died is simply taken up again.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import sys
import time
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from benchmark.core.config import config_to_dict
from benchmark.run.directory import (
    POLICIES_DIR,
    atomic_write_json,
    find_run_directories,
    read_progress,
    read_run_record,
    read_status,
    uncommitted_segments,
)
from benchmark.run.spec import identity_config, recorded_run_id
from benchmark.run.train import check_code_committed
from benchmark.study.jobs import (
    RunJob,
    RunOutcome,
    claim_run,
    execute_run,
    is_claimed,
)
from benchmark.study.pricing import (
    MeasuredSpeeds,
    MethodPrice,
    RemainingEstimate,
    finished_speeds,
    price_run,
)
from benchmark.study.spec import (
    STUDY_SCHEMA_VERSION,
    PlannedRun,
    StudySpec,
    expand_runs,
    load_study_spec,
    resolve_spec_path,
    spec_digest,
)

LOCKED_RETRY_S = 5.0
"""Seconds before a run claimed by another process is looked at again."""


# ----- the study directory ----------------------------------------------------------------
def run_directory(out_dir: Path, planned: PlannedRun) -> Path:
    return out_dir / "runs" / planned.directory_name


def write_index(out_dir: Path, spec: StudySpec, spec_path: Path,
                planned: Sequence[PlannedRun]) -> None:
    """``OUT/study.json``, the study's grid. A directory holding another study (another
    name) is refused; the same study with a changed grid (a method added, a seed more)
    gets the new index, and its run directories whose runs are still in the grid count."""
    index_path = out_dir / "study.json"
    digest = spec_digest(spec)
    if index_path.exists():
        recorded = json.loads(index_path.read_text())
        if recorded.get("name") != spec.name:
            raise ValueError(f"{out_dir} holds another study ({recorded.get('name')!r}, not "
                             f"{spec.name!r}); use another --out")
        if recorded.get("digest") == digest:
            return
    try:
        shown_path = str(spec_path.resolve().relative_to(Path.cwd()))
    except ValueError:
        shown_path = str(spec_path)
    atomic_write_json(index_path, {
        "schema_version": STUDY_SCHEMA_VERSION, "name": spec.name, "digest": digest,
        "spec_file": shown_path, "spec_text": spec_path.read_text(),
        "runs": [{"run_id": p.run_id, "directory": f"runs/{p.directory_name}",
                  "task": p.spec.task, "method": p.spec.method, "demo_level": p.spec.demo_level,
                  "seed": p.spec.seed, "budget_env_steps": p.spec.budget_env_steps}
                 for p in planned],
    })


def read_index(out_dir: Path | str) -> dict[str, Any]:
    """The study index of ``out_dir`` (written by :func:`run_study`)."""
    path = Path(out_dir) / "study.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no study index (run `railbench study run` first)")
    index = json.loads(path.read_text())
    if index.get("schema_version") != STUDY_SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version {index.get('schema_version')!r}; "
                         f"expected {STUDY_SCHEMA_VERSION}")
    return index


def run_state(directory: Path) -> str:
    """done | failed | running (claimed now) | interrupted (started, unclaimed) | pending."""
    if is_claimed(directory):
        return "running"
    state = read_status(directory)["state"]
    if state in ("done", "failed", "pending"):
        return state
    return "interrupted"


@dataclasses.dataclass(frozen=True)
class StudyStatus:
    """Counts of the study's runs by state, and the reasons of failed runs."""

    counts: dict[str, int]
    failed: dict[str, str]
    """Run directory -> failure reason."""
    total: int
    uncommitted: tuple[str, ...] = ()
    """Finished runs whose code no commit holds (a dirty tree): not evidence; delete their
    directories and rerun them from a commit."""


def study_status(out_dir: Path | str) -> StudyStatus:
    """Where the study in ``out_dir`` stands (from its run directories)."""
    out_dir = Path(out_dir)
    index = read_index(out_dir)
    counts: collections.Counter[str] = collections.Counter()
    failed = {}
    uncommitted = []
    for run in index["runs"]:
        directory = out_dir / run["directory"]
        state = run_state(directory)
        counts[state] += 1
        if state == "failed":
            failed[run["directory"]] = str(read_status(directory).get("reason"))
        elif state == "done" and uncommitted_segments(read_run_record(directory)):
            uncommitted.append(run["directory"])
    states = ("done", "running", "interrupted", "failed", "pending")
    return StudyStatus({state: counts.get(state, 0) for state in states}, failed,
                       len(index["runs"]), tuple(uncommitted))


def estimate_remaining(out_dir: Path | str,
                       reference_roots: Sequence[Path | str] = ()) -> RemainingEstimate:
    """Price every unfinished run of the study at the wall seconds per env step of the
    finished runs of its (task, method) in the study (per run for budget-0 methods such as
    ``bc``), else of those under ``reference_roots`` (finished run directories anywhere
    below them, e.g. ``results/``; the same task and method, any budget), else by analogy
    (:meth:`MeasuredSpeeds.price_by_analogy`: the method on another task, scaled by the two tasks'
    speed ratio for methods run on both)."""
    out_dir = Path(out_dir)
    index = read_index(out_dir)
    own = MeasuredSpeeds()
    unfinished = []
    done_s = 0.0
    by_method: dict[str, MethodPrice] = collections.defaultdict(MethodPrice)
    for run in index["runs"]:
        status = read_status(out_dir / run["directory"])
        cell = by_method[f"{run['task']}/{run['method']}"]
        cell.runs += 1
        if status["state"] == "done" and status.get("wall_s"):
            own.add(run["task"], run["method"], run["budget_env_steps"],
                    float(status["wall_s"]))
            done_s += float(status["wall_s"])
            cell.done_core_hours += float(status["wall_s"]) / 3600.0
        elif status["state"] != "done":
            unfinished.append((run, int(status.get("env_steps", 0))))
    reference = finished_speeds(reference_roots) if unfinished else MeasuredSpeeds()
    core_s = 0.0
    unmeasured: collections.Counter[str] = collections.Counter()
    priced_from: dict[str, str] = {}
    for run, steps_done in unfinished:
        label = f"{run['task']}/{run['method']}"
        priced = price_run(own, reference, ", ".join(map(str, reference_roots)), run["task"],
                           run["method"], run["budget_env_steps"], steps_done)
        if priced is None:
            unmeasured[run["method"]] += 1
            by_method[label].unpriced += 1
            continue
        core_s += priced[0]
        by_method[label].remaining_core_hours += priced[0] / 3600.0
        priced_from.setdefault(label, priced[1])
    return RemainingEstimate(core_s / 3600.0, done_s / 3600.0, dict(unmeasured), priced_from,
                             dict(by_method))


def prepare_demos(planned: Sequence[PlannedRun], progress: bool) -> None:
    """Generate the study's demonstration datasets once, before workers need them."""
    from benchmark.demos.datasets import get_or_generate

    needed = sorted({(p.spec.task, p.spec.demo_level, p.spec.demo_episodes, p.spec.demo_seed)
                     for p in planned if p.spec.demo_level is not None})
    for task, level, episodes, seed in needed:
        get_or_generate(task, level, episodes, seed, progress=progress)


def equivalence_key(spec: dict[str, Any], method_config: dict[str, Any]) -> str:
    """What decides a run's numbers, however its config was written: the spec without its
    ``config_overrides``, and the resolved method config. A run trained with an override
    that equals today's default is the same run as one planned without it."""
    reduced = {name: value for name, value in spec.items() if name != "config_overrides"}
    return json.dumps({"spec": reduced, "method_config": identity_config(method_config)},
                      sort_keys=True)


COPIED_FROM = "copied_from"
"""The run.json field naming the run directory a copied (adopted) run came from: a copy is
the record's run, not one trained here (:func:`copied_runs`, ``railbench compare``)."""

ADOPT_SKIP_REASONS = {
    "other": "not runs of this grid (another spec, config or evaluation protocol)",
    "unfinished": "unfinished",
    "uncommitted": "trained from code no commit holds",
    "present": "already in the study",
    "no_policies": "without kept policy files (--with-policies)",
}
"""Why :func:`adopt_from` leaves a run directory where it is, by key."""


@dataclasses.dataclass(frozen=True)
class Adoption:
    """What :func:`adopt_from` did: the run directories it wrote and, by reason
    (:data:`ADOPT_SKIP_REASONS`), how many it left."""

    adopted: list[Path]
    skipped: dict[str, int]

    def explain(self) -> str:
        """The skipped runs in words, e.g. '3 not runs of this grid (...), 1 unfinished'."""
        return ", ".join(f"{count} {ADOPT_SKIP_REASONS[reason]}"
                         for reason, count in self.skipped.items() if count)


def adopt_from(spec_file: Path | str, out_dir: Path | str, source: Path | str,
               policy_seeds: Collection[int] | None = None,
               with_policies: bool = False) -> Adoption:
    """Copy the finished run directories under ``source`` that are runs of the study (the
    same spec and resolved config, so the same numbers: :func:`equivalence_key`) into the
    study directory, where it has none yet; the run's own files and provenance are kept,
    its checkpoint is not, and its run.json names the copy's source (:data:`COPIED_FROM`).
    Its kept policies are copied for runs of ``policy_seeds`` (None: every seed; the
    committed records keep seed 0's); run.json lists them either way, with checksums.
    ``with_policies``: only runs whose policy files are there (a study of videos reuses
    what can be watched and trains the rest).
    A run whose overrides were written differently gets the planned spec and keeps the one
    it was trained with under ``adopted_from``. Every run left out is counted by reason."""
    import shutil
    import tempfile

    spec_path = resolve_spec_path(spec_file)
    spec = load_study_spec(spec_path)
    plan = expand_runs(spec)
    by_key = {equivalence_key(p.spec.to_dict(), config_to_dict(p.spec.method_config())): p
              for p in plan}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_index(out_dir, spec, spec_path, plan)
    adopted = []
    skipped: collections.Counter[str] = collections.Counter()
    for directory in find_run_directories(source):
        record = read_run_record(directory)
        planned = by_key.get(equivalence_key(record["spec"], record["method_config"]))
        if planned is None:
            skipped["other"] += 1
            continue
        if read_status(directory)["state"] != "done":
            skipped["unfinished"] += 1
            continue
        if uncommitted_segments(record):
            skipped["uncommitted"] += 1
            continue
        policies = Path(directory) / POLICIES_DIR
        if with_policies and not (record.get("policies") and policies.is_dir()):
            skipped["no_policies"] += 1
            continue
        target = run_directory(out_dir, planned)
        if target.exists() and read_status(target)["state"] != "pending":
            skipped["present"] += 1
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".adopt-", dir=target.parent))
        for name in ("curve.jsonl", "status.json"):
            shutil.copy2(directory / name, staging / name)
        if policies.is_dir() and (policy_seeds is None
                                  or record["spec"]["seed"] in policy_seeds):
            shutil.copytree(policies, staging / POLICIES_DIR)
        # The record as it was, with its identity under the current scheme.
        adopted_record = {**record, "run_id": planned.run_id,
                          COPIED_FROM: Path(directory).as_posix()}
        if record["spec"] != planned.spec.to_dict():
            adopted_record["spec"] = planned.spec.to_dict()
            adopted_record["adopted_from"] = {"spec": record["spec"],
                                              "run_id": recorded_run_id(record)}
        atomic_write_json(staging / "run.json", adopted_record)
        if target.exists():
            shutil.rmtree(target)
        staging.rename(target)
        adopted.append(target)
    return Adoption(adopted, {reason: skipped.get(reason, 0) for reason in ADOPT_SKIP_REASONS})


def adopt_runs(spec_file: Path | str, out_dir: Path | str, source: Path | str) -> list[Path]:
    """:func:`adopt_from`'s new run directories."""
    return adopt_from(spec_file, out_dir, source).adopted


def is_copy(directory: Path, sources: Sequence[Path | str] = ()) -> bool:
    """Whether a finished run directory is a copy of another's run rather than trained
    here: its run.json names its source (:data:`COPIED_FROM`), or (copies made before that
    field) the same-named run directory of one of ``sources`` has the same provenance (its
    start's date, command and host) and a byte-identical curve."""
    record = json.loads((directory / "run.json").read_text())
    if record.get(COPIED_FROM):
        return True
    curve = directory / "curve.jsonl"
    for source in sources:
        twin = Path(source) / "runs" / directory.name
        if twin.resolve() == directory.resolve() or not (twin / "run.json").exists():
            continue
        original = json.loads((twin / "run.json").read_text())
        if (original.get("provenance") == record.get("provenance") and curve.exists()
                and (twin / "curve.jsonl").exists()
                and (twin / "curve.jsonl").read_bytes() == curve.read_bytes()):
            return True
    return False


def copied_runs(out_dir: Path | str, sources: Sequence[Path | str] = ()) -> list[Path]:
    """The study's finished grid runs that are copies (:func:`is_copy`), in index order."""
    out_dir = Path(out_dir)
    if not (out_dir / "study.json").exists():
        return []
    copies = []
    for run in read_index(out_dir)["runs"]:
        directory = out_dir / run["directory"]
        if read_status(directory)["state"] == "done" and is_copy(directory, sources):
            copies.append(directory)
    return copies


# ----- the runner ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StudyReport:
    """What one invocation of :func:`run_study` did."""

    out_dir: Path
    outcomes: list[RunOutcome]
    """One per run attempted in this invocation (skipped done runs are not attempted)."""
    status: StudyStatus
    stopped_by_time: bool
    reused: int = 0
    """The grid's finished runs that are copies of other studies' runs (the committed
    record's, by default), whenever they were copied (:func:`copied_runs`)."""
    reused_now: int = 0
    """Of those, the ones copied in by this invocation."""
    not_fitting: tuple[str, ...] = ()
    """``fit``: the run directories not started because their price was over the time
    left of ``max_hours`` (a later invocation with more time runs them)."""

    @property
    def trained_now(self) -> int:
        """Runs this invocation trained to the end (not those it found finished by another
        runner)."""
        return sum(1 for outcome in self.outcomes if outcome.state == "done" and outcome.trained)

    @property
    def trained(self) -> int:
        """The grid's finished runs trained in this study directory (this time or before)."""
        return self.status.counts["done"] - self.reused


class _RunBars:
    """A progress bar per active run, fed from the runs' status files in the study
    directory (written by the workers, or by the Ray driver at each shipped checkpoint)."""

    def __init__(self, slots: int, enabled: bool) -> None:
        self.enabled = enabled
        self.bars: dict[str, tqdm] = {}
        self.free = list(range(1, slots + 1))

    def start(self, job: RunJob) -> None:
        if not self.enabled or not self.free:
            return
        spec = job.spec
        label = " ".join(filter(None, (spec.method, spec.task, spec.demo_level, f"s{spec.seed}")))
        try:  # a resumed run's bar starts where its record stands
            done_steps = read_progress(Path(job.directory))
        except (OSError, ValueError):
            done_steps = 0
        self.bars[job.spec.run_id] = tqdm(total=spec.budget_env_steps, desc=label, unit="step",
                                          initial=min(done_steps, spec.budget_env_steps),
                                          position=self.free.pop(0), leave=False)
        self.bars[job.spec.run_id].directory = Path(job.directory)  # type: ignore[attr-defined]

    def refresh(self) -> None:
        for bar in self.bars.values():
            try:
                status = read_status(bar.directory)  # type: ignore[attr-defined]
                steps = min(read_progress(bar.directory), bar.total)  # type: ignore[attr-defined]
            except (OSError, ValueError):
                continue
            if steps == bar.n:
                continue  # redraw only on news (logs of non-terminals stay short)
            bar.n = steps
            if status.get("success_rate") is not None:
                bar.set_postfix(success=f"{status['success_rate']:.2f}", refresh=False)
            bar.refresh()

    def finish(self, run_id: str) -> None:
        bar = self.bars.pop(run_id, None)
        if bar is not None:
            self.free.append(bar.pos)
            self.free.sort()
            bar.close()

    def close(self) -> None:
        for run_id in list(self.bars):
            self.finish(run_id)


def run_study(spec_file: Path | str, out_dir: Path | str, *, executor: str = "local",
              workers: int | None = None, address: str | None = None,
              shared_storage: bool = False,
              max_hours: float | None = None, retry_failed: bool = False,
              progress: bool = True, command: Sequence[str] | None = None,
              methods: Sequence[str] | None = None,
              demo_levels: Sequence[str] | None = None,
              tasks: Sequence[str] | None = None,
              seeds: Sequence[int] | None = None,
              reuse: Sequence[Path | str] = (),
              label: str | None = None, fit: bool = False,
              speeds_from: Sequence[Path | str] = ()) -> StudyReport:
    """Run every run of the spec not yet done into ``out_dir``; rerun to continue.

    ``executor``: "local" (a process pool of ``workers`` processes, default: the usable
    CPUs) or "ray" (``address`` of a cluster; None starts a local one; its workers ship
    their runs to this process, which writes ``out_dir``, unless ``shared_storage``: then
    they write ``out_dir`` themselves, on a file system every node shares). ``max_hours``:
    start no run after that time, and stop running ones at their next evaluation (their
    checkpoint is kept: rerunning continues them). ``methods``: run only the runs of these
    methods this time, in the order given (the index and status cover the whole grid);
    ``demo_levels``: likewise, only the runs at these levels (and those without
    demonstrations); ``tasks``: only the runs on these tasks; ``seeds``: only the runs of
    these seeds. ``reuse``: study directories (e.g. the committed record) whose finished
    runs of this grid are copied in (:func:`adopt_from`) instead of trained again; they are
    only read. ``label``: the grid progress bar's label (default ``study <name>``).
    ``fit`` (with ``max_hours``): start a run only if its price (:func:`price_run`, at the
    speeds of the study's finished runs, else of those under ``speeds_from``) fits in the
    time left, taking the next one in order that does; an unpriced run is started. Runs
    that do not fit are left for a later invocation (:attr:`StudyReport.not_fitting`), so
    a time-limited allocation ends with finished runs rather than half-trained ones."""
    from benchmark.study.executors import make_executor

    if fit and max_hours is None:
        raise ValueError("fit needs max_hours: the time left that a run's price must fit in")
    spec_path = resolve_spec_path(spec_file)
    spec = load_study_spec(spec_path)
    check_code_committed()  # before any run starts (each worker checks again)
    out_dir = Path(out_dir)
    planned = expand_runs(spec)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_index(out_dir, spec, spec_path, planned)
    reused_now = 0
    for source in reuse:
        if Path(source).resolve() != out_dir.resolve() and Path(source).exists():
            reused_now += len(adopt_from(spec_path, out_dir, source).adopted)
    known_seeds = sorted({p.spec.seed for p in planned})  # seeds_per_cell's included
    if methods is not None:
        unknown = sorted(set(methods) - set(spec.methods))
        if unknown:
            raise ValueError(f"--methods {unknown}: not methods of study {spec.name!r} "
                             f"({sorted(spec.methods)})")
        order = {method: rank for rank, method in enumerate(methods)}
        planned = sorted((p for p in planned if p.spec.method in order),
                         key=lambda p: order[p.spec.method])
    if demo_levels is not None:
        from benchmark.demos.quality import LEVELS as DEMO_LEVELS

        unknown = sorted(set(demo_levels) - set(DEMO_LEVELS))
        if unknown:
            raise ValueError(f"--demo-levels {unknown}: not demonstration levels "
                             f"({', '.join(DEMO_LEVELS)})")
        planned = [p for p in planned
                   if p.spec.demo_level is None or p.spec.demo_level in demo_levels]
    if tasks is not None:
        unknown = sorted(set(tasks) - set(spec.tasks))
        if unknown:
            raise ValueError(f"--tasks {unknown}: not tasks of study {spec.name!r} "
                             f"({sorted(spec.tasks)})")
        planned = [p for p in planned if p.spec.task in tasks]
    if seeds is not None:
        unknown = sorted(set(seeds) - set(known_seeds))
        if unknown:
            raise ValueError(f"--seeds {unknown}: not seeds of study {spec.name!r} "
                             f"({known_seeds})")
        planned = [p for p in planned if p.spec.seed in seeds]
    unfinished = [p for p in planned
                  if read_status(run_directory(out_dir, p))["state"] != "done"]
    prepare_demos(unfinished, progress)  # only those that train (reused runs need none)
    deadline = time.time() + max_hours * 3600.0 if max_hours is not None else None
    command = tuple(sys.argv if command is None else command)
    jobs = collections.deque(  # absolute paths: a Ray worker's working directory is its own
        RunJob(p.spec, str(run_directory(out_dir.resolve(), p)), deadline, retry_failed,
               spec.plugins, command, p.keep_policies_at)
        for p in planned
        if read_status(run_directory(out_dir, p))["state"] != "done")
    resuming = sum(_has_started(Path(job.directory)) for job in jobs)
    print(f"study {spec.name}: {len(planned) - len(jobs)} of {len(planned)} runs done; "
          f"resuming {resuming}, starting {len(jobs) - resuming}", flush=True)
    outcomes: list[RunOutcome] = []
    grid = tqdm(total=len(planned), initial=len(planned) - len(jobs), unit="run",
                desc=label or f"study {spec.name}", disable=not progress, position=0)
    pool = make_executor(executor, workers=workers, address=address,
                         shared_storage=shared_storage)
    bars = _RunBars(pool.workers, progress)
    waiting: list[tuple[float, RunJob]] = []  # claimed elsewhere: look again later
    active: dict[str, RunJob] = {}
    stopped_by_time = False
    not_fitting: list[str] = []
    reference_speeds = finished_speeds(speeds_from) if fit else MeasuredSpeeds()
    try:
        while jobs or active or waiting:
            now = time.time()
            if deadline is not None and now >= deadline and (jobs or waiting):
                stopped_by_time = True
                jobs.clear()
                waiting.clear()
            jobs.extend(job for retry_at, job in waiting if retry_at <= now)
            waiting = [(retry_at, job) for retry_at, job in waiting if retry_at > now]
            while jobs and len(active) < pool.workers:
                if fit:
                    job = _take_fitting(jobs, deadline - time.time(), out_dir,
                                        reference_speeds, speeds_from)
                    if job is None:  # none fits now, nor later (time only runs out)
                        not_fitting += [Path(j.directory).name for j in jobs]
                        jobs.clear()
                        break
                else:
                    job = jobs.popleft()
                active[job.spec.run_id] = job
                pool.submit(job)
                bars.start(job)
            for outcome in pool.wait(timeout_s=1.0):
                job = active.pop(outcome.run_id)
                bars.finish(outcome.run_id)
                if outcome.state == "locked":
                    waiting.append((time.time() + LOCKED_RETRY_S, job))
                    continue
                outcomes.append(outcome)
                if outcome.state == "stopped":
                    stopped_by_time = True
                if outcome.state in ("done", "failed"):
                    grid.update(1)
                if outcome.state == "failed":
                    grid.write(f"run {Path(job.directory).name} failed: {outcome.reason}")
            bars.refresh()
            if not active and waiting and not jobs:
                time.sleep(min(1.0, max(0.0, min(t for t, _ in waiting) - time.time())))
    finally:
        bars.close()
        grid.close()
        pool.close()
    return StudyReport(out_dir, outcomes, study_status(out_dir), stopped_by_time,
                       reused=len(copied_runs(out_dir, reuse)), reused_now=reused_now,
                       not_fitting=tuple(not_fitting))


def _has_started(directory: Path) -> bool:
    """Whether a run has something to resume from (a checkpoint or recorded evaluations)."""
    return (directory / "checkpoint.pt").exists() or (directory / "curve.jsonl").exists()


def _take_fitting(jobs: collections.deque[RunJob], left_s: float, out_dir: Path,
                  reference: MeasuredSpeeds,
                  reference_roots: Sequence[Path | str]) -> RunJob | None:
    """Remove and return the first job whose price fits in ``left_s`` seconds (or that
    cannot be priced), at the speeds of the study's runs finished so far, else of
    ``reference``; None if none fits."""
    own = finished_speeds([out_dir])
    label = ", ".join(map(str, reference_roots))
    for job in jobs:
        steps_done = int(read_status(Path(job.directory)).get("env_steps", 0))
        priced = price_run(own, reference, label, job.spec.task, job.spec.method,
                           job.spec.budget_env_steps, steps_done)
        if priced is None or priced[0] <= left_s:
            jobs.remove(job)
            return job
    return None


__all__ = [
    "Adoption",
    "MeasuredSpeeds",
    "RemainingEstimate",
    "RunJob",
    "RunOutcome",
    "StudyReport",
    "StudyStatus",
    "adopt_from",
    "adopt_runs",
    "claim_run",
    "copied_runs",
    "estimate_remaining",
    "execute_run",
    "is_claimed",
    "price_run",
    "read_index",
    "run_state",
    "run_study",
    "study_status",
]
