"""Named phases of a training loop, timed only while a profile asks for them.

The core wraps each phase of a cycle (acting, env steps, replay sampling, the update's
parts) in ``with phase("name"):``. Outside :func:`timing_phases` that costs one global
look-up; inside it adds the phase's wall time to a table, without the per-operator cost
of ``torch.profiler`` (which doubles the time of an update made of small operators).
Phases must not nest.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

_totals: dict[str, float] | None = None


class _Phase:
    """Context manager adding its wall time to the active table (if any)."""

    __slots__ = ("name", "start")

    def __init__(self, name: str) -> None:
        self.name = name
        self.start = 0.0

    def __enter__(self) -> None:
        if _totals is not None:
            self.start = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        if _totals is not None:
            _totals[self.name] = _totals.get(self.name, 0.0) + time.perf_counter() - self.start


def phase(name: str) -> _Phase:
    """``with phase("ddpg.target"): ...`` times the block while :func:`timing_phases` runs."""
    return _Phase(name)


@contextlib.contextmanager
def timing_phases() -> Iterator[dict[str, float]]:
    """Collect phase -> seconds for the duration of the block (not re-entrant)."""
    global _totals
    if _totals is not None:
        raise RuntimeError("timing_phases is already active")
    _totals = {}
    try:
        yield _totals
    finally:
        _totals = None
