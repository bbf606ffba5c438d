"""Learning check: DDPG + HER solves Reach within a few thousand env steps on one core.

Reference (2-core shared machine, one training process): 0.9 success after
2000-4000 env steps, 10-20 s wall time, on seeds 0-3 (20 test episodes per
evaluation, every 1000 env steps). The budget leaves a wide margin.
"""

from __future__ import annotations

import time

import pytest

import tasks
from benchmark.core.evaluation import EvaluationConfig
from benchmark.methods import get_method

pytestmark = pytest.mark.slow


def test_ddpg_her_learns_reach() -> None:
    start = time.perf_counter()
    records = get_method("ddpg-her").train(
        lambda: tasks.make("Reach"), None, budget_env_steps=12_000, seed=0,
        evaluation=EvaluationConfig(every_env_steps=1000, episodes=20),
        recorder=lambda record: record.success_rate >= 0.9,  # stop once solved
    )
    wall_s = time.perf_counter() - start
    curve = [(r.env_steps, r.success_rate) for r in records]
    print(f"\nReach ddpg-her seed 0: {curve}; {wall_s:.1f} s wall")
    assert records[0].success_rate < 0.5  # the untrained policy does not solve it
    assert records[-1].success_rate >= 0.9, curve
    assert records[-1].diagnostics["critic_loss"] < 1.0
