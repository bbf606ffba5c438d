"""The tuning protocol's workers: two processes on one study, and a worker killed mid-trial,
each on SQLite (workers on one disk) and on a throwaway PostgreSQL server (workers on several
machines: tests/postgres.py; skipped, saying why, where PostgreSQL or psycopg is missing)."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmark.run.directory import read_curve
from benchmark.study.tuned_params import load_tuned_params
from benchmark.tune import protocol as tune_protocol
from benchmark.tune.search import ATTEMPT_WALL_ATTR, evaluations_per_run, reference_params, run_auc
from benchmark.tune.study import lost_schema_race, open_storage
from tests.postgres import throwaway_server

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

GRID = """schema_version = 1
name = "tiny"
tasks = ["Reach"]
seeds = [0]
budget_env_steps = 300
[evaluation]
every_env_steps = 100
episodes = 2
[methods.ddpg-her]
"""

PROTOCOL = """schema_version = 1
task = "Reach"
demo_levels = []
seeds = {seeds}
trials = {trials}
objective = "auc"
budget_fraction = {fraction}
grid = "{grid}"
[sampler]
kind = "tpe"
seed = 5
n_startup_trials = 2
multivariate = true
constant_liar = true
[pruner]
kind = "median"
n_startup_trials = 10
warmup_fraction = 0.0
[methods.ddpg-her]
base_overrides = {{hidden_sizes = [32, 32], updates_per_cycle = 5}}
"""


def _protocol(tmp_path: Path, trials: int, fraction: float = 1.0,
              seeds: tuple[int, ...] = (10000, 10001)) -> Path:
    (tmp_path / "grid.toml").write_text(GRID)
    path = tmp_path / "tuning.toml"
    path.write_text(PROTOCOL.format(trials=trials, fraction=fraction, seeds=list(seeds),
                                    grid=tmp_path / "grid.toml"))
    return path


def _worker(protocol: Path, storage: str, out: Path, index: int,
            *extra: str) -> subprocess.Popen:
    env = {**os.environ, "MUJOCO_GL": "disable", "RAILBENCH_ALLOW_DIRTY": "1"}
    log = (out.parent / f"worker-{index}.log").open("w")
    return subprocess.Popen(
        [sys.executable, "-m", "benchmark.cli", "tune", "work", "--protocol", str(protocol),
         "--storage", storage, "--out", str(out), "--worker", str(index), *extra],
        stdout=log, stderr=subprocess.STDOUT, env=env)


def _study(protocol: Path, storage: str):
    import optuna

    config = tune_protocol.tune_config(tune_protocol.load_protocol(protocol), "ddpg-her",
                                       storage=storage)
    return optuna.load_study(study_name=config.resolved_study_name,
                             storage=open_storage(storage))


def _log(out: Path, index: int) -> str:
    return (out.parent / f"worker-{index}.log").read_text()


@pytest.fixture(scope="module")
def postgresql_server():
    """One throwaway PostgreSQL server for this module's tests (a database each)."""
    with throwaway_server() as server:
        yield server


@pytest.fixture(params=["sqlite", "postgresql"])
def storage(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """The workers' RDB storage URL: a SQLite file, or a new database on the PostgreSQL
    server (``postgresql://...``, as workers on other machines are given it)."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'tuning.db'}"
    return request.getfixturevalue("postgresql_server").create_database()


def test_the_protocol_derives_each_method_budget_from_its_grid(tmp_path: Path) -> None:
    protocol = tune_protocol.load_protocol(_protocol(tmp_path, trials=3, fraction=0.5))
    config = tune_protocol.tune_config(protocol, "ddpg-her", worker=2)
    # 0.5 of the grid's 300 env steps, rounded to whole evaluation periods (100): 200.
    assert (config.budget_env_steps, config.eval_every_env_steps) == (200, 100)
    assert config.runs == [(None, 10000), (None, 10001)]  # no demonstrations: levels unused
    assert config.sampler_seed == 7 and config.enqueue_reference  # seed 5 + worker 2
    assert config.objective == "auc" and config.trials == 3
    bad = tmp_path / "tuning.toml"
    bad.write_text(bad.read_text().replace("seeds = [10000, 10001]", "seeds = [3]"))
    assert "seeds = [3]" in bad.read_text()
    with pytest.raises(tune_protocol.ProtocolError, match=r"tuning\.toml\.seeds.*>= 10000"):
        tune_protocol.load_protocol(bad)


OPEN_AT_ONCE = """
import os, sys, time
from pathlib import Path
from benchmark.tune.study import open_storage
url, barrier, count = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
(barrier / str(os.getpid())).touch()  # imported: ready
while len(list(barrier.iterdir())) < count:  # every process opens the storage at once
    time.sleep(0.01)
open_storage(url)
"""


@pytest.mark.parametrize("kind", ["sqlite", "postgresql"])
def test_processes_opening_a_new_database_at_once_all_get_the_storage(
        kind: str, tmp_path: Path, request: pytest.FixtureRequest) -> None:
    """Workers started together against a new database race to create Optuna's tables; the
    losers (duplicate table/type/row; on SQLite "table studies already exists", which
    failed CI once too) retry and find them. Four processes, two databases:
    the race that failed CI once (``relation "studies" already exists``) is met often."""
    for round_ in range(2):
        url = (f"sqlite:///{tmp_path / f'race-{round_}.db'}" if kind == "sqlite" else
               request.getfixturevalue("postgresql_server").create_database(prefix="race"))
        barrier = tmp_path / f"ready-{round_}"
        barrier.mkdir()
        processes = [subprocess.Popen([sys.executable, "-c", OPEN_AT_ONCE, url, str(barrier),
                                       "4"], stderr=subprocess.PIPE, text=True)
                     for _ in range(4)]
        for process in processes:
            _, error = process.communicate(timeout=120)
            assert process.returncode == 0, error


def test_only_the_schema_race_is_retried() -> None:
    import sqlalchemy.exc

    class DriverError(Exception):
        def __init__(self, sqlstate: str | None, text: str = "") -> None:
            super().__init__(text)
            self.sqlstate = sqlstate

    def error(kind, sqlstate, text=""):
        return kind("CREATE TABLE studies", {}, DriverError(sqlstate, text))

    for sqlstate in ("42P07", "42710", "23505"):  # duplicate table, object, unique row
        assert lost_schema_race(error(sqlalchemy.exc.ProgrammingError, sqlstate))
        assert lost_schema_race(error(sqlalchemy.exc.IntegrityError, sqlstate))
    # SQLite's driver has no SQLSTATE: its messages tell the race from a real error.
    for kind, sqlite_error in ((sqlalchemy.exc.OperationalError,
                                sqlite3.OperationalError("database is locked")),
                               (sqlalchemy.exc.OperationalError,
                                sqlite3.OperationalError("table studies already exists")),
                               (sqlalchemy.exc.IntegrityError, sqlite3.IntegrityError(
                                   "UNIQUE constraint failed: version_info.version_info_id"))):
        assert lost_schema_race(kind("CREATE TABLE studies", {}, sqlite_error))
    for text in ("unable to open database file", "attempt to write a readonly database"):
        assert not lost_schema_race(sqlalchemy.exc.OperationalError(
            "CREATE TABLE studies", {}, sqlite3.OperationalError(text)))
    assert not lost_schema_race(error(sqlalchemy.exc.OperationalError, None,
                                      "table studies already exists"))  # not SQLite's
    assert not lost_schema_race(error(sqlalchemy.exc.ProgrammingError, "42501"))  # no right
    assert not lost_schema_race(error(sqlalchemy.exc.OperationalError, "3D000",
                                      'database "x" does not exist'))
    assert not lost_schema_race(error(sqlalchemy.exc.OperationalError, "28P01",
                                      "password authentication failed"))


def test_two_workers_finish_one_study_at_its_trial_count(tmp_path: Path,
                                                         storage: str) -> None:
    from optuna.trial import TrialState

    protocol = _protocol(tmp_path, trials=4, seeds=(10000,))
    out = tmp_path / "out"
    workers = [_worker(protocol, storage, out, index) for index in (0, 1)]
    for worker in workers:
        assert worker.wait(timeout=240) == 0, _log(out, 0) + _log(out, 1)
    study = _study(protocol, storage)
    finished = [t for t in study.trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert len(finished) == 4
    # Surplus trials (a worker that lost the race for the last slot) are the only others.
    assert all(t.user_attrs.get("surplus") for t in study.trials if t not in finished)
    params = [tuple(sorted(t.params.items())) for t in finished]
    assert len(set(params)) == 4  # no configuration ran twice
    assert study.trials[0].user_attrs["reference"]  # trial 0: the reference parameters
    assert study.trials[0].params == reference_params("ddpg-her")
    assert sum(bool(t.user_attrs.get("reference")) for t in study.trials) == 1  # enqueued once
    directories = [t.user_attrs["directory"] for t in finished]
    assert len(set(directories)) == 4
    for trial in finished:
        curve = read_curve(out / "ddpg-her-Reach" / trial.user_attrs["directory"]
                                / "seed10000")
        assert [r.env_steps for r in curve] == [0, 100, 200, 300]
        assert trial.value == pytest.approx(run_auc(
            [r.env_steps for r in curve], [r.success_rate for r in curve], 300))


def test_a_killed_worker_trial_is_failed_and_retried_and_nothing_finished_is_lost(
        tmp_path: Path, storage: str) -> None:
    from optuna.trial import TrialState

    protocol = _protocol(tmp_path, trials=2)
    out = tmp_path / "out"
    beat = ("--heartbeat-interval", "1", "--heartbeat-grace", "3")
    first = _worker(protocol, storage, out, 0, *beat)
    victim_run = out / "ddpg-her-Reach" / "trial-0001" / "seed10000"
    deadline = time.monotonic() + 180
    while not read_curve(victim_run):  # trial 1 has begun training: kill mid-trial
        assert first.poll() is None and time.monotonic() < deadline, _log(out, 0)
        time.sleep(0.2)
    first.send_signal(signal.SIGKILL)
    first.wait()
    study = _study(protocol, storage)
    done_before = {t.number: (t.value, t.params) for t in study.trials
                   if t.state == TrialState.COMPLETE}
    assert list(done_before) == [0]
    assert study.trials[1].state == TrialState.RUNNING  # left behind by the dead worker
    # As if it had run on another machine (its process id tells nothing here): only its
    # missing heartbeat can tell that it died.
    study._storage.set_trial_user_attr(study.trials[1]._trial_id, "worker",
                                       {"host": "another-machine", "pid": 1})
    time.sleep(4)  # past the heartbeat grace
    second = _worker(protocol, storage, out, 1, *beat)
    assert second.wait(timeout=240) == 0, _log(out, 1)

    trials = _study(protocol, storage).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL,
                                         TrialState.COMPLETE]
    assert (trials[0].value, trials[0].params) == done_before[0]  # kept as it was
    retry = trials[2]
    assert retry.system_attrs["failed_trial"] == 1 and retry.params == trials[1].params
    # The retry continued the killed trial's runs in its directory.
    assert retry.user_attrs["directory"] == "trial-0001"
    assert not (out / "ddpg-her-Reach" / "trial-0002").exists()
    for seed in (10000, 10001):
        curve = read_curve(out / "ddpg-her-Reach" / "trial-0001" / f"seed{seed}")
        assert sorted({r.env_steps for r in curve}) == [0, 100, 200, 300]
    assert "nothing left to run" in _log(out, 1)


def test_max_hours_starts_only_trials_whose_price_fits(tmp_path: Path, monkeypatch) -> None:
    from optuna.trial import TrialState

    monkeypatch.setenv("MUJOCO_GL", "disable")
    monkeypatch.setenv("RAILBENCH_ALLOW_DIRTY", "1")
    protocol = tune_protocol.load_protocol(_protocol(tmp_path, trials=2, seeds=(10000,)))
    storage = f"sqlite:///{tmp_path / 'tuning.db'}"
    out = tmp_path / "out"
    lines: list[str] = []

    def work(deadline: float) -> None:
        lines.clear()
        tune_protocol.work(protocol, storage=storage, out_dir=out, log=lines.append,
                           deadline=deadline)

    def finished() -> list:
        return _study(protocol.path, storage).get_trials(
            states=(TrialState.COMPLETE, TrialState.PRUNED))

    work(time.time() - 1)  # out of time: nothing starts, even unpriced
    assert finished() == [] and any("no trial started: unpriced, 0.00 h left" in line
                                    for line in lines)
    work(time.time() + 3600)  # unpriced at first, then priced at the first trial's time
    assert len(finished()) == 2 and not any("no trial started" in line for line in lines)
    study = _study(protocol.path, storage)
    price = tune_protocol.trial_price_s(study)
    walls = [(t.datetime_complete - t.datetime_start).total_seconds() for t in finished()]
    assert price == pytest.approx(sum(walls) / 2)
    # A study holding its trials starts nothing and says nothing of time.
    work(time.time() + price / 2)
    assert len(study.trials) == 2 and not any("no trial started" in line for line in lines)


def test_a_trial_priced_over_the_time_left_is_not_started(tmp_path: Path,
                                                          monkeypatch) -> None:
    from optuna.trial import TrialState

    monkeypatch.setenv("MUJOCO_GL", "disable")
    monkeypatch.setenv("RAILBENCH_ALLOW_DIRTY", "1")
    small = tune_protocol.load_protocol(_protocol(tmp_path, trials=1, seeds=(10000,)))
    storage = f"sqlite:///{tmp_path / 'tuning.db'}"
    tune_protocol.work(small, storage=storage, out_dir=tmp_path / "out", log=lambda _: None)
    # The same study with one trial more (the count is not part of the study's identity).
    larger = tune_protocol.load_protocol(_protocol(tmp_path, trials=2, seeds=(10000,)))
    price = tune_protocol.trial_price_s(_study(larger.path, storage))
    assert price is not None and price > 0
    lines: list[str] = []
    tune_protocol.work(larger, storage=storage, out_dir=tmp_path / "out", log=lines.append,
                       deadline=time.time() + price / 2)
    assert [t.state for t in _study(larger.path, storage).trials] == [TrialState.COMPLETE]
    assert any(f"no trial started: priced {price / 3600:.2f} h" in line for line in lines)


# ----- objective and report ------------------------------------------------------------------
def test_run_auc_is_the_metric_and_grows_to_it_as_the_run_trains() -> None:
    steps, success = [0, 100, 200, 300], [0.0, 0.5, 1.0, 1.0]
    # Trapezoids over [0, 300] / 300: (25 + 75 + 100) / 300.
    assert run_auc(steps, success, 300) == pytest.approx(200 / 300)
    # So far (through 100 env steps): only the first trapezoid, still over the budget.
    assert run_auc(steps[:2], success[:2], 300, upto=100) == pytest.approx(25 / 300)
    assert run_auc(steps[:1], success[:1], 300, upto=0) == 0.0
    assert run_auc([0], [0.42], 0) == 0.42  # offline: its one evaluation's success
    assert evaluations_per_run(300, 100) == 4 and evaluations_per_run(250, 100) == 4
    assert evaluations_per_run(0, 5000) == 1


def test_the_report_writes_tuned_files_table_and_figures_from_the_storage(
        tmp_path: Path) -> None:
    import tomllib

    import optuna

    from benchmark.tune import report as tune_report

    path = _protocol(tmp_path, trials=2, seeds=(10000,))
    path.write_text(path.read_text() + 'transfer_to = ["Push"]\n')
    protocol = tune_protocol.load_protocol(path)
    storage = str(tmp_path / "journal.log")  # a journal file works as the RDB does
    runs_dir = tmp_path / "runs"
    tune_protocol.work(protocol, storage=storage, out_dir=runs_dir, log=lambda text: None)
    written = tune_report.report(protocol, storage=storage, runs_dir=runs_dir,
                                 out_dir=tmp_path / "out", tuned_root=tmp_path / "tuned",
                                 command=["pytest"])
    study = optuna.load_study(study_name="ddpg-her-Reach", storage=open_storage(storage))
    reference, other = study.trials
    assert reference.params == reference_params("ddpg-her")
    for trial in study.trials:  # the pruner saw the objective so far, ending at the value
        curve = read_curve(runs_dir / "ddpg-her-Reach" / trial.user_attrs["directory"]
                                / "seed10000")
        steps, success = [r.env_steps for r in curve], [r.success_rate for r in curve]
        assert trial.intermediate_values == pytest.approx(
            {k: run_auc(steps[:k + 1], success[:k + 1], 300, upto=steps[k])
             for k in range(4)})
        assert trial.intermediate_values[3] == pytest.approx(trial.value)
    document = tomllib.loads((tmp_path / "tuned" / "Reach" / "ddpg-her.toml").read_text())
    assert document["tuning"]["protocol"]["sha256_12"] == protocol.digest
    assert document["tuning"]["protocol"]["trials"] == 2
    assert document["tuning"]["reference_value"] == reference.value
    assert document["tuning"]["best_value"] == max(reference.value, other.value)
    moved = load_tuned_params("Push", "ddpg-her", root=tmp_path / "tuned")
    assert moved == document["params"]
    table = (tmp_path / "out" / "tuning.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| ddpg-her |"))
    cells = [cell.strip() for cell in row.split("|")[1:-1]]
    assert cells[1] == "300" and cells[2] == "2/0/0"
    attempts = sum(t.user_attrs[ATTEMPT_WALL_ATTR] for t in study.trials) / 3600
    hours = sum(tune_report.run_core_hours(runs_dir / "ddpg-her-Reach" / f"trial-000{k}")
                for k in (0, 1))
    assert attempts > hours > 0  # an attempt's wall holds its runs' and their setup
    assert tune_report.trials_core_hours(study.trials, runs_dir / "ddpg-her-Reach") == \
        (pytest.approx(attempts), False)
    assert cells[3] == f"{attempts:.2f}"
    assert cells[4] == f"{reference.value:.3f}"
    commit = json.loads((runs_dir / "ddpg-her-Reach" / "trial-0000" / "seed10000"
                         / "run.json").read_text())["provenance"]["git"]
    shown = commit["commit"][:12] + ("+dirty" if commit["dirty"] else "")
    assert f"Trial runs' code (commit of every run segment): `{shown}`." in table
    assert (tmp_path / "out" / "history.png").read_bytes()[:4] == b"\x89PNG"
    assert "| ddpg-her | `polyak` | [0.9, 0.99] | linear | 0.95 |" in \
        (tmp_path / "out" / "search-spaces.md").read_text()
    assert tmp_path / "tuned" / "Push" / "ddpg-her.toml" in written
    tuned = {path: path.read_bytes() for path in (tmp_path / "tuned").rglob("*.*")}
    again = tune_report.report(protocol, storage=storage, runs_dir=runs_dir,
                               out_dir=tmp_path / "out", tuned_root=tmp_path / "tuned",
                               command=["pytest", "again"])
    assert tmp_path / "tuned" / "Reach" / "ddpg-her.toml" not in again  # not said written
    # an unchanged study's tuned files are left as they were, not rewritten with new provenance
    assert {path: path.read_bytes() for path in (tmp_path / "tuned").rglob("*.*")} == tuned


def test_the_report_records_the_tree_as_it_was_before_its_first_write(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Every tuned file of one report records one provenance, collected before any file is
    # written (else the second method's file calls the first's rewrite a dirty tree). The
    # same method twice stands in for two: two tuned files written by one report.
    import dataclasses

    from benchmark.common import provenance
    from benchmark.tune import report as tune_report

    path = _protocol(tmp_path, trials=1, seeds=(10000,))
    protocol = tune_protocol.load_protocol(path)
    storage = str(tmp_path / "journal.log")
    tune_protocol.work(protocol, storage=storage, out_dir=tmp_path / "runs",
                       log=lambda text: None)
    calls: list[list[str]] = []

    def collect(command=None) -> dict:
        calls.append(sorted(p.name for p in (tmp_path / "tuned").rglob("*.toml")))
        return {"command": "fake", "call": len(calls)}

    monkeypatch.setattr(provenance, "collect", collect)
    tune_report.report(dataclasses.replace(protocol, methods=(*protocol.methods,) * 2),
                       storage=storage, runs_dir=tmp_path / "runs", out_dir=tmp_path / "out",
                       tuned_root=tmp_path / "tuned")
    assert calls == [[]]  # once, before the first tuned file
    document = (tmp_path / "tuned" / "Reach" / "ddpg-her.toml").read_text()
    assert 'command = "fake"\ncall = 1\n' in document


def test_the_report_writes_no_tuned_file_before_the_trial_count(tmp_path: Path) -> None:
    from benchmark.tune import report as tune_report

    path = _protocol(tmp_path, trials=1, seeds=(10000,))
    storage = str(tmp_path / "journal.log")
    runs_dir = tmp_path / "runs"
    tune_protocol.work(tune_protocol.load_protocol(path), storage=storage, out_dir=runs_dir,
                       log=lambda text: None)
    path.write_text(path.read_text().replace("trials = 1", "trials = 2"))  # one more due
    written = tune_report.report(tune_protocol.load_protocol(path), storage=storage,
                                 runs_dir=runs_dir, out_dir=tmp_path / "out",
                                 tuned_root=tmp_path / "tuned")
    assert not (tmp_path / "tuned").exists()
    assert written == [tmp_path / "out" / name
                       for name in ("tuning.md", "history.png", "search-spaces.md")]
    row = next(line for line in (tmp_path / "out" / "tuning.md").read_text().splitlines()
               if line.startswith("| ddpg-her |"))
    cells = [cell.strip() for cell in row.split("|")[1:-1]]
    assert cells[2] == "1/0/0" and cells[5] == "–"
    assert cells[6].startswith("none yet (tuning unfinished: 1 of 2 trials finished; "
                               "best so far ")
    protocol = tune_protocol.load_protocol(path)
    assert "| ddpg-her | 300 | not started | 0.00 | – | – | none yet |" in \
        tune_report.table_markdown(protocol, [], storage).splitlines()
