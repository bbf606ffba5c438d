"""The README's "Add a method" worked example: a method in its own package, registered
through the ``railbench.methods`` entry point, runs under a protocol and is ranked."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchmark.study import leaderboard_entry
from benchmark.study.spec import load_study_spec, parse_study_spec, study_spec_toml

# Build with this environment's setuptools where it has one (fast, offline); otherwise in
# pip's isolated build environment (fetches setuptools from the index).
BUILD_FLAGS = ("--no-build-isolation",) if importlib.util.find_spec("setuptools") else ()
REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "small-method"
TINY_PROFILE = """\
schema_version = 1
name = "tiny"
tasks = ["Reach"]
demo_levels = ["expert", "poor"]
seeds = [0]
budget_env_steps = 200
demo_episodes = 5
[evaluation]
every_env_steps = 100
episodes = 2
final_episodes = 3
[methods.ddpg-her]
overrides = {hidden_sizes = [16, 16], updates_per_cycle = 2}
"""


def test_a_spec_written_in_code_reads_back_equal(tmp_path: Path) -> None:
    import tomllib

    spec = parse_study_spec(tomllib.loads(TINY_PROFILE), "tiny")
    path = tmp_path / "again.toml"
    path.write_text(study_spec_toml(spec, "a header\nof two lines"))
    assert load_study_spec(path) == spec
    assert path.read_text().startswith("# a header\n# of two lines\n")


def test_an_entry_runs_the_profile_protocol_with_its_method_only(tmp_path: Path) -> None:
    profile = tmp_path / "tiny.toml"
    profile.write_text(TINY_PROFILE)
    spec = leaderboard_entry.entry_spec("ddpg-her", profile=profile)
    base = load_study_spec(profile)
    assert list(spec.methods) == ["ddpg-her"] and spec.name == base.name
    assert (spec.tasks, spec.seeds, spec.budget_env_steps, spec.evaluation) == \
        (base.tasks, base.seeds, base.budget_env_steps, base.evaluation)


@pytest.mark.slow
def test_a_method_from_another_package_joins_the_leaderboard(tmp_path: Path) -> None:
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    *BUILD_FLAGS, "--target", str(site), str(EXAMPLE)],
                   check=True, capture_output=True, timeout=300)
    profile = tmp_path / "tiny.toml"
    profile.write_text(TINY_PROFILE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(REPO)]),
           "MUJOCO_GL": "disable", "MPLBACKEND": "Agg"}
    out = tmp_path / "leaderboard.md"
    command = [sys.executable, "-m", "benchmark.cli", "leaderboard", "--method",
               "small-ddpg-her", "--profile", str(profile), "--entries", str(tmp_path / "e"),
               "--results", str(tmp_path / "no-reference.parquet"), "--out", str(out),
               "--workers", "1", "--quiet", "--reps", "200"]
    subprocess.run(command, cwd=tmp_path, env=env, check=True, timeout=600)
    text = out.read_text()
    assert "| 1 | small-ddpg-her |" in text and "Reach" in text
    study = tmp_path / "e" / "small-ddpg-her"
    assert (study / "spec.toml").exists() and (study / "results.parquet").exists()
    # Rerunning resumes: every run is done, nothing is trained again, the table is the same.
    subprocess.run(command, cwd=tmp_path, env=env, check=True, timeout=600)
    assert out.read_text() == text


TINY_PUSH = TINY_PROFILE.replace('name = "tiny"', 'name = "tinypush"').replace(
    'tasks = ["Reach"]', 'tasks = ["Push"]')
"""The tiny profile on Push, where demonstration levels exist."""


def test_a_dry_run_prints_the_plan_and_trains_nothing(tmp_path: Path, monkeypatch,
                                                      capsys) -> None:
    from benchmark.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "tinypush.toml").write_text(TINY_PUSH)
    assert main(["leaderboard", "--method", "bc", "--profile", "tinypush.toml",
                 "--entries", "entries", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert ("leaderboard entry bc under the tinypush protocol: 2 cells x 1 seeds (0) = 2 runs "
            "(each task at the expert and poor demonstrations)") in out
    assert "cells: Push/expert, Push/poor" in out
    assert "to train: 2 runs, 2 of them unpriced, the rest about 0.0 core-minutes at measured " \
        "speeds (Push: unpriced on Push: no run in results/ to measure)" in out
    assert "writes: entries/bc/" in out and "dry run: nothing trained" in out
    assert not (tmp_path / "entries").exists() and not (tmp_path / "runs").exists()


def test_a_method_without_demos_plans_one_cell_per_task(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tinypush.toml").write_text(TINY_PUSH)
    plan = leaderboard_entry.plan_entry("ddpg-her-bc", profile="tinypush.toml", root="e")
    assert (plan.cells, plan.runs) == ((("Push", "expert"), ("Push", "poor")), 2)
    plan = leaderboard_entry.plan_entry("ddpg-her", profile="tinypush.toml", root="e")
    assert (plan.cells, plan.runs, plan.uses_demos) == ((("Push", None),), 1, False)


@pytest.mark.slow
def test_a_small_profile_ranks_the_entry_against_its_own_reference_runs(
        tmp_path: Path, monkeypatch, capsys) -> None:
    from benchmark.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    (tmp_path / "tinypush.toml").write_text(TINY_PUSH)
    out = tmp_path / "leaderboard.md"
    assert main(["leaderboard", "--method", "ddpg-her-bc", "--profile", "tinypush.toml",
                 "--entries", "entries", "--out", str(out), "--workers", "1", "--quiet",
                 "--reps", "200"]) == 0
    # No record of the profile: its reference methods were trained first, where the main
    # job writes, and the entry is ranked beside them in the profile's study alone.
    assert (tmp_path / "runs" / "studies" / "tinypush" / "results.parquet").exists()
    text = out.read_text()
    ranked = [line.split("|")[2].strip() for line in text.splitlines()
              if line.startswith("| ") and line.split("|")[1].strip().isdigit()]
    assert sorted(ranked) == ["ddpg-her", "ddpg-her-bc"]
    assert main(["leaderboard", "--method", "ddpg-her-bc", "--profile", "tinypush.toml",
                 "--entries", "entries", "--study", "reduced", "--out", str(out)]) == 2
    assert "ranked in study 'tinypush'; another study would leave it out" in \
        capsys.readouterr().err
