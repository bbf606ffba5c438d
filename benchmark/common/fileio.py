"""Writing result files atomically: a reader never sees a half-written file, and a failed
write leaves nothing behind. Every stage writes its files through this module."""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
from collections.abc import Iterator
from pathlib import Path


def temp_prefix(name: str) -> str:
    """How every temp file :func:`atomic_output` makes for the file ``name`` starts
    (``.<name>.``): what recognises a killed writer's leftovers."""
    return f".{name}."


@contextlib.contextmanager
def atomic_output(path: Path | str) -> Iterator[Path]:
    """A temp path beside ``path`` (same suffix, so writers that read it still work) to
    write to; on success it is synced and renamed over ``path``, on any exception removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Ctrl-C or SIGTERM between creating the temp file and the try below would leave it
    # behind: hold those signals for that moment (they are delivered right after).
    stop_signals = {signal.SIGINT, signal.SIGTERM}
    held = signal.pthread_sigmask(signal.SIG_BLOCK, stop_signals)
    try:
        fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path.name), suffix=path.suffix,
                                   dir=path.parent)
        os.close(fd)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
    try:
        yield Path(tmp)
        with open(tmp, "rb") as file:
            os.fsync(file.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are shared files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_output`)."""
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: Path | str, text: str) -> Path:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))
