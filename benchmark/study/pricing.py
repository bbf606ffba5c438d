"""A study's runs priced at measured speeds: the wall seconds per env step (per run for an
offline method) of finished runs of the same task and method (:class:`MeasuredSpeeds`,
:func:`finished_speeds`), else scaled from another task (:func:`price_run`); what
``railbench study status`` prints (:class:`RemainingEstimate`) and ``study run --fit``
and a leaderboard entry's plan go by."""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Sequence
from pathlib import Path

from benchmark.run.directory import find_run_directories, read_run_record, read_status

PRICED_BY_ANALOGY = "by analogy: "
"""How :attr:`RemainingEstimate.priced_from` marks a price scaled from another task."""


@dataclasses.dataclass
class MethodPrice:
    """One task and method of a grid: its runs, and their single-core hours."""

    runs: int = 0
    done_core_hours: float = 0.0
    remaining_core_hours: float = 0.0
    unpriced: int = 0
    """Unfinished runs with no measured speed (not in ``remaining_core_hours``)."""


@dataclasses.dataclass(frozen=True)
class RemainingEstimate:
    """The work of a study, priced at measured speeds: of its own finished runs, else of
    finished runs elsewhere (e.g. the committed record) of the same task and method."""

    core_hours: float
    """Single-core hours of the unfinished runs that could be priced."""
    done_core_hours: float
    """Single-core hours the study's finished runs took (their recorded wall time)."""
    unmeasured: dict[str, int]
    """Methods with unfinished runs but no finished run to measure -> their run count
    (not priced: methods differ too much in speed to guess)."""
    priced_from: dict[str, str]
    """``task/method`` -> where its speed was measured: 'this study' or a reference root."""
    by_method: dict[str, MethodPrice] = dataclasses.field(default_factory=dict)
    """``task/method`` -> its runs' price, done and remaining."""

    @property
    def grid_core_hours(self) -> float:
        """The whole grid's price: finished runs as they took, the rest as estimated (a
        lower bound while some methods are unmeasured)."""
        return self.done_core_hours + self.core_hours

    def wall_hours(self, workers: int) -> float:
        """Core hours over ``workers`` (a lower bound: runs are not split across workers)."""
        return self.core_hours / max(1, workers)


class MeasuredSpeeds:
    """Wall seconds per env step (per run for budget-0 methods) by (task, method)."""

    def __init__(self) -> None:
        self.per_step: dict[tuple[str, str], list[float]] = collections.defaultdict(list)
        self.per_run: dict[tuple[str, str], list[float]] = collections.defaultdict(list)

    def add(self, task: str, method: str, budget_env_steps: int, wall_s: float) -> None:
        self.per_run[(task, method)].append(wall_s)
        if budget_env_steps > 0:
            self.per_step[(task, method)].append(wall_s / budget_env_steps)

    def price(self, task: str, method: str, budget_env_steps: int,
              steps_done: int) -> float | None:
        """Seconds left of a run, or None where nothing was measured."""
        key = (task, method)
        if budget_env_steps == 0:
            runs = self.per_run.get(key)
            return sum(runs) / len(runs) if runs else None
        steps = self.per_step.get(key)
        if not steps:
            return None
        return max(0, budget_env_steps - steps_done) * sum(steps) / len(steps)

    def _mean_step(self, task: str, method: str) -> float | None:
        steps = self.per_step.get((task, method))
        return sum(steps) / len(steps) if steps else None

    def price_by_analogy(self, task: str, method: str, budget_env_steps: int,
                         steps_done: int) -> tuple[float, str] | None:
        """Seconds left of a run of a method measured only on other tasks: its speed there,
        times how much slower ``task`` is than that task for the methods measured on both
        (the env's share of a step differs between tasks); a budget-0 method's time per run
        as measured. None without such a measurement."""
        if budget_env_steps == 0:  # no env steps (bc): its time on another task as it is
            for other in sorted({t for t, m in self.per_run if m == method and t != task}):
                runs = self.per_run[(other, method)]
                return sum(runs) / len(runs), f"{method} on {other}, per run"
            return None
        for other in sorted({t for t, m in self.per_step if m == method and t != task}):
            shared = sorted(m for t, m in self.per_step
                            if t == task and (other, m) in self.per_step)
            if not shared:
                continue
            ratios = [self._mean_step(task, m) / self._mean_step(other, m) for m in shared]
            per_step = self._mean_step(other, method) * sum(ratios) / len(ratios)
            return (max(0, budget_env_steps - steps_done) * per_step,
                    f"{method} on {other}, scaled by {task}/{other} of {', '.join(shared)}")
        return None

    def merged(self, other: MeasuredSpeeds) -> MeasuredSpeeds:
        both = MeasuredSpeeds()
        for source in (self, other):
            for key, values in source.per_step.items():
                both.per_step[key] += values
            for key, values in source.per_run.items():
                both.per_run[key] += values
        return both


def finished_speeds(roots: Sequence[Path | str]) -> MeasuredSpeeds:
    speeds = MeasuredSpeeds()
    for root in roots:
        if not Path(root).exists():
            continue
        for directory in find_run_directories(root):
            status = read_status(directory)
            if status["state"] != "done" or not status.get("wall_s"):
                continue
            spec = read_run_record(directory)["spec"]
            speeds.add(spec["task"], spec["method"], int(spec["budget_env_steps"]),
                       float(status["wall_s"]))
    return speeds


def price_run(own: MeasuredSpeeds, reference: MeasuredSpeeds, reference_label: str,
              task: str, method: str, budget_env_steps: int,
              steps_done: int) -> tuple[float, str] | None:
    """Seconds left of an unfinished run and where its speed was measured: at the speed
    of ``own`` (the study's finished runs, 'this study'), else of ``reference`` (labelled
    ``reference_label``), else by analogy (:meth:`MeasuredSpeeds.price_by_analogy` over
    both); None where neither measured the method."""
    for speeds, source in ((own, "this study"), (reference, reference_label)):
        seconds = speeds.price(task, method, budget_env_steps, steps_done)
        if seconds is not None:
            return seconds, source
    analogy = own.merged(reference).price_by_analogy(task, method, budget_env_steps,
                                                     steps_done)
    if analogy is not None:
        return analogy[0], PRICED_BY_ANALOGY + analogy[1]
    return None
