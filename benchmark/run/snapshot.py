"""A run directory as data (:class:`RunSnapshot`), and its atomic write into a directory.

A Ray worker that trains away from the study directory (the Ray executor's default,
:mod:`benchmark.study.remote_run`) ships its run to the driver this way at each
checkpoint and at the end; the driver alone writes it into the study directory
(:func:`write_snapshot`): a whole new directory staged beside the old one, then swapped in
by one rename, so a reader sees the run as one snapshot or the next, never a mix. A writer
killed midway leaves its staging (``.<name>.<random>``) beside the run directory, and where
the swap takes two renames, perhaps the old directory moved aside (``.<name>.old.<random>``)
with none in its place: :func:`left_beside` finds them, for the run's next claim to put the
old directory back and remove the rest (:func:`benchmark.study.jobs.claim_run`); no reader
takes them for runs (:func:`benchmark.run.directory.find_run_directories`).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import errno
import json
import os
import re
import secrets
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from benchmark.run.directory import POLICIES_DIR, RUN_FILES, read_status

_POLICY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*\.pt")


def _check_name(name: str) -> None:
    """A snapshot holds the run files and kept policies only: nothing that could land
    outside the run directory (``..``, absolute paths) or be another tool's file."""
    if name in RUN_FILES:
        return
    folder, _, file = name.partition("/")
    if folder == POLICIES_DIR and _POLICY_NAME.fullmatch(file) and ".." not in file:
        return
    raise ValueError(f"run snapshot: {name!r} is not a run file ({', '.join(RUN_FILES)}) "
                     f"nor a kept policy ({POLICIES_DIR}/<label>.pt)")


@dataclasses.dataclass(frozen=True)
class RunSnapshot:
    """A run directory's files (relative POSIX path -> bytes): run.json, curve.jsonl,
    status.json, checkpoint.pt and the kept policies, as far as the run has them."""

    files: Mapping[str, bytes]

    def __post_init__(self) -> None:
        for name, data in self.files.items():
            _check_name(name)
            if not isinstance(data, bytes):
                raise ValueError(f"run snapshot: {name} holds {type(data).__name__}, not bytes")
        if "run.json" not in self.files:
            raise ValueError("run snapshot without run.json: not a run")
        try:
            record = json.loads(self.files["run.json"])
            record["run_id"]
        except (ValueError, KeyError, TypeError) as error:
            raise ValueError(f"run snapshot: run.json is not a run record ({error})") from None

    @property
    def run_id(self) -> str:
        """The run's identity, as its run.json says."""
        return str(json.loads(self.files["run.json"])["run_id"])

    @property
    def status(self) -> dict[str, Any]:
        """Its status.json (``{"state": "pending"}`` if it has none yet)."""
        data = self.files.get("status.json")
        return json.loads(data) if data is not None else {"state": "pending"}

    @property
    def nbytes(self) -> int:
        """Bytes it holds (what shipping it costs)."""
        return sum(len(data) for data in self.files.values())


def read_snapshot(directory: Path | str) -> RunSnapshot:
    """The snapshot of a run directory (its claim, progress and temp files left out)."""
    directory = Path(directory)
    files = {name: (directory / name).read_bytes() for name in RUN_FILES
             if (directory / name).is_file()}
    policies = directory / POLICIES_DIR
    if policies.is_dir():
        for path in sorted(policies.iterdir()):
            if path.is_file() and _POLICY_NAME.fullmatch(path.name):
                files[f"{POLICIES_DIR}/{path.name}"] = path.read_bytes()
    return RunSnapshot(files)


def restore_snapshot(snapshot: RunSnapshot, directory: Path | str) -> Path:
    """Write the snapshot's files into ``directory`` (made if missing; each file synced),
    with the modes of a run trained there: folders ``mkdir``'s, files 0644 (as
    :func:`benchmark.common.fileio.atomic_output` leaves them)."""
    directory = Path(directory)
    for name, data in snapshot.files.items():
        path = directory / name
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.chmod(path, 0o644)
    return directory


_LEFT_BESIDE = r"(old\.)?[a-z0-9_]{8}"
"""What follows ``.<name>.`` in the names of a write's staging directory and of the old
directory its swap moved aside (``old.``): eight characters (of tempfile's alphabet, which
:func:`_new_sibling`'s hex digits are in), never a dot."""


def _new_sibling(directory: Path, tag: str = "") -> Path:
    """A new empty folder beside ``directory``, ``.<name>.<tag><8 hex digits>``. Made by
    ``mkdir``, so with the mode any run directory gets (0777 less the umask; ``mkdtemp``'s
    0700 would shut other users of a shared study directory out of the runs)."""
    while True:
        path = directory.parent / f".{directory.name}.{tag}{secrets.token_hex(4)}"
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path


def left_beside(directory: Path | str) -> tuple[list[Path], list[Path]]:
    """What writes of ``directory`` killed midway left beside it: the staging directories
    and the old directories moved aside by a two-rename swap, each sorted by name."""
    directory = Path(directory)
    pattern = re.compile(re.escape(f".{directory.name}.") + _LEFT_BESIDE)
    staged: list[Path] = []
    aside: list[Path] = []
    with contextlib.suppress(FileNotFoundError):
        for path in sorted(directory.parent.iterdir()):
            match = pattern.fullmatch(path.name)
            if match and path.is_dir() and not path.is_symlink():
                (aside if match.group(1) else staged).append(path)
    return staged, aside


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _exchange(first: Path, second: Path) -> bool:
    """Swap two directories in one step (Linux ``renameat2(RENAME_EXCHANGE)``); False where
    the C library or file system cannot (the caller then renames twice)."""
    libc = ctypes.CDLL(None, use_errno=True)
    renameat2 = getattr(libc, "renameat2", None)
    if renameat2 is None:
        return False
    if renameat2(_AT_FDCWD, os.fsencode(first), _AT_FDCWD, os.fsencode(second),
                 _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(second))


def _recorded_run_id(directory: Path) -> str | None:
    try:
        return str(json.loads((directory / "run.json").read_text())["run_id"])
    except FileNotFoundError:
        return None
    except (ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{directory / 'run.json'}: not a run record ({error})") from None


def write_snapshot(snapshot: RunSnapshot, directory: Path | str,
                   keep: Iterable[str] = ()) -> bool:
    """Make ``directory`` hold ``snapshot``, atomically: staged in a temp directory beside
    it, then swapped in by one rename. Deduplicated by run id: a directory that already
    holds this run finished is left as it is (False: nothing written; a retried task whose
    first attempt finished does not write twice); one that holds another run is refused.
    ``keep``: files of the old directory carried into the new one as hard links (the
    driver's ``claim.lock``: the same file, so the lock held on it stays held)."""
    directory = Path(directory)
    held = _recorded_run_id(directory)
    if held is not None and held != snapshot.run_id:
        raise ValueError(f"{directory} holds run {held}, not run {snapshot.run_id}: a snapshot "
                         "is written only into its own run's directory")
    if held is not None and read_status(directory)["state"] == "done":
        return False
    directory.parent.mkdir(parents=True, exist_ok=True)
    staging = _new_sibling(directory)
    try:
        restore_snapshot(snapshot, staging)
        for name in keep:
            if (directory / name).exists():
                os.link(directory / name, staging / name)
        if not directory.exists():
            staging.rename(directory)
            return True
        if not _exchange(staging, directory):
            # No atomic swap here: move the old one aside first (a reader in between sees
            # no run directory, i.e. a pending run; never a mix of two snapshots). Killed
            # in between, the old one is put back by the run's next claim (left_beside).
            aside = _new_sibling(directory, "old.")
            aside.rmdir()
            directory.rename(aside)
            staging.rename(directory)
            staging = aside
        return True
    finally:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(staging)
