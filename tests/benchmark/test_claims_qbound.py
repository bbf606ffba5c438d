"""Claim (g)'s Q-bound branch: a finished rail run whose mean Q exceeds its recorded
``diag_q_upper_bound`` is divergence, so (g) is not supported; rows without a recorded
bound, equal values, other methods and unfinished runs are not evidence of it.

Relies only on ``convergence_claim(results, cells, *, seed, reps)``, the results columns of
``railbench results build`` (``REQUIRED_COLUMNS``, ``diag_q_mean``, ``diag_q_upper_bound``),
the verdict words and the evidence naming the run ("Q beyond its bound in TASK/LEVEL seed
N"). With no cells there are no success curves to judge, so a run within its bound leaves
(g) inconclusive."""

from __future__ import annotations

import math

import pandas as pd

from benchmark.report.claims import INCONCLUSIVE, NOT_SUPPORTED, convergence_claim


def _run(q: list[float], bound: list[float], *, method: str = "rail", state: str = "done",
         seed: int = 0) -> list[dict]:
    return [{"study": "s", "task": "Push", "method": method, "demo_level": "expert",
             "seed": seed, "run_id": f"{method}-{seed}", "run_state": state,
             "env_steps": 100 * i, "success_rate": 0.5, "diag_q_mean": q_i,
             "diag_q_upper_bound": b_i} for i, (q_i, b_i) in enumerate(zip(q, bound,
                                                                             strict=True))]


def _claim(*runs: list[dict]):
    frame = pd.DataFrame([row for rows in runs for row in rows])
    return convergence_claim(frame, {}, seed=0, reps=50)


def test_q_above_its_bound_is_divergence() -> None:
    claim = _claim(_run([1.0, 150.0, 2.0], [200.0, 100.0, 200.0], seed=2),
                   _run([1.0, 2.0, 3.0], [10.0, 10.0, 10.0], seed=1))
    assert claim.verdict.verdict == NOT_SUPPORTED
    assert "Q beyond its bound in Push/expert seed 2" in claim.evidence
    assert "seed 1" not in claim.evidence


def test_q_within_or_at_its_bound_is_not() -> None:
    claim = _claim(_run([1.0, 100.0, 5.0], [200.0, 100.0, 200.0]))  # equal is not beyond
    assert claim.verdict.verdict == INCONCLUSIVE
    assert "Q beyond" not in claim.evidence


def test_only_recorded_bounds_of_finished_rail_runs_count() -> None:
    claim = _claim(
        _run([1.0, 500.0], [200.0, math.nan]),  # no bound recorded where Q is large
        _run([1.0, 500.0], [200.0, 200.0], method="rail-no-vr", seed=1),  # not rail
        _run([1.0, 500.0], [200.0, 200.0], state="running", seed=2),  # unfinished
    )
    assert claim.verdict.verdict == INCONCLUSIVE
    assert "Q beyond" not in claim.evidence
