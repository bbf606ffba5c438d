"""benchmark.core.phases: phase timers add wall time only inside timing_phases, on a clock
the test drives by hand."""

from __future__ import annotations

import pytest

from benchmark.core import phases


class _Clock:
    """perf_counter stand-in: each call returns the next of the given times."""

    def __init__(self, *times: float) -> None:
        self.times = list(times)
        self.calls = 0

    def __call__(self) -> float:
        self.calls += 1
        return self.times.pop(0)


def test_phases_add_their_time_per_name(monkeypatch) -> None:
    clock = _Clock(1.0, 1.5, 2.0, 4.0, 10.0, 10.25)
    monkeypatch.setattr(phases.time, "perf_counter", clock)
    with phases.timing_phases() as totals:
        with phases.phase("a"):
            pass
        with phases.phase("b"):
            pass
        with phases.phase("a"):
            pass
    assert totals == {"a": 0.5 + 0.25, "b": 2.0}
    assert clock.calls == 6


def test_outside_a_profile_phases_read_no_clock(monkeypatch) -> None:
    clock = _Clock()
    monkeypatch.setattr(phases.time, "perf_counter", clock)
    with phases.phase("a"):
        pass
    assert clock.calls == 0
    # A phase entered outside a profile adds nothing to a later one.
    with phases.timing_phases() as totals:
        pass
    assert totals == {}


def test_a_phase_that_raises_still_counts(monkeypatch) -> None:
    monkeypatch.setattr(phases.time, "perf_counter", _Clock(0.0, 3.0))
    with phases.timing_phases() as totals, pytest.raises(KeyError), phases.phase("failing"):
        raise KeyError("x")
    assert totals == {"failing": 3.0}


def test_timing_phases_is_not_reentrant_and_ends_cleanly() -> None:
    with phases.timing_phases(), pytest.raises(RuntimeError, match="already active"), \
            phases.timing_phases():
        pass
    # An error inside the block ends the profile: a new one can start.
    with pytest.raises(ValueError), phases.timing_phases():
        raise ValueError("inside")
    with phases.timing_phases() as totals, phases.phase("after"):
        pass
    assert set(totals) == {"after"}
