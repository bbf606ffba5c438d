"""The main command says what it did: how many of the grid's runs it copied from the record
and how many it trained; --no-reuse trains them instead; adopt says why it left runs out."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from benchmark import cli
from benchmark.study import run_study
from benchmark.study.runner import adopt_from, copied_runs, is_copy
from tests.study.test_study import fake_spec, mark_committed


def _record(tmp_path: Path, seeds=(0, 1)) -> Path:
    """A committed record of the fake study with ``seeds`` done (under results/studies)."""
    record = tmp_path / "results" / "studies" / "fake"
    run_study(fake_spec(tmp_path, seeds=seeds), record, workers=1, progress=False)
    mark_committed(record)
    return record


def test_the_report_counts_copies_and_trained_runs(tmp_path: Path) -> None:
    record = _record(tmp_path)
    spec = fake_spec(tmp_path, seeds=(0, 1, 2))  # the grid grew by a seed
    work = tmp_path / "runs" / "fake"
    first = run_study(spec, work, workers=1, progress=False, reuse=[record])
    assert (first.reused, first.reused_now, first.trained, first.trained_now) == (2, 2, 1, 1)
    again = run_study(spec, work, workers=1, progress=False, reuse=[record])
    assert (again.reused, again.reused_now, again.trained, again.trained_now) == (2, 0, 1, 0)
    copies = copied_runs(work)
    assert sorted(json.loads((d / "run.json").read_text())["spec"]["seed"]
                  for d in copies) == [0, 1]
    for directory in copies:  # each copy names the run it came from
        source = Path(json.loads((directory / "run.json").read_text())["copied_from"])
        assert source.parent == record / "runs" and source.name == directory.name


def test_a_copy_made_before_the_marker_is_told_by_provenance_and_curve(tmp_path: Path) -> None:
    record = _record(tmp_path, seeds=(0,))
    (original,) = [d for d in (record / "runs").iterdir()]
    old_copy = tmp_path / "old" / "runs" / original.name
    shutil.copytree(original, old_copy)  # as adopt copied before it marked copies
    assert not is_copy(old_copy) and is_copy(old_copy, [record])
    retrained = json.loads((old_copy / "run.json").read_text())
    retrained["provenance"]["date_utc"] = "2030-01-01T00:00:00Z"  # trained again: a new start
    (old_copy / "run.json").write_text(json.dumps(retrained))
    assert not is_copy(old_copy, [record])


def test_the_seeds_filter_runs_only_those_seeds(tmp_path: Path) -> None:
    spec = fake_spec(tmp_path, seeds=(0, 1, 2))
    report = run_study(spec, tmp_path / "s", workers=1, progress=False, seeds=[2])
    assert report.trained_now == 1 and report.status.counts["pending"] == 2
    with pytest.raises(ValueError, match=r"--seeds \[7\]: not seeds of study 'fake'"):
        run_study(spec, tmp_path / "s", workers=1, progress=False, seeds=[7])


def test_the_seeds_filter_knows_the_seeds_a_cell_lists(tmp_path: Path) -> None:
    """A spec whose cells list their own seeds (the power plan's: seeds_per_cell) takes
    those seeds in --seeds, not only the study-wide list."""
    path = fake_spec(tmp_path, seeds=(0,))
    path.write_text(path.read_text() + "seeds_per_cell = {Reach = [3, 4]}\n")
    report = run_study(path, tmp_path / "s", workers=1, progress=False, seeds=[4])
    assert report.trained_now == 1 and report.status.counts["pending"] == 1
    with pytest.raises(ValueError, match=r"--seeds \[0\]: not seeds of study 'fake' "
                                         r"\(\[3, 4\]\)"):
        run_study(path, tmp_path / "s", workers=1, progress=False, seeds=[0])


def test_study_run_prints_the_counts_last_and_the_way_to_train_instead(
        tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)  # results/studies/fake is the committed record here
    _record(tmp_path)
    capsys.readouterr()  # the record's own study lines
    spec = str(fake_spec(tmp_path, seeds=(0, 1, 2)))
    assert cli.main(["study", "run", spec, "--quiet", "--workers", "1",
                     "--build-results"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("study directory: runs/studies/fake; reusing the finished "
                               "runs of results/studies/fake")
    assert lines[1] == "study fake: 2 of 3 runs done; resuming 0, starting 1"
    assert lines[2] == "wrote runs/studies/fake/results.parquet"
    assert lines[3].startswith("wrote runs/studies/fake/results.md (per cell final success")
    assert lines[-3] == ("reused 2 finished runs copied from results/studies/fake (2 this "
                         "time); trained 1 here (1 this time)")
    assert f"railbench study run {spec} --no-reuse [--tasks T" in lines[-2]
    assert "into runs/studies/fake-retrain" in lines[-2]
    assert lines[-1] == ("  compare them with the record: railbench compare runs/studies/fake "
                         "results/studies/fake")
    # Training the copied runs: not into the directory that holds the copies...
    assert cli.main(["study", "run", spec, "--quiet", "--no-reuse", "--out",
                     "runs/studies/fake"]) == 2
    assert "holds 2 finished runs copied from another study" in capsys.readouterr().err
    # ...but into its own, where every run trains.
    assert cli.main(["study", "run", spec, "--quiet", "--workers", "1", "--no-reuse",
                     "--seeds", "0"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0] == ("study directory: runs/studies/fake-retrain; copying no finished runs "
                      "in (--no-reuse): each run is trained here, or resumed from its "
                      "checkpoint")
    assert out[-2] == "reused no runs (--no-reuse); trained 1 here (1 this time)"
    assert out[-1].endswith("railbench compare runs/studies/fake-retrain results/studies/fake")


def test_adopt_says_why_runs_were_left_out(tmp_path: Path, capsys) -> None:
    record = _record(tmp_path, seeds=(0, 1))
    other = tmp_path / "results" / "studies" / "other"  # another protocol's run
    run_study(fake_spec(tmp_path, name="other", seeds=(0,), budget=100), other, workers=1,
              progress=False)
    mark_committed(other)
    capsys.readouterr()  # the set-up study's own lines
    unfinished = record.parent / "unfinished"
    shutil.copytree(next((record / "runs").iterdir()), unfinished / "run")
    (unfinished / "run" / "status.json").write_text(json.dumps({"state": "interrupted"}))
    spec = fake_spec(tmp_path, seeds=(0, 1))
    out = tmp_path / "study"
    adoption = adopt_from(spec, out, record.parent)
    assert len(adoption.adopted) == 2
    assert adoption.skipped == {"other": 1, "unfinished": 1, "uncommitted": 0, "present": 0,
                                "no_policies": 0}
    assert cli.main(["study", "adopt", str(spec), "--out", str(out), "--from",
                     str(record.parent)]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed == [f"0 finished runs of {record.parent} joined {out}; left out: 1 not runs "
                       "of this grid (another spec, config or evaluation protocol), 1 "
                       "unfinished, 2 already in the study"]
    assert cli.main(["study", "adopt", str(spec), "--out", str(tmp_path / "fresh"), "--from",
                     str(other)]) == 0
    hint = capsys.readouterr().out.strip().splitlines()
    assert hint[0].endswith("left out: 1 not runs of this grid (another spec, config or "
                            "evaluation protocol)")
    assert "train it with the spec's settings" in hint[1]
