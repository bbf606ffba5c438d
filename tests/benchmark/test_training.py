"""Training runs end to end: determinism, budget, records, demos in the replay."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import tasks
from benchmark.common.seeding import training_episode_seed
from benchmark.core.config import DDPGConfig
from benchmark.core.evaluation import EvaluationConfig
from benchmark.core.training import OffPolicyRun, as_episode_arrays
from benchmark.methods import get_method
from benchmark.methods.ddpg_her_bc import DDPGHERBCConfig
from tasks.demonstrator import expert_policy, run_episode

SMALL = dict(hidden_sizes=(32, 32), batch_size=32, updates_per_cycle=5)
EVALUATION = EvaluationConfig(every_env_steps=200, episodes=3)


def reach() -> object:
    return tasks.make("Reach")


def _numbers(records) -> list[dict]:
    return [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in records]


@pytest.fixture(scope="module")
def reach_demos() -> list[dict]:
    env = tasks.make("Reach")
    demos = [run_episode(env, expert_policy("Reach"), seed=1000 + i) for i in range(3)]
    env.close()
    return demos


def test_same_seed_gives_identical_training_numbers() -> None:
    method = get_method("ddpg-her")
    config = DDPGConfig(**SMALL)
    first = method.train(reach, None, 400, seed=5, config=config, evaluation=EVALUATION)
    second = method.train(reach, None, 400, seed=5, config=config, evaluation=EVALUATION)
    other = method.train(reach, None, 400, seed=6, config=config, evaluation=EVALUATION)
    assert [r.env_steps for r in first] == [0, 200, 400]
    assert "critic_loss" in first[-1].diagnostics
    assert _numbers(first) == _numbers(second)
    assert _numbers(first) != _numbers(other)


def test_bc_method_is_deterministic_and_reports_its_diagnostics(reach_demos) -> None:
    method = get_method("ddpg-her-bc")
    config = DDPGHERBCConfig(**SMALL, demo_batch_size=16)
    first = method.train(reach, reach_demos, 200, seed=1, config=config, evaluation=EVALUATION)
    second = method.train(reach, reach_demos, 200, seed=1, config=config, evaluation=EVALUATION)
    assert _numbers(first) == _numbers(second)
    diagnostics = first[-1].diagnostics
    assert {"bc_loss", "q_filter_pass_rate", "primary_actor_loss"} <= set(diagnostics)
    assert 0.0 <= diagnostics["q_filter_pass_rate"] <= 1.0
    with pytest.raises(ValueError, match="demonstrations"):
        method.train(reach, None, 100, seed=1, config=config, evaluation=EVALUATION)


def test_run_collects_seeded_episodes_and_spends_its_budget() -> None:
    config = DDPGConfig(**SMALL)
    run = OffPolicyRun(reach, 250, 3, config, EVALUATION)
    episodes = run.collect_episodes()
    assert episodes.observations.shape == (2, 51, 10)
    env = tasks.make("Reach")
    obs, _ = env.reset(seed=training_episode_seed(3, 1))
    env.close()
    np.testing.assert_allclose(episodes.observations[1, 0], obs["observation"], rtol=1e-6)
    np.testing.assert_allclose(episodes.desired_goals[1, 0], obs["desired_goal"], rtol=1e-6)
    assert len(run.buffer) == 2 and run.env_steps == 100
    assert run.agent.obs_normalizer.count == config.normalizer_transitions_per_cycle
    while not run.done:
        run.collect_episodes()
    assert run.env_steps == 300  # whole cycles: the budget rounded up
    records = run.finish()
    assert records[-1].env_steps == 300


def test_demos_can_be_copied_into_the_policy_replay(reach_demos) -> None:
    # The hook RAIL's hindsight copy needs: demo episodes, flagged, kept in the agent replay.
    run = OffPolicyRun(reach, 100, 0, DDPGConfig(**SMALL), EVALUATION)
    run.buffer.store(as_episode_arrays(reach_demos), is_demo=True, permanent=True)
    run.collect_episodes()
    batch = run.sample_batch(400)
    assert 0 < batch.is_demo.mean() < 1
    np.testing.assert_array_equal(batch.is_demo, batch.episode_index < 3)


def test_budget_zero_evaluates_once() -> None:
    records = get_method("ddpg-her").train(reach, None, 0, seed=0,
                                           config=dataclasses.replace(DDPGConfig(), **SMALL),
                                           evaluation=EVALUATION)
    assert [r.env_steps for r in records] == [0]


def test_demos_are_accepted_in_every_documented_form(reach_demos) -> None:
    from_dicts = as_episode_arrays(reach_demos)
    stacked = {name: np.stack([d[name] for d in reach_demos])
               for name in ("observations", "achieved_goals", "desired_goals", "actions",
                            "rewards")}

    class Dataset:  # the shape of benchmark.demos.datasets.DemoDataset
        arrays = stacked

    for demos in (stacked, Dataset(), from_dicts):
        arrays = as_episode_arrays(demos)
        np.testing.assert_array_equal(arrays.observations, from_dicts.observations)
        np.testing.assert_array_equal(arrays.desired_goals, from_dicts.desired_goals)


def test_each_run_sets_its_matmul_precision() -> None:
    import torch

    OffPolicyRun(reach, 0, 0, DDPGConfig(**SMALL, matmul_precision="bf16"), EVALUATION)
    assert torch.backends.mkldnn.matmul.fp32_precision == "bf16"
    OffPolicyRun(reach, 0, 0, DDPGConfig(**SMALL), EVALUATION)
    assert torch.backends.mkldnn.matmul.fp32_precision == "ieee"
