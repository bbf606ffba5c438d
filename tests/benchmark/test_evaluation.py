"""The evaluation protocol (the seeds it uses: tests/common/test_seeding.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import tasks
from benchmark.common.seeding import evaluation_seeds
from benchmark.core.evaluation import (
    EvaluationConfig,
    Evaluator,
    MeanAccumulator,
    run_test_episodes,
)
from tasks.demonstrator import expert_policy


def test_test_episodes_score_the_expert_and_the_idle_policy() -> None:
    env = tasks.make("Reach")
    seeds = evaluation_seeds(0, 5)
    expert = run_test_episodes(env, expert_policy("Reach"), seeds)
    idle = run_test_episodes(env, lambda obs: np.zeros(4, np.float32), seeds)
    env.close()
    assert expert.success_rate == 1.0
    assert idle.success_rate < 1.0
    assert idle.mean_return < expert.mean_return <= 0.0
    assert expert.mean_final_distance < 0.05 < idle.mean_final_distance


def test_evaluator_schedule_records_and_early_stop() -> None:
    env = tasks.make("Reach")
    seen = []
    evaluator = Evaluator(env, 0, EvaluationConfig(every_env_steps=1000, episodes=2),
                          recorder=lambda record: seen.append(record) or record.env_steps >= 2000)
    policy = expert_policy("Reach")
    assert evaluator.due(0)
    evaluator.evaluate(0, policy, {"critic_loss": 1.5})
    assert not evaluator.due(900) and evaluator.due(1000)
    evaluator.evaluate(1100, policy)
    assert not evaluator.due(1999) and evaluator.due(2000)
    assert not evaluator.stop_requested
    evaluator.evaluate(2000, policy)
    env.close()
    assert evaluator.stop_requested
    assert [r.env_steps for r in seen] == [0, 1100, 2000]
    row = seen[0].to_dict()
    assert row["critic_loss"] == 1.5 and row["success_rate"] == 1.0 and row["episodes"] == 2


def test_the_evaluation_at_the_budget_plays_final_episodes() -> None:
    env = tasks.make("Reach")
    seen = []
    config = EvaluationConfig(every_env_steps=1000, episodes=2, final_episodes=5)
    evaluator = Evaluator(env, 0, config, recorder=seen.append, budget_env_steps=2000)
    policy = expert_policy("Reach")
    for env_steps in (0, 1000, 2000):
        evaluator.evaluate(env_steps, policy)
    env.close()
    assert [r.episodes for r in seen] == [2, 2, 5]
    # The final episodes extend the usual ones (same first seeds).
    assert evaluator.final_seeds[:2] == evaluator.seeds
    with pytest.raises(ValueError, match="final_episodes"):
        EvaluationConfig(final_episodes=0)


def test_a_run_spec_records_final_episodes_only_when_set() -> None:
    from benchmark.run.spec import RunSpec

    plain = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=100)
    assert "eval_final_episodes" not in plain.to_dict()  # old run ids unchanged
    final = dataclasses.replace(plain, eval_final_episodes=100)
    assert final.to_dict()["eval_final_episodes"] == 100 and final.run_id != plain.run_id


def test_mean_accumulator() -> None:
    accumulator = MeanAccumulator()
    accumulator.add({"a": 1.0, "b": 2.0})
    accumulator.add({"a": 3.0})
    assert accumulator.pop_means() == {"a": 2.0, "b": 2.0}
    assert accumulator.pop_means() == {}


def test_a_diagnostic_may_not_overwrite_a_record_field() -> None:
    from benchmark.core.evaluation import EvaluationRecord

    record = EvaluationRecord(env_steps=0, success_rate=0.0, mean_return=0.0,
                              mean_final_distance=0.0, wall_s=0.0, episodes=20,
                              diagnostics={"episodes": 40.0})
    with pytest.raises(ValueError, match="episodes"):
        record.to_dict()


def test_a_progress_recorder_hears_of_env_steps_between_evaluations() -> None:
    import tasks
    from benchmark.core.evaluation import EvaluationConfig, ProgressRecorder
    from benchmark.methods.registry import get_method

    class Recorder:
        def __init__(self) -> None:
            self.steps: list[int] = []
            self.records: list[int] = []

        def __call__(self, record) -> bool:
            self.records.append(record.env_steps)
            return False

        def progress(self, env_steps: int) -> None:
            self.steps.append(env_steps)

    recorder = Recorder()
    assert isinstance(recorder, ProgressRecorder)
    get_method("ddpg-her").train(lambda: tasks.make("Reach"), None, 400, 0,
                                 evaluation=EvaluationConfig(every_env_steps=1000, episodes=1),
                                 recorder=recorder)
    assert recorder.records == [0, 400]  # at the start and the end only
    assert recorder.steps == [0, 100, 200, 300, 400]  # but progress after every cycle
