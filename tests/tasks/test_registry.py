"""The task registry: one registration per task, read by every stage.

A task variant registered here, in a test module, is all it takes for the env, the
demonstrations (with the quality ladder), a study spec (with a default budget), the demo
report and a training run to work on it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import tasks
from benchmark.demos import datasets, quality
from benchmark.demos import report as demo_report
from benchmark.run.train import train_run
from benchmark.study.spec import expand_runs, parse_study_spec
from tasks import registry
from tasks.demonstrator import push_action, reach_action
from tasks.spec import PUSH

VARIANT = "PushNear"
"""Push with the cube and the goal drawn from half the square (a test variant)."""
NEAR_RANGE_M = 0.075


@pytest.fixture
def variant():
    """``PushNear`` registered for one test, removed after it."""
    registration = tasks.register_variant(VARIANT, "Push", object_range_m=NEAR_RANGE_M,
                                          target_range_m=NEAR_RANGE_M,
                                          object_min_gripper_dist_m=0.05,
                                          default_budget_env_steps=200)
    yield registration
    tasks.unregister_task(VARIANT)
    assert VARIANT not in tasks.task_names()


@pytest.fixture
def demo_cache(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_the_builtin_registrations() -> None:
    assert tasks.task_names() == ("Push", "PickAndPlace", "Reach", "FetchPush-v4",
                                  "FetchPickAndPlace-v4")
    push = tasks.get_registration("Push")
    assert (push.script, push.flaw_field, push.ladder_name, push.report,
            push.default_budget_env_steps) == (push_action, "push_lateral_offset_m", "Push",
                                               True, 200_000)
    assert tasks.get_registration("PickAndPlace").default_budget_env_steps == 150_000
    reach = tasks.get_registration("Reach")
    assert (reach.script, reach.flaw_field, reach.report) == (reach_action, None, False)
    fetch = tasks.get_registration("FetchPush-v4")
    assert (fetch.gym_id, fetch.counterpart, fetch.ladder_name, fetch.requires) == (
        "FetchPush-v4", "Push", "Push", ("gymnasium_robotics", "fetch"))
    # The Fetch env's facts are those our Push reproduces, under its own name.
    assert dataclasses.replace(fetch.spec, name="Push") == PUSH
    assert registry.counterpart_of("PickAndPlace") == "FetchPickAndPlace-v4"
    assert registry.counterpart_of("Reach") is None
    assert demo_report.report_tasks() == ("Push", "PickAndPlace")
    assert demo_report.demonstrated_tasks() == tasks.task_names()


def test_unknown_and_conflicting_registrations_are_refused(variant) -> None:
    with pytest.raises(ValueError, match="unknown task 'Pusj'; known tasks: Push, "):
        tasks.get_registration("Pusj")
    assert tasks.register_task(variant) is variant  # the same again: a no-op
    other = dataclasses.replace(variant, report=True)
    with pytest.raises(ValueError, match="'PushNear' is already registered"):
        tasks.register_task(other)
    with pytest.raises(ValueError, match="not a TaskSpec field a variant may change"):
        tasks.register_variant("PushOdd", "Push", table_size=1.0)
    with pytest.raises(ValueError, match="base 'FetchPush-v4' is not a task of ours"):
        tasks.register_variant("FetchOdd", "FetchPush-v4", object_range_m=0.1)
    with pytest.raises(ValueError, match="counterpart 'Nothing' is not a registered task"):
        tasks.register_task(dataclasses.replace(
            variant, name="PushOther", spec=dataclasses.replace(variant.spec, name="PushOther"),
            counterpart="Nothing"))
    with pytest.raises(ValueError, match="its spec is named 'Push'"):
        dataclasses.replace(variant, name="Mismatch", spec=PUSH)
    assert "PushOdd" not in tasks.task_names() and "PushOther" not in tasks.task_names()


def test_a_variant_s_env_uses_its_own_facts(variant) -> None:
    env = tasks.make(VARIANT)
    try:
        assert env.spec.id == "railbench/PushNear-v0" and env.spec.max_episode_steps == 50
        gripper_xy = np.asarray(PUSH.initial_gripper_pos[:2])
        offsets = []
        for seed in range(30):
            obs, _ = env.reset(seed=seed)
            offsets.append(np.abs(obs["achieved_goal"][:2] - gripper_xy).max())
            assert np.abs(obs["desired_goal"][:2] - gripper_xy).max() <= NEAR_RANGE_M + 1e-9
        # Push draws the cube from +-0.15 m; the variant from +-0.075 m.
        assert max(offsets) <= NEAR_RANGE_M + 1e-9
    finally:
        env.close()


def test_a_variant_gets_demos_a_study_a_report_and_a_training_run(
        variant, demo_cache: Path, tmp_path: Path) -> None:
    # The quality ladder: Push's levels, the same degradations.
    poor = quality.get_level(VARIANT, "poor")
    assert poor.task == VARIANT
    assert poor.degradation == quality.get_level("Push", "poor").degradation
    assert quality.flaw_field(VARIANT) == "push_lateral_offset_m"
    # Demonstrations: generated, cached, validated on load.
    result = datasets.get_or_generate(VARIANT, "expert", 4, 0)
    assert not result.reused and result.path.name == "PushNear-expert-n4-s0.npz"
    loaded = datasets.load_dataset(result.path, expected_task=VARIANT)
    assert loaded.metadata["task"] == VARIANT and loaded.n_episodes == 4
    assert loaded.quality["success_rate"] == 1.0  # the expert on a nearer cube
    # A study spec: the registered task name, its default budget where the spec gives none.
    spec = parse_study_spec({"name": "variant", "tasks": [VARIANT], "seeds": [0],
                             "demo_levels": ["expert"], "demo_episodes": 4,
                             "evaluation": {"every_env_steps": 100, "episodes": 2},
                             "methods": {"rail": {"overrides": {
                                 "hidden_sizes": [16], "batch_size": 16,
                                 "updates_per_cycle": 2}}}})
    assert spec.budget_env_steps == {VARIANT: 200}
    (planned,) = expand_runs(spec)
    assert planned.spec.task == VARIANT and planned.spec.budget_env_steps == 200
    # The demo report, asked for the variant.
    files = demo_report.write_quality_report([VARIANT], episodes=4, out_dir=tmp_path / "report")
    text = files.markdown.read_text()
    assert "## PushNear" in text and "the levels of Push" in text
    assert [row.level for row in files.rows] == list(quality.LEVELS)
    # One short training run, in a run directory.
    run = train_run(planned.spec, tmp_path / "run", progress=False)
    assert [r.env_steps for r in run.records] == [0, 100, 200]
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert record["spec"]["task"] == VARIANT
    assert record["demonstrations"]["path"].endswith("PushNear-expert-n4-s0.npz")


def test_a_spec_without_a_budget_for_a_task_without_default_is_refused() -> None:
    with pytest.raises(ValueError, match=r"budget_env_steps\.Reach: missing, and task 'Reach' "
                                         "has no default budget"):
        parse_study_spec({"name": "x", "tasks": ["Push", "Reach"], "seeds": [0],
                          "methods": {"ddpg-her": {}}}, "x.toml")
    spec = parse_study_spec({"name": "x", "tasks": ["Push", "Reach"], "seeds": [0],
                             "budget_env_steps": {"Reach": 500}, "methods": {"ddpg-her": {}}})
    assert spec.budget_env_steps == {"Push": 200_000, "Reach": 500}
    with pytest.raises(ValueError, match="budget_env_steps: expected an integer or a table"):
        parse_study_spec({"name": "x", "tasks": ["Push"], "seeds": [0],
                          "budget_env_steps": {"Reach": 500}, "methods": {"ddpg-her": {}}})
