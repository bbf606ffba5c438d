"""Carrying a tuning protocol's state across machines (benchmark.tune.state): a snapshot
holds the storage and the finished runs only, and a restore puts them back without
overwriting live state."""

from __future__ import annotations

import json
from pathlib import Path

import optuna
import pytest

from benchmark.cli.tune import main
from benchmark.tune import state as tune_state


def _run(directory: Path, state: str, curve: str) -> None:
    directory.mkdir(parents=True)
    (directory / "status.json").write_text(json.dumps({"state": state}))
    (directory / "curve.jsonl").write_text(curve)
    (directory / "run.json").write_text("{}")
    (directory / "checkpoint.pt").write_bytes(b"weights")


def _workers_out(root: Path) -> str:
    root.mkdir()
    storage = f"sqlite:///{root / 'tuning.db'}"
    study = optuna.create_study(study_name="rail-Push", storage=storage)
    study.add_trial(optuna.trial.create_trial(params={"x": 1.0}, value=0.5,
                                              distributions={"x": optuna.distributions
                                                             .FloatDistribution(0, 2)}))
    _run(root / "rail-Push" / "trial-0000" / "expert-seed10000", "done", "finished\n")
    _run(root / "rail-Push" / "trial-0001" / "expert-seed10000", "done", "also\n")
    _run(root / "rail-Push" / "trial-0001" / "poor-seed10000", "running", "half\n")
    return storage


def test_snapshot_then_restore_carries_the_study_and_the_finished_runs(tmp_path) -> None:
    storage = _workers_out(tmp_path / "old")
    state = tmp_path / "state"
    path, copied = tune_state.snapshot(storage, tmp_path / "old", state)
    assert path == state / "tuning.db" and copied == 2
    assert sorted(p.relative_to(state).as_posix() for p in state.rglob("*") if p.is_file()) \
        == ["rail-Push/trial-0000/expert-seed10000/curve.jsonl",
            "rail-Push/trial-0000/expert-seed10000/run.json",
            "rail-Push/trial-0000/expert-seed10000/status.json",
            "rail-Push/trial-0001/expert-seed10000/curve.jsonl",
            "rail-Push/trial-0001/expert-seed10000/run.json",
            "rail-Push/trial-0001/expert-seed10000/status.json",
            "tuning.db"]  # no checkpoint, no unfinished run
    new = tmp_path / "new"
    assert tune_state.restore(state, new) == (new / "tuning.db", 2)
    study = optuna.load_study(study_name="rail-Push", storage=f"sqlite:///{new / 'tuning.db'}")
    assert [(t.params, t.value) for t in study.trials] == [({"x": 1.0}, 0.5)]
    assert (new / "rail-Push/trial-0001/expert-seed10000/curve.jsonl").read_text() == "also\n"
    with pytest.raises(tune_state.TuneStateError, match=r"a storage is already there; "
                       r"restore into an empty runs folder \(or move it away first\)$"):
        tune_state.restore(state, new)


def test_bad_input_is_named(tmp_path, capsys) -> None:
    with pytest.raises(tune_state.TuneStateError, match=r"copies a SQLite storage .*; dump "
                       r"other databases with their own tools$"):
        tune_state.snapshot("postgresql://host/db", tmp_path, tmp_path / "state")
    with pytest.raises(tune_state.TuneStateError, match="no SQLite storage there"):
        tune_state.snapshot(f"sqlite:///{tmp_path / 'absent.db'}", tmp_path, tmp_path / "s")
    assert main(["restore", "--state", str(tmp_path / "empty"), "--runs",
                 str(tmp_path / "runs")]) == 2
    assert "no tuning.db; is it a `railbench tune snapshot` folder?" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_the_cli_snapshots(tmp_path, capsys) -> None:
    storage = _workers_out(tmp_path / "old")
    assert main(["snapshot", "--storage", storage, "--runs", str(tmp_path / "old"),
                 "--state", str(tmp_path / "state")]) == 0
    assert "and 2 finished runs' records" in capsys.readouterr().out


def _curve(directory: Path, wall_s: float) -> None:
    directory.mkdir(parents=True)
    (directory / "curve.jsonl").write_text(json.dumps({"env_steps": 10, "wall_s": wall_s}) + "\n")


def test_core_hours_count_every_attempt_even_of_runs_a_machine_lost(tmp_path) -> None:
    from types import SimpleNamespace

    from benchmark.tune.report import trials_core_hours
    from benchmark.tune.search import ATTEMPT_WALL_ATTR

    def trial(directory: str, wall: float | None = None, state=optuna.trial.TrialState.FAIL,
              **attrs) -> SimpleNamespace:
        recorded = {} if wall is None else {ATTEMPT_WALL_ATTR: wall}
        return SimpleNamespace(user_attrs={"directory": directory, **recorded, **attrs},
                               state=state)

    _curve(tmp_path / "trial-0000" / "expert-seed10000", 360.0)  # kept, trained before walls
    _curve(tmp_path / "trial-0001" / "expert-seed10000", 1440.0)  # resumed over two attempts
    attributed = [trial("trial-0001", 720.0),  # died at 720 s of wall (its first run's)
                  trial("trial-0001", 1080.0),  # the retry: the rest, and the second run
                  trial("trial-0002", 3600.0),  # pruned: its run's record lost with a machine
                  trial("trial-0003", 999.0, surplus=True),  # never ran
                  # a retry not started yet: its attributes are the failed attempt's copy
                  trial("trial-0002", 3600.0, state=optuna.trial.TrialState.WAITING)]
    hours, lower_bound = trials_core_hours(attributed, tmp_path)
    assert hours == pytest.approx((720 + 1080 + 3600) / 3600) and not lower_bound
    hours, lower_bound = trials_core_hours([trial("trial-0000"), *attributed], tmp_path)
    assert hours == pytest.approx((360 + 720 + 1080 + 3600) / 3600) and lower_bound


def test_a_requeued_trial_is_not_marked_surplus(tmp_path) -> None:
    from benchmark.tune.study import _requeue

    study = optuna.create_study()
    study.enqueue_trial({"x": 1.0})
    trial = study.ask({"x": optuna.distributions.FloatDistribution(0, 2)})
    trial.set_user_attr("surplus", True)
    trial.set_user_attr("directory", "trial-0000")
    study.tell(trial, state=optuna.trial.TrialState.FAIL)
    _requeue(study, study.trials[0])
    copy = study.trials[-1]
    assert copy.state == optuna.trial.TrialState.WAITING and copy.params == {"x": 1.0}
    assert copy.user_attrs == {"directory": "trial-0000"}


def test_a_run_whose_status_is_being_written_is_skipped_not_the_end(tmp_path) -> None:
    """A status.json caught mid-write (not JSON yet) is not finished; the runs after it in
    order still are."""
    _run(tmp_path / "rail-Push" / "trial-0000" / "a-seed10000", "done", "first\n")
    (tmp_path / "rail-Push" / "trial-0000" / "a-seed10000" / "status.json").write_text('{"sta')
    _run(tmp_path / "rail-Push" / "trial-0000" / "b-seed10000", "done", "second\n")
    assert [run.name for run in tune_state.finished_runs(tmp_path)] == ["b-seed10000"]


def test_the_storage_is_read_read_only_waiting_for_the_workers_locks(tmp_path,
                                                                     monkeypatch) -> None:
    """The copy opens the workers' database read-only (a URI, ``mode=ro``) and waits up to
    a minute for a worker's lock (SQLite's default is 5 s; a worker commits trials while a
    snapshot is taken)."""
    storage = _workers_out(tmp_path / "old")
    opened = []
    connect = tune_state.sqlite3.connect

    def recording_connect(database, *args, **kwargs):
        opened.append((str(database), kwargs))
        return connect(database, *args, **kwargs)

    monkeypatch.setattr(tune_state.sqlite3, "connect", recording_connect)
    tune_state.snapshot(storage, tmp_path / "old", tmp_path / "state")
    reader = [(name, kwargs) for name, kwargs in opened if name.startswith("file:")]
    assert reader == [(f"file:{tmp_path / 'old' / 'tuning.db'}?mode=ro",
                       {"uri": True, "timeout": 60})]
