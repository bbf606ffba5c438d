"""The results table's reading of run records."""

from __future__ import annotations

from benchmark.core.evaluation import EvaluationRecord
from benchmark.report import results


def _record(env_steps: int, episodes: int) -> EvaluationRecord:
    return EvaluationRecord(env_steps=env_steps, success_rate=0.5, mean_return=-10.0,
                            mean_final_distance=0.1, wall_s=1.0, episodes=episodes)


def test_test_episodes_of_old_records_come_from_the_spec() -> None:
    spec = {"budget_env_steps": 1000, "eval_episodes": 20, "eval_final_episodes": 100}
    old = {"schema_version": 2, "spec": spec}
    # In schema 2 the curve's "episodes" held the training episodes so far (here 40).
    assert results.test_episodes(old, _record(500, 40)) == 20
    assert results.test_episodes(old, _record(1000, 40)) == 100
    plain = {"schema_version": 2, "spec": {"budget_env_steps": 1000, "eval_episodes": 20}}
    assert results.test_episodes(plain, _record(1000, 40)) == 20
    new = {"schema_version": 3, "spec": spec}
    assert results.test_episodes(new, _record(1000, 100)) == 100
