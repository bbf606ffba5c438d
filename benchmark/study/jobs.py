"""One run of a study: the job a worker gets, the claim that keeps two processes off the
same run, and its execution (train or resume, failures recorded, never raised).

The executors (``benchmark.study.executors``) run :func:`execute_run` in their workers; the
runner (``benchmark.study.runner``) plans the jobs. Neither imports the other's internals.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import os
import platform
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from benchmark.core.evaluation import DEFAULT_KEEP_POLICIES_AT
from benchmark.run.checkpoint import resolve_checkpoint_every_s
from benchmark.run.directory import read_status
from benchmark.run.snapshot import left_beside
from benchmark.run.spec import RunSpec
from benchmark.run.train import train_run
from benchmark.study.spec import import_plugins

CLAIM_FILE = "claim.lock"


# ----- one run, in a worker ---------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RunJob:
    """What a worker needs to train one run (picklable, executor-independent)."""

    spec: RunSpec
    directory: str
    deadline_unix_s: float | None = None
    """Stop (after a checkpointed evaluation) once the clock passes this (``--max-hours``)."""
    retry_failed: bool = False
    """Train a run that failed before, instead of reporting its failure."""
    plugins: tuple[str, ...] = ()
    """Modules to import first (third-party methods)."""
    command: tuple[str, ...] = ()
    """The study command line (recorded in the run's provenance)."""
    keep_policies_at: tuple[int, ...] = DEFAULT_KEEP_POLICIES_AT
    """Env steps whose policy the run keeps (the study's ``keep_policies_at``)."""
    checkpoint_every_s: float | None = dataclasses.field(
        default_factory=resolve_checkpoint_every_s)
    """Seconds of training between checkpoints besides those at evaluations (None: at
    evaluations only); resolved where the job is made (the runner, from
    ``RAILBENCH_CHECKPOINT_EVERY_S`` or the default), so every worker of a cluster keeps
    the runner's setting."""


@dataclasses.dataclass(frozen=True)
class RunOutcome:
    """How one attempt at a run ended."""

    run_id: str
    state: str
    """done | failed | stopped (time budget) | locked (another process trains it)."""
    reason: str | None = None
    host: str = ""
    seconds: float = 0.0
    trained: bool = False
    """Whether this attempt trained (a run another runner finished meanwhile is "done" too,
    but not trained by this one)."""


def _put_back_moved_aside(directory: Path) -> bool:
    """A missing run directory that a snapshot write killed between its two renames moved
    aside (:mod:`benchmark.run.snapshot`), put back; False if its writer may be alive,
    between them (it holds the claim on the moved directory's lock file)."""
    if directory.exists():
        return True
    _, aside = left_beside(directory)
    if not aside:
        return True
    with contextlib.suppress(OSError):  # its writer finished meanwhile, or another put it back
        if any(is_claimed(path) for path in aside):
            return False
        max(aside, key=lambda path: path.stat().st_mtime).rename(directory)
    return True


def _remove_left_beside(directory: Path) -> None:
    """Remove what killed snapshot writes left beside a claimed run directory: the claim
    holder is its only writer, so none of it is in use."""
    staged, aside = left_beside(directory)
    for path in staged + aside:
        shutil.rmtree(path, ignore_errors=True)


@contextlib.contextmanager
def claim_run(directory: Path) -> Iterator[bool]:
    """Hold the run's claim while the block runs; yields False if another process holds it.
    A run directory that a killed driver's snapshot write left moved aside is put back
    first, and what such writes left beside it is removed once claimed."""
    if not _put_back_moved_aside(directory):
        yield False
        return
    directory.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(directory / CLAIM_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        os.ftruncate(descriptor, 0)
        os.write(descriptor, f"{platform.node()} pid {os.getpid()} since "
                             f"{time.strftime('%Y-%m-%dT%H:%M:%S')}\n".encode())
        try:
            _remove_left_beside(directory)
            yield True
        finally:
            fcntl.flock(descriptor, fcntl.LOCK_UN)
    finally:
        os.close(descriptor)


def is_claimed(directory: Path) -> bool:
    """Whether some process holds the run's claim now."""
    path = directory / CLAIM_FILE
    if not path.exists():
        return False
    descriptor = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(descriptor)
    return False


def settled_outcome(job: RunJob, directory: Path) -> RunOutcome | None:
    """The outcome of a claimed run that needs no training (done, or failed and not to be
    retried), read from its directory; None if it is to be trained."""
    status = read_status(directory)
    if status["state"] == "done":
        return RunOutcome(job.spec.run_id, "done", host=platform.node())
    if status["state"] == "failed" and not job.retry_failed:
        return RunOutcome(job.spec.run_id, "failed", status.get("reason"), host=platform.node())
    return None


def execute_run(job: RunJob, on_checkpoint: Callable[[], None] | None = None) -> RunOutcome:
    """Claim, train (or resume) and release one run; never raises for a failing run.
    ``on_checkpoint``: called after each checkpoint (``train_run``'s)."""
    import_plugins(job.plugins)
    directory = Path(job.directory)
    start = time.perf_counter()
    host = platform.node()
    with claim_run(directory) as claimed:
        if not claimed:
            return RunOutcome(job.spec.run_id, "locked", host=host)
        settled = settled_outcome(job, directory)
        if settled is not None:
            return settled

        def past_deadline(_record: Any) -> bool:
            return job.deadline_unix_s is not None and time.time() >= job.deadline_unix_s

        try:
            result = train_run(job.spec, directory, progress=False,
                               command=list(job.command) or None, on_record=past_deadline,
                               checkpoint_every_s=job.checkpoint_every_s or 0.0,
                               keep_policies_at=job.keep_policies_at,
                               on_checkpoint=on_checkpoint)
        except Exception as error:  # recorded in status.json by train_run
            return RunOutcome(job.spec.run_id, "failed", f"{type(error).__name__}: {error}",
                              host, time.perf_counter() - start)
        state = "stopped" if result.stopped_early else "done"
        return RunOutcome(job.spec.run_id, state, host=host,
                          seconds=time.perf_counter() - start, trained=True)
