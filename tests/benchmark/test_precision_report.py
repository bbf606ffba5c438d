"""The learning-equivalence rules of benchmark.report.precision on synthetic curves."""

from __future__ import annotations

import numpy as np
import pandas as pd

from benchmark.report import precision


def _runs(curves: dict[int, list[float]]) -> pd.DataFrame:
    steps = np.arange(len(next(iter(curves.values())))) * 10_000
    rows = [{"task": "Push", "method": "rail", "demo_level": "poor", "seed": seed,
             "env_steps": int(step), "success_rate": value}
            for seed, curve in curves.items() for step, value in zip(steps, curve, strict=True)]
    return pd.DataFrame(rows)


REFERENCE = _runs({0: [0.0] * 5 + [0.8] * 16, 1: [0.0] * 5 + [0.9] * 16,
                   2: [0.0] * 5 + [1.0] * 16})


def test_a_candidate_inside_the_spread_passes() -> None:
    candidate = _runs({0: [0.0] * 5 + [0.85] * 16, 1: [0.0] * 5 + [0.95] * 16})
    (row,) = precision.compare_cells(REFERENCE, candidate).itertuples()
    assert row.final_rule and row.curve_rule and row.passes
    assert row.curve_inside_share == 1.0
    assert row.reference_last5 == [0.8, 0.9, 1.0]


def test_a_candidate_below_the_spread_fails_both_rules() -> None:
    candidate = _runs({0: [0.0] * 21, 1: [0.1] * 21})
    (row,) = precision.compare_cells(REFERENCE, candidate).itertuples()
    assert not row.final_rule and not row.curve_rule and not row.passes
    assert row.curve_inside_share == 0.0


def test_a_curve_outside_the_band_early_fails_only_the_curve_rule() -> None:
    # Inside the band only from 160k on (6 of the 16 points from 50k): final ok, curve not.
    candidate = _runs({0: [0.0] * 15 + [0.9] * 6})
    (row,) = precision.compare_cells(REFERENCE, candidate).itertuples()
    assert row.final_rule and not row.curve_rule
    assert row.curve_inside_share == 6 / 16


def test_cells_without_candidates_are_left_out() -> None:
    other = _runs({0: [0.5] * 21}).assign(method="ddpg-her-bc")
    assert precision.compare_cells(REFERENCE, other).empty
