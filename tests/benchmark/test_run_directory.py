"""A run directory's files (benchmark/run/directory.py), on files written by hand, without a
run: the bytes of a JSON file, which folders are runs, each refusal of a run record (its
exact message: the file and the missing or bad field), which segments ran uncommitted code,
the curve and its bad lines, which temp files are stale, the status and progress a reader
gets from missing, partial or broken files, and the names of kept policies and of a run's
default folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from benchmark.common.fileio import atomic_output
from benchmark.core.evaluation import EvaluationRecord
from benchmark.run.directory import (
    PROGRESS_FILE,
    atomic_write_json,
    default_run_directory,
    find_run_directories,
    policy_label,
    read_curve,
    read_progress,
    read_run_record,
    read_status,
    remove_stale_temp_files,
    uncommitted_segments,
)
from benchmark.run.spec import RunSpec

SPEC = {"method": "bc", "task": "Push", "seed": 0, "budget_env_steps": 100}
RECORD = {"spec": SPEC, "method_config": {}, "provenance": {}}


def _write(directory: Path, name: str, data: Any) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


# ----- JSON files and run folders -----------------------------------------------------------
def test_a_json_file_is_indented_sorted_and_ends_in_a_newline(tmp_path: Path) -> None:
    atomic_write_json(tmp_path / "sub" / "x.json", {"b": 1, "a": [2, {"d": 3, "c": None}]})
    assert (tmp_path / "sub" / "x.json").read_text() == (
        '{\n  "a": [\n    2,\n    {\n      "c": null,\n      "d": 3\n    }\n  ],\n'
        '  "b": 1\n}\n')
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["x.json"]


def test_runs_are_found_sorted_at_any_depth_and_the_root_may_be_one(tmp_path: Path) -> None:
    for name in ("z", "b/deep/er", "a", "", "m.x/run"):
        _write(tmp_path / name, "run.json", "{}")
    (tmp_path / "empty").mkdir()
    _write(tmp_path / "notes", "run.json.txt", "{}")
    # Sorted by the path of run.json: the root's own sorts as the name "run.json".
    assert find_run_directories(tmp_path) == [
        tmp_path / "a", tmp_path / "b/deep/er", tmp_path / "m.x/run", tmp_path, tmp_path / "z"]
    assert find_run_directories(str(tmp_path / "b")) == [tmp_path / "b/deep/er"]
    assert find_run_directories(tmp_path / "empty") == []


def test_a_run_below_a_dot_folder_at_any_depth_is_no_run(tmp_path: Path) -> None:
    for name in ("runs/a", "runs/.a.k2x9", "runs/b/.old/c", "x.y/.z/run", "ok.d/run"):
        _write(tmp_path / name, "run.json", "{}")
    assert find_run_directories(tmp_path) == [tmp_path / "ok.d/run", tmp_path / "runs/a"]


# ----- the run record ------------------------------------------------------------------------
def test_a_run_record_is_read_back_whole(tmp_path: Path) -> None:
    record = {**RECORD, "segments": [], "extra": 1}
    _write(tmp_path, "run.json", record)
    assert read_run_record(tmp_path) == record
    assert read_run_record(str(tmp_path)) == record


@pytest.mark.parametrize("record, bad", [
    ({"method_config": {}, "provenance": {}}, "'spec'"),
    ({**RECORD, "spec": [SPEC]}, "'spec'"),
    ({"spec": SPEC, "provenance": {}}, "'method_config'"),
    ({**RECORD, "method_config": "x"}, "'method_config'"),
    ({"spec": SPEC, "method_config": {}}, "'provenance'"),
    ({**RECORD, "provenance": None}, "'provenance'"),
    *(({**RECORD, "spec": {k: v for k, v in SPEC.items() if k != field}}, repr(field))
      for field in SPEC),
    ([RECORD], "list indices must be integers or slices, not str"),
])
def test_a_run_record_lacking_a_field_is_refused_naming_it(tmp_path: Path, record: Any,
                                                           bad: str) -> None:
    path = _write(tmp_path, "run.json", record)
    with pytest.raises(ValueError) as error:
        read_run_record(tmp_path)
    assert str(error.value) == f"{path}: not a run record (missing or bad {bad})"
    assert isinstance(error.value.__cause__, KeyError | TypeError)


def test_a_run_record_that_is_no_json_is_refused_naming_the_file(tmp_path: Path) -> None:
    path = _write(tmp_path, "run.json", "{not json")
    with pytest.raises(ValueError, match=r"not a run record \(missing or bad Expecting") as error:
        read_run_record(tmp_path)
    assert str(error.value).startswith(f"{path}: not a run record (missing or bad Expecting ")
    assert isinstance(error.value.__cause__, json.JSONDecodeError)


def test_a_missing_run_record_says_there_is_none(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError) as error:
        read_run_record(tmp_path / "nowhere")
    assert str(error.value) == f"{tmp_path / 'nowhere' / 'run.json'}: no run record here"
    assert error.value.__cause__ is None and error.value.__suppress_context__


def _provenance(**git: Any) -> dict[str, Any]:
    return {"git": git}


@pytest.mark.parametrize("provenance, uncommitted", [
    (_provenance(commit="a" * 40, dirty=False), 0),
    (_provenance(commit="a" * 40, dirty=True), 1),
    (_provenance(commit="a" * 40), 1),  # dirtiness unknown
    (_provenance(commit="a" * 40, dirty=None), 1),
    (_provenance(commit="a" * 40, dirty=0), 1),  # only False says clean
    (_provenance(dirty=False), 1),  # no commit
    (_provenance(commit="", dirty=False), 1),
    (_provenance(commit=None, dirty=False), 1),
    ({}, 1),  # no git at all
])
def test_a_segment_is_uncommitted_unless_clean_at_a_commit(provenance: dict[str, Any],
                                                           uncommitted: int) -> None:
    clean = {"provenance": _provenance(commit="b" * 40, dirty=False)}
    assert uncommitted_segments({"provenance": {}, "segments": [
        clean, {"provenance": provenance}, clean]}) == uncommitted
    # A record of before segments: its one provenance is its one segment.
    assert uncommitted_segments({"provenance": provenance}) == uncommitted
    assert uncommitted_segments({"provenance": provenance, "segments": []}) == uncommitted
    assert uncommitted_segments({"provenance": provenance, "segments": None}) == uncommitted


def test_every_uncommitted_segment_is_counted() -> None:
    dirty = {"provenance": _provenance(commit="a" * 40, dirty=True)}
    clean = {"provenance": _provenance(commit="a" * 40, dirty=False)}
    assert uncommitted_segments({"provenance": {}, "segments": [dirty, clean, dirty, dirty]}) == 3
    assert uncommitted_segments({"provenance": {}, "segments": [clean, clean]}) == 0


# ----- the curve -----------------------------------------------------------------------------
def _row(env_steps: int, **diagnostics: float) -> dict[str, Any]:
    return {"env_steps": env_steps, "success_rate": 0.5, "mean_return": -1.0,
            "mean_final_distance": 0.2, "wall_s": 3.0, "episodes": 10, **diagnostics}


def test_the_curve_is_each_lines_record_in_order(tmp_path: Path) -> None:
    assert read_curve(tmp_path) == []
    _write(tmp_path, "curve.jsonl", json.dumps(_row(0)) + "\n"
           + json.dumps(_row(500, loss=0.25)) + "\n")
    assert read_curve(tmp_path) == [
        EvaluationRecord.from_dict(_row(0)), EvaluationRecord.from_dict(_row(500, loss=0.25))]
    assert read_curve(tmp_path)[1].diagnostics == {"loss": 0.25}
    _write(tmp_path, "curve.jsonl", "")
    assert read_curve(tmp_path) == []


@pytest.mark.parametrize("line, reason", [
    ("{broken", "Expecting property name enclosed in double quotes: line 1 column 2 (char 1)"),
    (json.dumps({"env_steps": 1}), "evaluation record lacks field(s) ['episodes', "
     "'mean_final_distance', 'mean_return', 'success_rate', 'wall_s']"),
    (json.dumps({**_row(1), "loss": "high"}), "could not convert string to float: 'high'"),
    (json.dumps({**_row(1), "loss": None}), "float() argument must be a string or a real "
     "number, not 'NoneType'"),
])
def test_a_bad_curve_line_is_refused_naming_its_file_and_line_number(
        tmp_path: Path, line: str, reason: str) -> None:
    path = _write(tmp_path, "curve.jsonl", json.dumps(_row(0)) + "\n" + line + "\n")
    with pytest.raises(ValueError) as error:
        read_curve(tmp_path)
    assert str(error.value) == f"{path}:2: bad evaluation record ({reason})"
    assert isinstance(error.value.__cause__, ValueError | TypeError)


# ----- stale temp files ----------------------------------------------------------------------
def test_only_temp_files_of_run_files_or_of_files_present_are_stale(tmp_path: Path) -> None:
    """``.<name>.<random>``: stale where ``<name>`` is a run file (present or not) or any file
    present; kept otherwise, and folders always (a staged run directory is no temp file)."""
    _write(tmp_path, "notes.txt", "mine")
    _write(tmp_path, "progress.json", "{}")
    stale = [_write(tmp_path, name, "half") for name in (
        ".run.json.a1", ".curve.jsonl.b2", ".status.json.c3", ".checkpoint.pt.d4",
        ".progress.json.e5", ".notes.txt.f6")]
    kept = [_write(tmp_path, name, "mine") for name in (
        ".curve.x", ".other.json.g7", ".run.json", ".curve.jsonl", ".hidden")]
    (tmp_path / ".run.json.staged").mkdir()
    assert sorted(remove_stale_temp_files(tmp_path)) == sorted(stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [".run.json.staged", "notes.txt", "progress.json", *(p.name for p in kept)])
    assert remove_stale_temp_files(tmp_path) == []


def test_the_temp_files_atomic_output_names_are_the_stale_ones(tmp_path: Path) -> None:
    """What a writer killed between creating its temp file and renaming it leaves: the name
    ``atomic_output`` chose (``.<name>.<random><suffix>``), for a run file and for another
    file present; the finished files themselves stay."""
    _write(tmp_path, "progress.json", "{}")
    left = []
    for name in ("status.json", "curve.jsonl", "progress.json"):
        with pytest.raises(KeyboardInterrupt), atomic_output(tmp_path / name) as temp:
            left.append(temp)
            raise KeyboardInterrupt  # atomic_output removes it: recreate what a kill leaves
    for temp in left:
        temp.write_text("half")
    assert all(temp.name.startswith(f".{name}.") and temp.name.endswith(Path(name).suffix)
               and len(temp.name) > len(name) + 1 + len(Path(name).suffix)
               for temp, name in zip(left, ("status.json", "curve.jsonl", "progress.json"),
                                     strict=True))
    assert sorted(remove_stale_temp_files(tmp_path)) == sorted(left)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["progress.json"]


def test_a_temp_file_of_a_dot_file_present_is_stale(tmp_path: Path) -> None:
    """``atomic_output`` of ``.hidden`` writes ``..hidden.<random>``: a file's temp file
    whatever its name."""
    _write(tmp_path, ".hidden", "mine")
    stale = _write(tmp_path, "..hidden.k1", "half")
    assert remove_stale_temp_files(tmp_path) == [stale]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hidden"]


def test_a_directory_not_made_yet_has_no_stale_temp_files(tmp_path: Path) -> None:
    assert remove_stale_temp_files(tmp_path / "not-yet") == []
    assert not (tmp_path / "not-yet").exists()


def test_a_temp_file_beside_a_folder_of_its_name_is_stale(tmp_path: Path) -> None:
    (tmp_path / "policies").mkdir()
    stale = _write(tmp_path, ".policies.h8", "half")
    assert remove_stale_temp_files(tmp_path) == [stale]
    assert not stale.exists()


def test_a_temp_file_its_writer_renames_meanwhile_is_no_error(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A writer still at work may rename its temp file over the real one between this
    finding the temp file and removing it: that is no error (the file is gone either way)."""
    temp = _write(tmp_path, ".status.json.k3", '{"state": "done"}')
    is_file = Path.is_file

    def renamed_right_after(path: Path) -> bool:
        found = is_file(path)
        if path == temp:
            temp.replace(tmp_path / "status.json")
        return found

    monkeypatch.setattr(Path, "is_file", renamed_right_after)
    assert remove_stale_temp_files(tmp_path) == [temp]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["status.json"]
    assert read_status(tmp_path) == {"state": "done"}


# ----- status and progress -------------------------------------------------------------------
def test_a_run_that_never_started_is_pending(tmp_path: Path) -> None:
    assert read_status(tmp_path) == {"state": "pending"}
    assert read_status(str(tmp_path)) == {"state": "pending"}
    _write(tmp_path, "status.json", {"state": "done", "env_steps": 7})
    assert read_status(str(tmp_path)) == {"state": "done", "env_steps": 7}


@pytest.mark.parametrize("status, progress, steps", [
    (None, None, 0),
    ({"state": "running"}, None, 0),
    ({"state": "running", "env_steps": 500}, None, 500),
    ({"state": "running", "env_steps": 500}, {"env_steps": 700}, 700),
    ({"state": "running", "env_steps": 500}, {"env_steps": 300}, 500),
    ({"state": "running", "env_steps": "500"}, {"env_steps": "900"}, 900),
    (None, {"env_steps": 200}, 200),
    ({"state": "running", "env_steps": 500}, "{half", 500),
    ({"state": "running", "env_steps": 500}, {"steps": 900}, 500),
    ({"state": "running", "env_steps": 500}, {"env_steps": None}, 500),
    ({"state": "running", "env_steps": 500}, {"env_steps": "x"}, 500),
    ({"state": "running", "env_steps": 500}, [900], 500),
])
def test_the_progress_is_the_later_of_status_and_progress_file(
        tmp_path: Path, status: Any, progress: Any, steps: int) -> None:
    if status is not None:
        _write(tmp_path, "status.json", status)
    if progress is not None:
        _write(tmp_path, PROGRESS_FILE, progress)
    assert read_progress(tmp_path) == steps


def test_a_progress_file_that_cannot_be_read_is_ignored(tmp_path: Path) -> None:
    _write(tmp_path, "status.json", {"state": "running", "env_steps": 500})
    (tmp_path / PROGRESS_FILE).mkdir()  # reading it: IsADirectoryError, an OSError
    assert read_progress(tmp_path) == 500


# ----- names ---------------------------------------------------------------------------------
@pytest.mark.parametrize("env_steps, label", [
    (0, "0k"), (1000, "1k"), (50_000, "50k"), (1_000_000, "1000k"), (999, "999"),
    (1001, "1001"), (1500, "1500"), (2, "2")])
def test_a_kept_policy_is_named_in_thousands_where_it_can_be(env_steps: int,
                                                             label: str) -> None:
    assert policy_label(env_steps) == label


def test_a_runs_default_folder_names_task_method_level_seed_and_budget() -> None:
    plain = RunSpec(method="ddpg-her", task="Push", seed=3, budget_env_steps=2000)
    assert default_run_directory(plain) == Path("runs/Push/ddpg-her/seed3-2000")
    assert default_run_directory(plain, "out") == Path("out/Push/ddpg-her/seed3-2000")
    demos = RunSpec(method="rail", task="Reach", seed=0, budget_env_steps=500,
                    demo_level="poor")
    assert default_run_directory(demos, Path("x")) == Path("x/Reach/rail-poor/seed0-500")
