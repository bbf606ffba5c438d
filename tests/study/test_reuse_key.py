"""The reuse key, in process and without training: which finished run directories
:func:`adopt_from` copies into a study (the same spec and resolved config), why it leaves
each other one out, what a copy holds, and how :func:`is_copy` / :func:`copied_runs` tell a
copy from a run trained here. The run directories are written by hand (a run record, a
curve, a status), so each case takes milliseconds; the study tests train real ones."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from benchmark.core.config import config_to_dict
from benchmark.run.directory import find_run_directories, read_run_record, read_status
from benchmark.run.spec import RunSpec, identity_config
from benchmark.study.runner import (
    Adoption,
    adopt_from,
    adopt_runs,
    copied_runs,
    equivalence_key,
    is_copy,
)
from benchmark.study.spec import PlannedRun, expand_runs, load_study_spec
from tests.study.test_study import fake_spec

CURVE = '{"env_steps": 0, "success_rate": 0.5}\n'
CLEAN = {"commit": "0" * 40, "dirty": False}


def _plan(spec_file: Path) -> list[PlannedRun]:
    return expand_runs(load_study_spec(spec_file))


def _write_run(directory: Path, spec: RunSpec, *, state: str = "done",
               git: dict[str, Any] | None = None, date: str = "2025-01-01T00:00:00Z",
               curve: str | None = CURVE, listed_policies: bool = False,
               policy_files: bool = False) -> Path:
    """A run directory as training leaves it: run.json (the spec, its resolved config and
    provenance), curve, status and checkpoint; optionally kept policies."""
    directory.mkdir(parents=True)
    record: dict[str, Any] = {
        "schema_version": 2, "run_id": spec.run_id, "spec": spec.to_dict(),
        "method_config": config_to_dict(spec.method_config()),
        "provenance": {"git": dict(git or CLEAN), "date_utc": date, "command": ["train"],
                       "host": "here"}}
    if listed_policies:
        record["policies"] = [{"file": "policies/final.pt", "sha256": "ab" * 32}]
    if policy_files:
        (directory / "policies").mkdir()
        (directory / "policies" / "final.pt").write_bytes(b"policy")
    (directory / "run.json").write_text(json.dumps(record, indent=2, sort_keys=True))
    if curve is not None:
        (directory / "curve.jsonl").write_text(curve)
    (directory / "status.json").write_text(json.dumps({"state": state, "env_steps": 200}))
    (directory / "checkpoint.pt").write_bytes(b"checkpoint")
    return directory


def _with_overrides(spec: RunSpec, **overrides: Any) -> RunSpec:
    return dataclasses.replace(spec, config_overrides={**spec.config_overrides, **overrides})


# ----- the key -------------------------------------------------------------------------------
def test_the_key_is_the_spec_without_its_overrides_and_the_identity_config() -> None:
    """Pinned as text: the overrides are left out, a neutral config field is left out, and
    the keys are sorted (a record read back from run.json has them in another order than
    the planned spec's to_dict, and must give the same key)."""
    spec = {"task": "Reach", "config_overrides": {"steps_per_cycle": 50}, "seed": 0}
    config = {"steps_per_cycle": 50, "discriminator_agent_actions": "all", "a": 1}
    key = equivalence_key(spec, config)
    assert key == ('{"method_config": {"a": 1, "steps_per_cycle": 50}, '
                   '"spec": {"seed": 0, "task": "Reach"}}')
    assert json.loads(key) == {"spec": {"seed": 0, "task": "Reach"},
                               "method_config": identity_config(config)}
    reordered = {"seed": 0, "task": "Reach", "config_overrides": {}}
    assert equivalence_key(reordered, {"a": 1, "steps_per_cycle": 50}) == key
    assert equivalence_key({**spec, "seed": 1}, config) != key
    assert equivalence_key(spec, {**config, "a": 2}) != key


def test_the_explanation_names_each_reason_with_its_count_and_omits_zeros() -> None:
    adoption = Adoption([], {"other": 3, "unfinished": 0, "uncommitted": 1, "present": 2,
                             "no_policies": 1})
    assert adoption.explain() == (
        "3 not runs of this grid (another spec, config or evaluation protocol), 1 trained "
        "from code no commit holds, 2 already in the study, 1 without kept policy files "
        "(--with-policies)")
    assert Adoption([], dict.fromkeys(("other", "present"), 0)).explain() == ""


# ----- adopt_from ----------------------------------------------------------------------------
def test_adopt_copies_the_grids_finished_committed_runs_and_counts_the_rest(
        tmp_path: Path) -> None:
    """Two runs of each reason to leave one out (so a count is a count, not a flag): another
    config, unfinished, trained from uncommitted code; the grid's runs join, the one whose
    default was written out as an override with the planned spec; a second adoption finds
    both present."""
    spec_file = fake_spec(tmp_path, seeds=(0, 1, 2, 3))
    plan = _plan(spec_file)
    seed0, seed1, seed2, seed3 = (p.spec for p in plan)
    source = tmp_path / "source"
    _write_run(source / "a-same", seed0)
    explicit = _with_overrides(seed1, steps_per_cycle=50)  # today's default, written out
    _write_run(source / "b-explicit", explicit)
    _write_run(source / "c-other", _with_overrides(seed0, steps_per_cycle=25))
    _write_run(source / "d-other", _with_overrides(seed1, steps_per_cycle=25))
    _write_run(source / "e-unfinished", seed2, state="interrupted")
    _write_run(source / "f-unfinished", seed2, state="failed")
    _write_run(source / "g-dirty", seed3, git={"commit": "1" * 40, "dirty": True})
    _write_run(source / "h-dirty", seed3, git={"commit": "", "dirty": False})
    out = tmp_path / "not" / "yet" / "study"  # its parents do not exist yet

    adoption = adopt_from(spec_file, out, source)
    assert adoption.adopted == [out / "runs" / plan[0].directory_name,
                                out / "runs" / plan[1].directory_name]
    assert adoption.skipped == {"other": 2, "unfinished": 2, "uncommitted": 2, "present": 0,
                                "no_policies": 0}
    assert json.loads((out / "study.json").read_text())["name"] == "fake"
    same, written_out = adoption.adopted
    record = read_run_record(same)
    assert record["run_id"] == seed0.run_id and record["spec"] == seed0.to_dict()
    assert record["copied_from"] == (source / "a-same").as_posix()
    assert "adopted_from" not in record
    assert (same / "curve.jsonl").read_text() == CURVE
    assert read_status(same) == {"state": "done", "env_steps": 200}
    assert sorted(p.name for p in same.iterdir()) == ["curve.jsonl", "run.json", "status.json"]
    record = read_run_record(written_out)
    assert record["run_id"] == seed1.run_id and record["spec"] == seed1.to_dict()
    assert record["copied_from"] == (source / "b-explicit").as_posix()
    assert record["adopted_from"] == {"spec": explicit.to_dict(), "run_id": explicit.run_id}

    again = adopt_from(spec_file, out, source)
    assert again.adopted == []
    assert again.skipped == {"other": 2, "unfinished": 2, "uncommitted": 2, "present": 2,
                             "no_policies": 0}
    assert adopt_runs(spec_file, out, source) == []


def test_adopt_runs_gives_the_new_run_directories(tmp_path: Path) -> None:
    spec_file = fake_spec(tmp_path, seeds=(0, 1))
    plan = _plan(spec_file)
    for planned in plan:
        _write_run(tmp_path / "source" / f"s{planned.spec.seed}", planned.spec)
    out = tmp_path / "study"
    assert adopt_runs(spec_file, out, tmp_path / "source") == [
        out / "runs" / p.directory_name for p in plan]


def test_a_pending_run_directory_is_replaced_and_a_started_one_kept(tmp_path: Path) -> None:
    """A run directory with no status (never started: only its claim file) takes the copy;
    one started here (interrupted) is the study's own and stays."""
    spec_file = fake_spec(tmp_path, seeds=(0, 1))
    plan = _plan(spec_file)
    for planned in plan:
        _write_run(tmp_path / "source" / f"s{planned.spec.seed}", planned.spec)
    out = tmp_path / "study"
    pending, started = (out / "runs" / p.directory_name for p in plan)
    pending.mkdir(parents=True)
    (pending / "claim.lock").write_text("")
    started.mkdir()
    (started / "status.json").write_text(json.dumps({"state": "interrupted"}))
    adoption = adopt_from(spec_file, out, tmp_path / "source")
    assert adoption.adopted == [pending]
    assert adoption.skipped["present"] == 1
    assert sorted(p.name for p in pending.iterdir()) == ["curve.jsonl", "run.json",
                                                         "status.json"]
    assert read_status(started) == {"state": "interrupted"}
    assert sorted(p.name for p in started.iterdir()) == ["status.json"]


def test_kept_policies_are_copied_for_the_policy_seeds_only(tmp_path: Path) -> None:
    """``policy_seeds`` chooses whose policy files travel (None: every seed's); a run
    without policy files is adopted all the same; run.json lists them either way."""
    spec_file = fake_spec(tmp_path, seeds=(0, 1, 2))
    plan = _plan(spec_file)
    source = tmp_path / "source"
    for planned in plan[:2]:
        _write_run(source / f"s{planned.spec.seed}", planned.spec, listed_policies=True,
                   policy_files=True)
    _write_run(source / "s2", plan[2].spec)
    some = adopt_from(spec_file, tmp_path / "some", source, policy_seeds={0})
    assert [(d / "policies" / "final.pt").is_file() for d in some.adopted] == [
        True, False, False]
    assert read_run_record(some.adopted[1])["policies"] == [
        {"file": "policies/final.pt", "sha256": "ab" * 32}]
    every = adopt_from(spec_file, tmp_path / "every", source)
    assert [(d / "policies" / "final.pt").read_bytes() if (d / "policies").is_dir() else None
            for d in every.adopted] == [b"policy", b"policy", None]
    none = adopt_from(spec_file, tmp_path / "none", source, policy_seeds=set())
    assert [(d / "policies").exists() for d in none.adopted] == [False, False, False]


def test_with_policies_takes_only_runs_whose_policies_are_listed_and_there(
        tmp_path: Path) -> None:
    spec_file = fake_spec(tmp_path, seeds=(0, 1, 2, 3))
    plan = _plan(spec_file)
    source = tmp_path / "source"
    _write_run(source / "s0", plan[0].spec, listed_policies=True, policy_files=True)
    _write_run(source / "s1", plan[1].spec, listed_policies=True)  # the files are gone
    _write_run(source / "s2", plan[2].spec, policy_files=True)  # listed in no run.json
    _write_run(source / "s3", plan[3].spec)
    videos = adopt_from(spec_file, tmp_path / "videos", source, with_policies=True)
    assert videos.adopted == [tmp_path / "videos" / "runs" / plan[0].directory_name]
    assert videos.skipped == {"other": 0, "unfinished": 0, "uncommitted": 0, "present": 0,
                              "no_policies": 3}
    assert len(adopt_from(spec_file, tmp_path / "all", source).adopted) == 4


def test_a_copy_that_fails_midway_leaves_no_run_in_the_study(tmp_path: Path) -> None:
    """The copy is staged in a hidden folder beside the run directories and moved in whole:
    a run whose curve is missing fails the adoption and the study holds no run of it."""
    spec_file = fake_spec(tmp_path, seeds=(0,))
    (planned,) = _plan(spec_file)
    _write_run(tmp_path / "source" / "s0", planned.spec, curve=None)
    out = tmp_path / "study"
    with pytest.raises(FileNotFoundError, match=r"curve\.jsonl"):
        adopt_from(spec_file, out, tmp_path / "source")
    (staging,) = (out / "runs").iterdir()
    assert staging.name.startswith(".adopt-") and staging.is_dir()
    assert find_run_directories(out) == []
    assert read_status(out / "runs" / planned.directory_name) == {"state": "pending"}


# ----- is_copy and copied_runs ---------------------------------------------------------------
def _study_with_a_copy(tmp_path: Path) -> tuple[Path, Path, Path, list[PlannedRun]]:
    """A record (seeds 0, 1 done) and a study of seeds 0, 1, 2 into which seed 0 was
    adopted (marked) and seed 1 copied by hand (unmarked, as copies were before the
    marker); seed 2 is pending. Returns the spec, the record, the study and the plan."""
    spec_file = fake_spec(tmp_path, seeds=(0, 1, 2))
    plan = _plan(spec_file)
    record = tmp_path / "record"
    for planned in plan[:2]:
        _write_run(record / "runs" / planned.directory_name, planned.spec)
    study = tmp_path / "study"
    adopt_from(spec_file, study, record / "runs" / plan[0].directory_name)
    shutil.copytree(record / "runs" / plan[1].directory_name,
                    study / "runs" / plan[1].directory_name)
    return spec_file, record, study, plan


def test_a_marked_copy_is_a_copy_and_an_unmarked_one_needs_its_twin(tmp_path: Path) -> None:
    _, record, study, plan = _study_with_a_copy(tmp_path)
    marked, unmarked = (study / "runs" / p.directory_name for p in plan[:2])
    assert is_copy(marked) and is_copy(marked, [record])
    assert not is_copy(unmarked)
    assert is_copy(unmarked, [record])
    # A source that holds no such run, or is the study itself, is passed over for the next.
    assert is_copy(unmarked, [tmp_path / "elsewhere", study, record])
    assert not is_copy(unmarked, [study])
    assert not is_copy(record / "runs" / plan[1].directory_name, [record])


@pytest.mark.parametrize("change", ["provenance", "curve", "no_curve", "no_twin_curve"])
def test_an_unmarked_run_is_no_copy_unless_provenance_and_curve_match(
        tmp_path: Path, change: str) -> None:
    """A run trained again has a new start (provenance) or another curve; without either
    curve nothing tells it is a copy."""
    _, record, study, plan = _study_with_a_copy(tmp_path)
    unmarked = study / "runs" / plan[1].directory_name
    twin = record / "runs" / plan[1].directory_name
    if change == "provenance":
        run = json.loads((unmarked / "run.json").read_text())
        run["provenance"]["date_utc"] = "2030-01-01T00:00:00Z"
        (unmarked / "run.json").write_text(json.dumps(run))
    elif change == "curve":
        (unmarked / "curve.jsonl").write_text(CURVE + CURVE)
    elif change == "no_curve":
        (unmarked / "curve.jsonl").unlink()
    else:
        (twin / "curve.jsonl").unlink()
    assert not is_copy(unmarked, [record])


def test_copied_runs_lists_the_finished_copies_in_index_order(tmp_path: Path) -> None:
    """Not a pending run (no directory), not a run trained here, not an unfinished copy;
    the unmarked copy only given its source; a directory with no study in it has none."""
    _, record, study, plan = _study_with_a_copy(tmp_path)
    marked, unmarked, _ = (study / "runs" / p.directory_name for p in plan)
    assert copied_runs(study) == [marked]
    assert copied_runs(study, [record]) == [marked, unmarked]
    assert copied_runs(str(study), (str(record),)) == [marked, unmarked]
    (marked / "status.json").write_text(json.dumps({"state": "interrupted"}))
    assert copied_runs(study, [record]) == [unmarked]
    trained = _write_run(tmp_path / "trained" / "runs" / plan[0].directory_name,
                         plan[0].spec, date="2024-06-01T00:00:00Z")
    shutil.rmtree(marked)
    shutil.copytree(trained, marked)  # seed 0 trained here now: no source names it
    assert copied_runs(study, [record]) == [unmarked]
    assert copied_runs(tmp_path / "nothing-here") == []
    assert copied_runs(tmp_path / "nothing-here", [record]) == []
