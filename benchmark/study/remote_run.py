"""A study run trained away from the study directory: the Ray executor's default, so that
no worker needs to see that directory (no shared file system).

- **The worker** (:func:`train_remotely`) trains in a scratch directory of its own node
  (:func:`benchmark.study.jobs.execute_run`, unchanged), ships the whole run directory
  (:class:`benchmark.run.snapshot.RunSnapshot`: run.json, curve, status, checkpoint, kept
  policies) through a :class:`CheckpointChannel` after every checkpoint it saves, and
  returns the finished run as its result (:class:`RemoteResult`).
- **The inbox** (:class:`CheckpointInbox`, a Ray actor pinned to the driver's node) keeps
  each run's last shipped snapshot. A resubmitted task (Ray retries one whose node died)
  starts from it: the attempt resumes where the last shipped checkpoint left off. Each
  attempt gets a number; a superseded attempt's ships are refused.
- **The driver** (:class:`StudyWriter`) alone writes the study directory: it claims each
  run directory while the run is out (``claim.lock``, as a local worker would), seeds the
  inbox with what the directory holds (a study resumed), writes each shipped snapshot and
  the final one atomically, and never writes a finished run twice.

A ship that fails (the object store full, a serialisation or RPC error) is no failure of
the run: it stops the training as an interruption (the scratch status says 'interrupted',
not 'failed') and the task raises :class:`ShipError`, which Ray retries like a lost node;
spent retries leave the run's directory at its last shipped checkpoint, resumed by the next
invocation. The run is shipped once more as it ends (status 'done' is written after its last
checkpoint), so a finished task that Ray runs again settles at once.

Why an actor rather than the task's return value alone: a return value exists only once
the task ends, and a Ray task retried after its node died starts from its first line; a
checkpoint must reach the driver's node while the run goes on. The ship is synchronous
(the worker waits for the inbox to hold it), so "the last shipped checkpoint" is exactly
what a retry resumes from.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import tempfile
from pathlib import Path
from typing import Any, Protocol

from benchmark.run.snapshot import RunSnapshot, read_snapshot, restore_snapshot, write_snapshot
from benchmark.study.jobs import (
    CLAIM_FILE,
    RunJob,
    RunOutcome,
    claim_run,
    execute_run,
    settled_outcome,
)
from benchmark.study.spec import import_plugins


class CheckpointChannel(Protocol):
    """How a worker reaches the driver's inbox (a Ray actor handle's calls, or the inbox
    itself in one process)."""

    def begin(self, run_id: str) -> tuple[int, RunSnapshot | None]:
        """Start an attempt at the run: its number and the snapshot to start from."""

    def ship(self, run_id: str, attempt: int, snapshot: RunSnapshot) -> bool:
        """Hand over a checkpointed snapshot; False if this attempt was superseded."""


class CheckpointInbox:
    """The driver-side end of the channel: per run out, the last snapshot shipped (or the
    one the study directory held when it was submitted) and the current attempt."""

    def __init__(self) -> None:
        self._latest: dict[str, RunSnapshot | None] = {}
        self._attempts: dict[str, int] = {}
        self._unwritten: dict[str, RunSnapshot] = {}

    def open(self, run_id: str, snapshot: RunSnapshot | None) -> None:
        """The driver submits a run, starting from ``snapshot`` (None: from scratch)."""
        if snapshot is not None and snapshot.run_id != run_id:
            raise ValueError(f"snapshot of run {snapshot.run_id} opened as run {run_id}")
        self._latest[run_id] = snapshot
        self._attempts[run_id] = 0

    def begin(self, run_id: str) -> tuple[int, RunSnapshot | None]:
        if run_id not in self._latest:
            raise ValueError(f"run {run_id} was not opened by the driver (a task of an "
                             "earlier study invocation?)")
        self._attempts[run_id] += 1
        return self._attempts[run_id], self._latest[run_id]

    def ship(self, run_id: str, attempt: int, snapshot: RunSnapshot) -> bool:
        if self._attempts.get(run_id) != attempt or snapshot.run_id != run_id:
            return False
        self._latest[run_id] = self._unwritten[run_id] = snapshot
        return True

    def take(self) -> list[RunSnapshot]:
        """The snapshots shipped since the last call, the newest per run (for the driver to
        write)."""
        taken = list(self._unwritten.values())
        self._unwritten.clear()
        return taken

    def close(self, run_id: str) -> None:
        """The run is back (finished, or given up): forget it."""
        for held in (self._latest, self._attempts, self._unwritten):
            held.pop(run_id, None)


class ShipError(RuntimeError):
    """What a worker's task raises when a ship to the driver failed: not the run's failure
    (the driver keeps the last checkpoint that reached it; a retry resumes from there)."""


class _ShipInterrupted(BaseException):
    """A failed ship, raised through the training as an interruption: ``train_run`` records
    an ``Exception`` as the run failing (status 'failed', skipped by every later invocation),
    anything else as 'interrupted' (resumable)."""


@dataclasses.dataclass(frozen=True)
class RemoteResult:
    """What a worker returns: how the attempt ended and the run directory it left."""

    outcome: RunOutcome
    snapshot: RunSnapshot | None
    """None when nothing was written (e.g. the run could not be claimed in scratch)."""


def train_remotely(job: RunJob, channel: CheckpointChannel,
                   scratch_root: Path | str | None = None) -> RemoteResult:
    """Train ``job`` in a scratch directory (under ``scratch_root``, default the system's
    temp directory), from the snapshot the channel gives; ship the directory after each
    checkpoint; return it at the end. Only the name of ``job.directory`` is used."""
    import_plugins(job.plugins)  # the run's identity needs its method registered
    run_id = job.spec.run_id
    attempt, start_from = channel.begin(run_id)
    shipped = [start_from]
    with tempfile.TemporaryDirectory(prefix="railbench-run-", dir=scratch_root) as scratch:
        directory = Path(scratch) / Path(job.directory).name
        directory.mkdir()
        if start_from is not None:
            restore_snapshot(start_from, directory)

        def ship() -> None:
            try:
                snapshot = read_snapshot(directory)
                channel.ship(run_id, attempt, snapshot)
            except Exception as error:
                raise _ShipInterrupted from error
            shipped[0] = snapshot

        try:
            outcome = execute_run(dataclasses.replace(job, directory=str(directory)),
                                  on_checkpoint=ship)
        except _ShipInterrupted as interrupted:
            cause = interrupted.__cause__
            raise ShipError(f"run {run_id}: a checkpoint could not be shipped to the driver "
                             f"({type(cause).__name__}: {cause}); the driver keeps the last "
                             "one that reached it") from cause
        final = read_snapshot(directory) if (directory / "run.json").exists() else None
        if final is not None and final != shipped[0]:
            # The last checkpoint went before status 'done' was written: ship the run as it
            # ended, for a task run again (its return lost with its node) to settle at once
            # rather than resume at the budget. A failure here loses nothing: the result
            # below carries the same.
            with contextlib.suppress(Exception):
                channel.ship(run_id, attempt, final)
    return RemoteResult(outcome, final)


class StudyWriter:
    """The driver's bookkeeping of the runs it sends out (see the module docstring)."""

    def __init__(self, inbox: Any) -> None:
        """``inbox``: an object with :class:`CheckpointInbox`'s ``open``, ``take`` and
        ``close`` (the inbox itself, or a client of the Ray actor)."""
        self.inbox = inbox
        self._claims: dict[str, contextlib.ExitStack] = {}
        self._directories: dict[str, Path] = {}
        self._inbox_lost = False

    def _inbox_unreachable(self, error: Exception) -> None:
        """Say once that a call to the inbox failed while runs were released (its actor died
        with its node, or was killed): nothing more reaches the study directory from it."""
        if not self._inbox_lost:
            self._inbox_lost = True
            print(f"railbench: the checkpoint inbox is unreachable ({type(error).__name__}: "
                  f"{error}); each run still out keeps its last checkpoint written here",
                  file=sys.stderr)

    def open(self, job: RunJob) -> RunOutcome | None:
        """Claim the run's directory and seed the inbox from it; an outcome instead when the
        run needs no task (claimed by another runner, done, failed)."""
        directory = Path(job.directory)
        claim = contextlib.ExitStack()
        if not claim.enter_context(claim_run(directory)):
            claim.close()
            return RunOutcome(job.spec.run_id, "locked")
        settled = settled_outcome(job, directory)
        if settled is not None:
            claim.close()
            return settled
        start_from = read_snapshot(directory) if (directory / "run.json").exists() else None
        self.inbox.open(job.spec.run_id, start_from)
        self._claims[job.spec.run_id] = claim
        self._directories[job.spec.run_id] = directory
        return None

    def write(self, snapshot: RunSnapshot) -> bool:
        """Write a snapshot of a run out into its directory (False: already finished there,
        or not a run out)."""
        directory = self._directories.get(snapshot.run_id)
        if directory is None:
            return False
        return write_snapshot(snapshot, directory, keep=(CLAIM_FILE,))

    def write_shipped(self) -> int:
        """Write what the inbox holds; the number of snapshots written."""
        return sum(self.write(snapshot) for snapshot in self.inbox.take())

    def finish(self, run_id: str, result: RemoteResult | None,
               error: str | None = None) -> RunOutcome:
        """The run is back: write its final snapshot (after any shipped one), release it.
        ``result`` None: the task failed for good (``error`` says why); the directory keeps
        the last shipped checkpoint, so a later invocation resumes from it."""
        outcome = RunOutcome(run_id, "failed", error) if result is None else result.outcome
        try:
            self.write_shipped()
            if result is not None and result.snapshot is not None:
                self.write(result.snapshot)
        except (OSError, ValueError) as write_error:
            outcome = RunOutcome(run_id, "failed", f"the driver could not write the run: "
                                                   f"{type(write_error).__name__}: {write_error}")
        finally:
            self.release(run_id)
        return outcome

    def release(self, run_id: str) -> None:
        """Release a run's claim and forget it (in the inbox too, if it is reachable)."""
        self._directories.pop(run_id, None)
        claim = self._claims.pop(run_id, None)
        if claim is not None:
            claim.close()
        try:
            self.inbox.close(run_id)
        except Exception as error:
            self._inbox_unreachable(error)

    def close(self) -> None:
        """Write what was shipped (if the inbox is reachable), then release every run still
        out (each resumes from its last checkpoint written here on the next invocation)."""
        try:
            try:
                taken = self.inbox.take()
            except Exception as error:
                self._inbox_unreachable(error)
                taken = []
            for snapshot in taken:
                self.write(snapshot)
        finally:
            for run_id in list(self._claims):
                self.release(run_id)
