"""Carry a tuning protocol's state across machines: ``railbench tune snapshot`` copies the
workers' SQLite storage and their finished runs' records into a folder that can be committed
(``results/tuning/state``); ``railbench tune restore`` puts them back under a new runs
folder, so the workers started there go on where the old machine stopped.

Only what is finished travels: the storage (a consistent copy taken with SQLite's backup API
while the workers write) and, per trial, the run directories whose ``status.json`` says
``done``, without checkpoints. A trial that was running when the snapshot was taken is a dead
worker's once restored: the workers fail it and retry it once, and the retry reuses its
finished runs and trains the rest from the start.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path

from benchmark.common.fileio import atomic_output

STORAGE_FILE = "tuning.db"
"""The storage's file name in a state folder and in a runs folder."""
RECORD_FILES = ("curve.jsonl", "run.json", "status.json")
"""What a finished run's record is (its checkpoint is left behind)."""
SQLITE_PREFIX = "sqlite:///"


class TuneStateError(ValueError):
    """A snapshot or restore that cannot be done as asked (the message says why)."""


def sqlite_path(storage: str) -> Path:
    """The database file of a ``sqlite:///`` URL (``sqlite:////abs/path.db`` is absolute)."""
    if not storage.startswith(SQLITE_PREFIX):
        raise TuneStateError(f"--storage {storage!r}: a snapshot copies a SQLite storage "
                             f"({SQLITE_PREFIX}/abs/path.db); dump other databases with their "
                             "own tools")
    return Path(storage[len(SQLITE_PREFIX):])


def finished_runs(runs_dir: Path) -> Iterator[Path]:
    """Run directories under ``runs_dir`` (``<study>/trial-<k>/<run>``) whose status is done."""
    for status in sorted(runs_dir.glob("*/trial-*/*/status.json")):
        try:
            state = json.loads(status.read_text()).get("state")
        except (OSError, json.JSONDecodeError):
            continue  # being written: not finished
        if state == "done":
            yield status.parent


def _backup(source: Path, target: Path) -> None:
    """A consistent copy of the SQLite file ``source`` at ``target``, written atomically."""
    if not source.is_file():
        raise TuneStateError(f"{source}: no SQLite storage there")
    # closing(): a connection's own context manager commits but leaves it open
    with atomic_output(target) as temporary, \
            closing(sqlite3.connect(f"file:{source}?mode=ro", uri=True, timeout=60)) as reader, \
            closing(sqlite3.connect(temporary)) as writer:
        reader.backup(writer)


def _copy_record(run: Path, target: Path) -> None:
    for name in RECORD_FILES:
        if (run / name).exists():
            with atomic_output(target / name) as temporary:
                shutil.copyfile(run / name, temporary)


def snapshot(storage: str, runs_dir: Path | str, state_dir: Path | str) -> tuple[Path, int]:
    """Copy the storage and every finished run's record into ``state_dir``; returns the
    storage copy and the number of runs copied. Runs already in ``state_dir`` are
    refreshed."""
    runs_dir, state_dir = Path(runs_dir), Path(state_dir)
    target = state_dir / STORAGE_FILE
    _backup(sqlite_path(storage), target)
    copied = 0
    for run in finished_runs(runs_dir):
        _copy_record(run, state_dir / run.relative_to(runs_dir))
        copied += 1
    return target, copied


def restore(state_dir: Path | str, runs_dir: Path | str) -> tuple[Path, int]:
    """Put a snapshot back under ``runs_dir`` (the workers' ``--out``, their storage then
    ``sqlite:///<runs_dir>/tuning.db``); refuses a runs folder that already has a storage,
    so live state is never overwritten. Returns the storage and the number of runs."""
    state_dir, runs_dir = Path(state_dir), Path(runs_dir)
    source = state_dir / STORAGE_FILE
    if not source.is_file():
        raise TuneStateError(f"{state_dir}: no {STORAGE_FILE}; is it a `railbench tune "
                             "snapshot` folder?")
    target = runs_dir / STORAGE_FILE
    if target.exists():
        raise TuneStateError(f"{target}: a storage is already there; restore into an empty "
                             "runs folder (or move it away first)")
    restored = 0
    for run in finished_runs(state_dir):
        _copy_record(run, runs_dir / run.relative_to(state_dir))
        restored += 1
    _backup(source, target)  # last: a storage present means the restore finished
    return target, restored
