"""Per-run learning-curve metrics: one registry, so every table, claim and the leaderboard
takes a metric by name.

A metric is a function of one run's :class:`Curve` (its evaluation points and its budget)
returning one number. Adding one is a function and a :func:`register` call here, plus a
test in ``tests/report/test_metrics.py``.

Conventions, fixed here for every output:

- A curve's points are its evaluations in env-step order; where one env step was evaluated
  twice (a resumed run's repeated record) the later record counts.
- The final evaluation (100 test episodes in the reduced protocol, at the budget) is the
  curve's point at the budget, with its 100-episode success: it enters ``auc`` as the last
  trapezoid's right end and is what ``final_success`` reads.
- ``auc`` is the area under success over [0, budget] by the trapezoid rule, divided by the
  budget (so 1.0 = solved from the first step). Between evaluations success is linear; a
  budget between two evaluations cuts the last trapezoid there (linear interpolation); the
  first point is taken back to step 0 when the curve starts later.
- ``steps_to_<x>`` is the env steps of the first evaluation at or above ``x``; a run that
  never reaches it (within its budget) is right-censored and scores its budget, so the
  value is min(T, budget), the quantity of a restricted mean; :func:`reached` says which
  runs reached it. Lower is better.
- ``success_at_<n>k`` is the success of the last evaluation at or before ``n`` thousand env
  steps (no interpolation: the value a run stopped there would have shown).
- ``auc_to_<n>k`` is ``auc`` over the first ``n`` thousand env steps alone (the budget cut
  to min(n k, budget), the same rules): the objective of a tuning trial that ran that long,
  read off a longer run.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike


@dataclasses.dataclass(frozen=True)
class Curve:
    """One run's evaluation curve: success at each evaluated env step, and its budget."""

    env_steps: np.ndarray
    """Env steps of each evaluation, strictly increasing after :func:`make_curve`."""
    success: np.ndarray
    """Success rate at each evaluation (the final one with its own episode count)."""
    budget: int
    """The run's training budget in env steps (0 for a method that trains offline)."""


def make_curve(env_steps: ArrayLike, success: ArrayLike, budget: int) -> Curve:
    """A :class:`Curve` from raw evaluation records: sorted by env step, the later record of
    a repeated step kept. Raises ``ValueError`` on an empty, ragged or non-finite curve."""
    steps = np.asarray(env_steps)
    # before the int cast, which turns a NaN (a gap in a float column) into -2**63 silently
    if steps.dtype.kind == "f" and not np.all(np.isfinite(steps)):
        raise ValueError("curve: non-finite env step")
    steps = steps.astype(np.int64).reshape(-1)
    values = np.asarray(success, dtype=float).reshape(-1)
    if steps.size == 0:
        raise ValueError("curve: no evaluation points")
    if steps.shape != values.shape:
        raise ValueError(f"curve: {steps.size} env steps but {values.size} success values")
    if not np.all(np.isfinite(values)):
        raise ValueError("curve: non-finite success value")
    if budget < 0:
        raise ValueError(f"curve: budget {budget} < 0")
    order = np.argsort(steps, kind="stable")  # stable: repeated steps keep record order
    steps, values = steps[order], values[order]
    last_of_step = np.append(steps[1:] != steps[:-1], True)
    return Curve(steps[last_of_step], values[last_of_step], int(budget))


def _within_budget(curve: Curve) -> tuple[np.ndarray, np.ndarray]:
    keep = curve.env_steps <= curve.budget
    if not keep.any():
        raise ValueError(f"curve: no evaluation at or before its budget {curve.budget}")
    return curve.env_steps[keep], curve.success[keep]


def final_success(curve: Curve) -> float:
    """Success of the last evaluation (at the budget, with the final evaluation's episodes)."""
    return float(curve.success[-1])


def auc(curve: Curve) -> float:
    """Normalised area under the success curve over [0, budget] (module docstring)."""
    steps, values = _within_budget(curve)
    if curve.budget == 0:
        return float(values[-1])
    if steps[-1] < curve.budget:  # the budget between evaluations: interpolate there
        later = curve.env_steps > curve.budget
        if later.any():
            at = int(np.argmax(later))
            x0, x1 = curve.env_steps[at - 1], curve.env_steps[at]
            y0, y1 = curve.success[at - 1], curve.success[at]
            end = y0 + (y1 - y0) * (curve.budget - x0) / (x1 - x0)
        else:
            raise ValueError(f"curve: last evaluation at {int(steps[-1])} env steps, before "
                             f"its budget {curve.budget} (an unfinished run)")
        steps = np.append(steps, curve.budget)
        values = np.append(values, end)
    if steps[0] > 0:
        steps = np.insert(steps, 0, 0)
        values = np.insert(values, 0, values[0])
    area = float(np.sum((steps[1:] - steps[:-1]) * (values[1:] + values[:-1]) / 2.0))
    return area / curve.budget


def steps_to(curve: Curve, threshold: float) -> float:
    """min(T, budget), T the env steps of the first evaluation with success >= threshold."""
    steps, values = _within_budget(curve)
    hits = np.flatnonzero(values >= threshold)
    return float(steps[hits[0]]) if hits.size else float(curve.budget)


def reached(curve: Curve, threshold: float) -> bool:
    """Whether any evaluation within the budget reached ``threshold`` (else censored)."""
    _, values = _within_budget(curve)
    return bool(np.any(values >= threshold))


def success_at(curve: Curve, env_steps: int) -> float:
    """Success of the last evaluation at or before ``env_steps``."""
    before = curve.env_steps <= env_steps
    if not before.any():
        raise ValueError(f"curve: no evaluation at or before {env_steps} env steps")
    return float(curve.success[before][-1])


def auc_to(curve: Curve, env_steps: int) -> float:
    """``auc`` of the curve's first ``env_steps`` (all of it when its budget is smaller)."""
    if env_steps < 0:
        raise ValueError(f"auc_to: env steps {env_steps} < 0")
    return auc(dataclasses.replace(curve, budget=min(env_steps, curve.budget)))


@dataclasses.dataclass(frozen=True)
class Metric:
    """A named per-run score of a learning curve."""

    name: str
    function: Callable[[Curve], float]
    higher_is_better: bool
    description: str
    """One line for table notes."""
    threshold: float | None = None
    """For a steps-to-threshold metric: the threshold (its runs may be censored)."""

    def __call__(self, curve: Curve) -> float:
        return self.function(curve)

    @property
    def censored(self) -> bool:
        return self.threshold is not None

    def reached(self, curve: Curve) -> bool:
        """Whether the run reached the threshold (always True for an uncensored metric)."""
        return True if self.threshold is None else reached(curve, self.threshold)

    @property
    def sign_note(self) -> str:
        return "higher is better" if self.higher_is_better else "lower is better"


_REGISTRY: dict[str, Metric] = {}
_STEPS_TO = re.compile(r"steps_to_(0?\.\d+|1(?:\.0+)?)\Z")
_SUCCESS_AT = re.compile(r"success_at_(\d+)k\Z")
_AUC_TO = re.compile(r"auc_to_(\d+)k\Z")


def register(metric: Metric) -> Metric:
    """Add a metric to the registry; its name must be new."""
    if metric.name in _REGISTRY:
        raise ValueError(f"metric {metric.name!r} is already registered")
    _REGISTRY[metric.name] = metric
    return metric


def steps_to_metric(threshold: float) -> Metric:
    name = f"steps_to_{threshold:g}"
    return Metric(name, lambda curve: steps_to(curve, threshold), higher_is_better=False,
                  description=f"env steps of the first evaluation with success >= "
                              f"{threshold:g}, min(T, budget) (censored at the budget)",
                  threshold=threshold)


def success_at_metric(thousands: int) -> Metric:
    steps = 1000 * thousands
    return Metric(f"success_at_{thousands}k", lambda curve: success_at(curve, steps),
                  higher_is_better=True,
                  description=f"success of the last evaluation at or before {thousands}k "
                              "env steps")


def auc_to_metric(thousands: int) -> Metric:
    steps = 1000 * thousands
    return Metric(f"auc_to_{thousands}k", lambda curve: auc_to(curve, steps),
                  higher_is_better=True,
                  description=f"area under success over the first {thousands}k env steps / "
                              f"{thousands}k (the run's budget where that is smaller)")


register(Metric("final_success", final_success, True,
                "success of the final evaluation (100 test episodes, at the budget)"))
register(Metric("auc", auc, True,
                "area under success over [0, budget] / budget (trapezoid over the "
                "evaluations, the final one at the budget)"))
register(steps_to_metric(0.5))
register(steps_to_metric(0.8))
register(success_at_metric(50))


def get_metric(name: str) -> Metric:
    """A registered metric, or a parametric one (``steps_to_<x>``, ``success_at_<n>k``).
    Raises ``ValueError`` naming the registered metrics for an unknown name."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    if match := _STEPS_TO.match(name):
        return steps_to_metric(float(match.group(1)))
    if match := _SUCCESS_AT.match(name):
        return success_at_metric(int(match.group(1)))
    if match := _AUC_TO.match(name):
        return auc_to_metric(int(match.group(1)))
    raise ValueError(f"unknown metric {name!r}: registered are {', '.join(_REGISTRY)} "
                     "(and steps_to_<x>, success_at_<n>k, auc_to_<n>k)")


def metric_names() -> list[str]:
    """The registered metrics' names, in registration order."""
    return list(_REGISTRY)
