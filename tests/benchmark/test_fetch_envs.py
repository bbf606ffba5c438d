"""The methods run on any goal env of the Gymnasium convention, e.g. Gymnasium-Robotics Fetch;
the harness trains on FetchPush-v4 / FetchPickAndPlace-v4 (registered in tasks/__init__.py)
as on our tasks: demonstrations, seeding, evaluation, checkpoints, resume, study specs.

Skipped where gymnasium-robotics is not installed (``pip install -e ".[fetch]"``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import tasks
from ablations import ABLATIONS_DIR
from benchmark.cli import main
from benchmark.core.evaluation import EvaluationConfig
from benchmark.demos import datasets
from benchmark.methods.rail import RAILConfig
from benchmark.methods.registry import get_method
from benchmark.run.directory import read_curve
from benchmark.run.spec import RunSpec
from benchmark.run.train import train_run
from benchmark.study.spec import expand_runs, load_study_spec
from tasks.demonstrator import expert_policy, run_episode

gymnasium_robotics = pytest.importorskip("gymnasium_robotics")
gym.register_envs(gymnasium_robotics)

SMALL = {"hidden_sizes": (32,), "batch_size": 16, "updates_per_cycle": 2}


@pytest.mark.parametrize("method", ["ddpg-her", "rail"])
def test_methods_train_on_fetch_push(method: str) -> None:
    env = gym.make("FetchPush-v4")
    demos = None
    config = get_method(method).config_type(**SMALL)
    if method == "rail":
        assert isinstance(config, RAILConfig)
        policy = expert_policy("Push")  # reads only the Dict observation: works on Fetch too
        demos = [run_episode(env, policy, seed=i) for i in range(2)]
    env.close()
    records = get_method(method).train(
        lambda: gym.make("FetchPush-v4"), demos, 200, 0, config,
        evaluation=EvaluationConfig(every_env_steps=100, episodes=2))
    assert [r.env_steps for r in records] == [0, 100, 200]
    assert all(0.0 <= r.success_rate <= 1.0 for r in records)
    assert records[-1].diagnostics["updates"] == 4


# ----- the harness on Fetch: the same registration path as our tasks -------------------------
TINY = ["--set", "hidden_sizes=[16]", "--set", "batch_size=16", "--set", "updates_per_cycle=2"]


def _curve(directory: Path) -> list[dict]:
    return [{k: v for k, v in r.to_dict().items() if k != "wall_s"}
            for r in read_curve(directory)]


def test_train_on_fetch_push_from_the_cli_and_resume_bit_identically(
        tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    whole = tmp_path / "whole"
    assert main(["train", "--method", "rail", "--task", "FetchPush-v4", "--demos", "expert",
                 "--demo-episodes", "2", "--steps", "200", "--eval-every", "100",
                 "--eval-episodes", "2", *TINY, "--out", str(whole), "--quiet"]) == 0
    record = json.loads((whole / "run.json").read_text())
    assert record["spec"]["task"] == "FetchPush-v4"
    assert record["demonstrations"]["path"].endswith("FetchPush-v4-expert-n2-s0.npz")
    spec = RunSpec(method="rail", task="FetchPush-v4", seed=0, budget_env_steps=200,
                        demo_level="expert", demo_episodes=2, eval_every_env_steps=100,
                        eval_episodes=2, config_overrides={"hidden_sizes": [16],
                                                           "batch_size": 16,
                                                           "updates_per_cycle": 2})
    assert spec.run_id == record["run_id"]
    parts = tmp_path / "parts"
    first = train_run(spec, parts, progress=False, on_record=lambda r: r.env_steps >= 100)
    assert first.stopped_early
    second = train_run(spec, parts, progress=False)
    assert second.resumed_from_env_steps == 100
    assert [r["env_steps"] for r in _curve(parts)] == [0, 100, 200]
    assert _curve(parts) == _curve(whole)  # seeding, evaluation and resume as on our tasks


def test_fetch_demos_use_our_tasks_ladder_and_seeds() -> None:
    fetch = datasets.generate_dataset("FetchPickAndPlace-v4", "poor", 3, 0)
    ours = datasets.generate_dataset("PickAndPlace", "poor", 3, 0)
    assert fetch.metadata["task"] == "FetchPickAndPlace-v4"
    for field in ("level_description", "target_success_rate", "degradation"):
        assert fetch.metadata[field] == ours.metadata[field]
    # The same episode seeds and the same flaw draws: only the env differs.
    np.testing.assert_array_equal(fetch.arrays["env_seeds"], ours.arrays["env_seeds"])
    np.testing.assert_array_equal(fetch.arrays["flawed"], ours.arrays["flawed"])
    assert fetch.metadata["package_versions"]["gymnasium_robotics"] == "1.4.2"
    assert "gymnasium_robotics" not in ours.metadata["package_versions"]


def test_the_crosscheck_spec_is_the_reduced_protocol_on_fetch() -> None:
    from benchmark.report.crosscheck import CELLS

    fetch = expand_runs(load_study_spec(ABLATIONS_DIR / "fetch-crosscheck.toml"))
    reduced = {(p.spec.task, p.spec.method, p.spec.demo_level, p.spec.seed): p.spec
               for p in expand_runs(load_study_spec(ABLATIONS_DIR / "reduced.toml"))}
    assert sorted({(p.spec.task, p.spec.method, p.spec.demo_level) for p in fetch}) == \
        sorted(CELLS)
    assert sorted(p.spec.seed for p in fetch) == sorted([0, 1, 2] * len(CELLS))
    for planned in fetch:
        spec = planned.spec
        counterpart = tasks.get_registration(spec.task).counterpart
        ours = reduced[(counterpart, spec.method, spec.demo_level, spec.seed)]
        assert dataclasses.replace(ours, task=spec.task) == spec, planned.directory_name


def test_the_demo_report_measures_the_ladder_on_fetch(tmp_path: Path, monkeypatch) -> None:
    from benchmark.demos import quality
    from benchmark.demos import report as demo_report

    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    files = demo_report.write_quality_report(["FetchPush-v4"], episodes=2,
                                             out_dir=tmp_path / "report")
    assert [(row.task, row.level) for row in files.rows] == [
        ("FetchPush-v4", level) for level in quality.LEVELS]
    text = files.markdown.read_text()
    assert "## FetchPush-v4" in text and "the levels of Push" in text
    facts = json.loads(files.table.read_text())["provenance"]
    assert facts["package_versions"]["gymnasium_robotics"] == "1.4.2"
