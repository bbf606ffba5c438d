"""One tuning study (benchmark.tune.study), in process and without training: the storage a
string opens (and its retries), dead workers' trials, the seeded sampler, opening a study
under its protocol with the reference trial, the trial loop (waiting trials first, the
surplus trial, pruned, interrupted and failed trials) and the tuned file written from the
best trial. The objective is a stand-in that scores a trial by its sampled ``polyak``, so
each case takes well under a second; test_tune.py and test_tune_workers.py train real runs.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import sqlite3
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

optuna = pytest.importorskip("optuna")

from optuna.trial import TrialState  # noqa: E402

from benchmark.tune import study as tune_study  # noqa: E402
from benchmark.tune.output import importance_png  # noqa: E402
from benchmark.tune.search import TuneConfig, reference_params, search_space_for  # noqa: E402

SMALL = {"hidden_sizes": [32, 32], "updates_per_cycle": 5}
FLOAT = optuna.distributions.FloatDistribution(0.0, 1.0)


def _config(tmp_path: Path, **changes: Any) -> TuneConfig:
    return TuneConfig(**{"method": "ddpg-her", "task": "Reach", "budget_env_steps": 200,
                         "eval_every_env_steps": 100, "eval_episodes": 2,
                         "seeds": (10_000,), "base_overrides": SMALL,
                         "out_dir": tmp_path / "out", "tuned_root": tmp_path / "tuned",
                         **changes})


def _scored_by_polyak(trial: Any) -> float:
    """The stand-in objective: the method's search space sampled, scored by its polyak."""
    overrides = search_space_for("ddpg-her")(trial)
    trial.set_user_attr("config_overrides", overrides)
    return overrides["polyak"]


def _fake_time(monkeypatch: pytest.MonkeyPatch, on_sleep: Any = None) -> list[float]:
    """The module's clock made a counter that only its sleeps advance; returns the sleeps."""
    clock, sleeps = [0.0], []

    def sleep(seconds: float) -> None:
        sleeps.append(seconds)
        clock[0] += seconds
        if on_sleep is not None:
            on_sleep()

    monkeypatch.setattr(tune_study, "time", SimpleNamespace(monotonic=lambda: clock[0],
                                                            sleep=sleep))
    return sleeps


def _quietly(call: Any, *args: Any) -> Any:
    """``call(*args)``, checked to let none of optuna's "experimental" warnings out (the
    heartbeat and retry features it uses are marked so; the module silences them)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = call(*args)
    assert [str(w.message) for w in caught
            if issubclass(w.category, optuna.exceptions.ExperimentalWarning)] == []
    return result


# ----- storage -------------------------------------------------------------------------------
def test_a_postgresql_url_goes_to_psycopg_and_others_are_kept(monkeypatch) -> None:
    from benchmark.common import extras

    asked: list[str] = []
    monkeypatch.setattr(extras, "require_extra", asked.append)
    assert tune_study.rdb_url("postgresql://u:p@h/db") == "postgresql+psycopg://u:p@h/db"
    assert tune_study.rdb_url("postgresql+psycopg://h/db") == "postgresql+psycopg://h/db"
    assert asked == ["psycopg", "psycopg"]
    assert tune_study.rdb_url("sqlite:///x.db") == "sqlite:///x.db"
    assert tune_study.rdb_url("mysql://h/db") == "mysql://h/db"
    assert asked == ["psycopg", "psycopg"]  # only PostgreSQL needs the driver


def test_a_storage_is_recorded_with_its_password_masked(tmp_path: Path) -> None:
    assert tune_study.describe_storage(tmp_path / "j.log") == str(tmp_path / "j.log")
    assert tune_study.describe_storage("sqlite:///x.db") == "sqlite:///x.db"
    assert tune_study.describe_storage("postgresql://tuner:secret@db.example/optuna") == \
        "postgresql://tuner:***@db.example/optuna"


class _RecordedStorage:
    """Stands in for optuna's RDBStorage: records how it was made, fails as scripted."""

    def __init__(self, failures: list[Exception], made: list[dict[str, Any]]) -> None:
        self.failures, self.made = failures, made

    def __call__(self, url: str, **kwargs: Any) -> str:
        self.made.append({"url": url, **kwargs})
        warnings.warn("heartbeat is experimental", optuna.exceptions.ExperimentalWarning,
                      stacklevel=1)
        warnings.warn("a warning of its own", UserWarning, stacklevel=1)
        if self.failures:
            raise self.failures.pop(0)
        return "storage"


def _race() -> Exception:
    import sqlalchemy.exc

    return sqlalchemy.exc.OperationalError("CREATE TABLE studies", {},
                                           sqlite3.OperationalError("database is locked"))


def test_an_rdb_url_opens_with_heartbeats_and_its_drivers_settings(
        tmp_path: Path, monkeypatch) -> None:
    """Only optuna's "experimental" warning of heartbeats is silenced, not others."""
    from benchmark.common import extras

    monkeypatch.setattr(extras, "require_extra", lambda module: None)  # psycopg not needed
    made: list[dict[str, Any]] = []
    monkeypatch.setattr(optuna.storages, "RDBStorage", _RecordedStorage([], made))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert tune_study.open_storage("sqlite:///x.db", 7, 30) == "storage"
        assert tune_study.open_storage("postgresql://u@h/db") == "storage"
    assert [(w.category, str(w.message)) for w in caught] == [
        (UserWarning, "a warning of its own")] * 2
    sqlite, postgresql = made
    for opened in made:
        callback = opened.pop("heartbeat_stale_trial_callback")
        assert isinstance(callback, optuna.storages.RetryHeartbeatStaleTrialCallback)
        assert callback._max_retry == 1
    assert sqlite == {"url": "sqlite:///x.db", "engine_kwargs": {"connect_args": {"timeout": 60}},
                      "heartbeat_interval": 7, "grace_period": 30}
    assert postgresql == {"url": "postgresql+psycopg://u@h/db",
                          "engine_kwargs": {"pool_pre_ping": True},
                          "heartbeat_interval": 60, "grace_period": 300}


def test_a_path_opens_a_journal_in_a_new_folder(tmp_path: Path) -> None:
    storage = tune_study.open_storage(tmp_path / "new" / "folder" / "journal.log")
    assert isinstance(storage, optuna.storages.JournalStorage)
    optuna.create_study(storage=storage, study_name="s")
    assert (tmp_path / "new" / "folder" / "journal.log").is_file()


def test_the_schema_race_is_retried_with_growing_waits_and_then_raised(monkeypatch) -> None:
    import sqlalchemy.exc

    made: list[dict[str, Any]] = []
    sleeps = _fake_time(monkeypatch)
    monkeypatch.setattr(optuna.storages, "RDBStorage",
                        _RecordedStorage([_race(), _race()], made))
    assert tune_study.open_storage("sqlite:///x.db") == "storage"
    assert (len(made), sleeps) == (3, [0.5, 1.5])
    made.clear(), sleeps.clear()
    monkeypatch.setattr(optuna.storages, "RDBStorage",
                        _RecordedStorage([_race() for _ in range(10)], made))
    with pytest.raises(sqlalchemy.exc.OperationalError, match="database is locked"):
        tune_study.open_storage("sqlite:///x.db")
    assert (len(made), sleeps) == (10, [0.5 + attempt for attempt in range(9)])
    made.clear(), sleeps.clear()
    denied = sqlalchemy.exc.OperationalError(
        "CREATE TABLE studies", {}, sqlite3.OperationalError("unable to open database file"))
    monkeypatch.setattr(optuna.storages, "RDBStorage", _RecordedStorage([denied], made))
    with pytest.raises(sqlalchemy.exc.OperationalError, match="unable to open"):
        tune_study.open_storage("sqlite:///x.db")
    assert (len(made), sleeps) == (1, [])  # not the race: at once


# ----- dead workers --------------------------------------------------------------------------
def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", ""])
    child.wait()
    return child.pid


def test_a_process_is_alive_until_it_ends_and_anothers_counts_as_alive(monkeypatch) -> None:
    assert tune_study._process_alive(os.getpid())
    assert not tune_study._process_alive(_dead_pid())

    def denied(pid: int, signal: int) -> None:
        raise PermissionError(pid)

    monkeypatch.setattr(tune_study.os, "kill", denied)
    assert tune_study._process_alive(1)


def _running(study: Any, worker: dict[str, Any] | None) -> int:
    trial = study.ask()
    trial.suggest_float("x", 0.0, 1.0)
    if worker is not None:
        trial.set_user_attr("worker", worker)
    return trial.number


@pytest.mark.parametrize("kind", ["journal", "rdb-without-heartbeats"])
def test_a_dead_workers_trial_on_this_host_is_failed_and_retried_once(
        tmp_path: Path, kind: str) -> None:
    """Without heartbeats (a journal, an RDB opened without them): a running trial whose
    worker process on this host is gone is failed, with a waiting retry of its parameters;
    a live worker's, another host's, one naming no process and one naming no worker are
    left running. The retry, dead too, is failed but not retried again."""
    storage = (tune_study.open_storage(tmp_path / "j.log") if kind == "journal" else
               optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'tune.db'}"))
    study = optuna.create_study(storage=storage)
    host = platform.node()
    dead = _running(study, {"host": host, "pid": _dead_pid()})
    _running(study, {"host": host, "pid": os.getpid()})
    _running(study, {"host": "another-machine", "pid": _dead_pid()})
    _running(study, {"host": host})
    _running(study, None)
    assert _quietly(tune_study.fail_dead_workers_trials, study) == [dead]
    states = [t.state for t in study.trials]
    assert states == [TrialState.FAIL, *[TrialState.RUNNING] * 4, TrialState.WAITING]
    retry = study.trials[-1]
    assert retry.system_attrs["failed_trial"] == dead
    assert retry.params == study.trials[dead].params
    assert tune_study.fail_dead_workers_trials(study) == []  # failed once
    again = study.ask()  # the retry, taken up by a worker that dies too
    assert again.number == retry.number
    again.set_user_attr("worker", {"host": host, "pid": _dead_pid()})
    assert tune_study.fail_dead_workers_trials(study) == [retry.number]
    assert len(study.trials) == 6  # retried once only


def test_a_trial_another_worker_failed_first_is_not_counted(tmp_path: Path,
                                                            monkeypatch) -> None:
    import optuna.exceptions

    study = optuna.create_study(storage=tune_study.open_storage(tmp_path / "j.log"))
    host = platform.node()
    numbers = [_running(study, {"host": host, "pid": _dead_pid()}) for _ in range(3)]
    storage = study._storage
    real = storage.set_trial_state_values
    trial_ids = [study.trials[n]._trial_id for n in numbers]

    def set_state(trial_id: int, state: Any, values: Any = None) -> bool:
        if trial_id == trial_ids[0]:
            raise optuna.exceptions.UpdateFinishedTrialError("failed by another worker")
        if trial_id == trial_ids[1]:
            return False
        return real(trial_id, state=state, values=values)

    monkeypatch.setattr(storage, "set_trial_state_values", set_state)
    assert tune_study.fail_dead_workers_trials(study) == [numbers[2]]
    assert [t.system_attrs.get("failed_trial") for t in study.trials[3:]] == [numbers[2]]


def test_a_trial_without_heartbeat_past_the_grace_is_failed_on_an_rdb(tmp_path: Path) -> None:
    """A worker on another machine may share this host's name and a live process id: only
    its heartbeat, here made an hour old, tells that it died."""
    database = tmp_path / "tune.db"
    storage = tune_study.open_storage(f"sqlite:///{database}", 1, 2)
    study = optuna.create_study(storage=storage)
    earlier = study.ask()
    study.tell(earlier, state=TrialState.FAIL)  # failed before: not this call's
    number = _running(study, {"host": platform.node(), "pid": os.getpid()})  # alive here
    storage.record_heartbeat(study.trials[number]._trial_id)
    assert tune_study.fail_dead_workers_trials(study) == []
    with sqlite3.connect(database) as connection:
        connection.execute("UPDATE trial_heartbeats SET heartbeat = "
                           "datetime(heartbeat, '-1 hour')")
    assert _quietly(tune_study.fail_dead_workers_trials, study) == [number]
    assert [t.state for t in study.trials] == [TrialState.FAIL] * 2 + [TrialState.WAITING]


# ----- sampler, counts, opening --------------------------------------------------------------
def test_the_sampler_is_seeded_by_the_seed_and_the_trials_so_far(tmp_path: Path) -> None:
    config = _config(tmp_path, sampler_seed=5, sampler_startup_trials=3,
                     sampler_multivariate=True, sampler_constant_liar=True)
    sampler = tune_study._sampler(config, 4)
    assert (sampler._n_startup_trials, sampler._multivariate, sampler._constant_liar) == \
        (3, True, True)
    seed = int(np.random.SeedSequence([5, 4]).generate_state(1)[0])
    assert sampler._rng.rng.random() == np.random.RandomState(seed).random()
    plain = tune_study._sampler(_config(tmp_path), 0)
    assert (plain._n_startup_trials, plain._multivariate, plain._constant_liar) == \
        (10, False, False)


def test_trials_are_counted_by_state(tmp_path: Path) -> None:
    study = optuna.create_study()
    for state in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.PRUNED, TrialState.FAIL):
        study.add_trial(optuna.trial.create_trial(
            state=state, value=0.5 if state == TrialState.COMPLETE else None,
            params={"x": 0.5}, distributions={"x": FLOAT}))
    assert tune_study.count_trials(study, TrialState.PRUNED) == 2
    assert tune_study.count_trials(study, TrialState.COMPLETE, TrialState.FAIL) == 2
    assert tune_study._finished(study) == 3


def test_a_study_is_opened_under_its_protocol_and_refused_under_another(
        tmp_path: Path) -> None:
    config = _config(tmp_path, pruner_startup_trials=4, pruner_warmup_evaluations=1)
    study = tune_study.open_study(config)
    assert study.study_name == "ddpg-her-Reach" and study.direction.name == "MAXIMIZE"
    assert study.user_attrs == {"protocol": config.protocol()}
    assert isinstance(study.pruner, optuna.pruners.MedianPruner)
    assert (study.pruner._n_startup_trials, study.pruner._n_warmup_steps) == (4, 1)
    assert study.trials == []  # no reference asked for
    threshold = optuna.pruners.ThresholdPruner(lower=0.1)
    assert tune_study.open_study(config, threshold).pruner is threshold
    changed = dataclasses.replace(config, budget_env_steps=300, eval_episodes=3)
    with pytest.raises(tune_study.StudyMismatchError) as error:
        tune_study.open_study(changed)
    assert str(error.value) == (
        f"study 'ddpg-her-Reach' in {config.resolved_storage} was run under another "
        "protocol (budget_env_steps=200, eval_episodes=2); use another study name or "
        "storage")


def test_a_study_made_elsewhere_gets_the_protocol_recorded(tmp_path: Path) -> None:
    config = _config(tmp_path)
    optuna.create_study(study_name=config.resolved_study_name,
                        storage=tune_study.open_storage(config.resolved_storage))
    study = tune_study.open_study(config)
    assert study.user_attrs["protocol"] == config.protocol()


def test_a_worker_loading_a_study_waits_two_minutes_for_its_reference(
        tmp_path: Path, monkeypatch) -> None:
    config = _config(tmp_path, enqueue_reference=True)
    optuna.create_study(study_name=config.resolved_study_name,
                        storage=tune_study.open_storage(config.resolved_storage))
    sleeps = _fake_time(monkeypatch)
    study = tune_study.open_study(config)
    assert sleeps == [0.5] * 240  # 120 s, then it enqueues the reference itself
    assert [t.user_attrs for t in study.trials] == [{"reference": True}]


def test_the_reference_is_not_enqueued_beside_the_same_parameters(tmp_path: Path) -> None:
    config = _config(tmp_path)
    study = optuna.create_study()
    study.enqueue_trial(reference_params("ddpg-her"))  # by hand, without the mark
    tune_study._enqueue_reference(study, config, created=True)
    assert len(study.trials) == 1 and study.user_attrs["reference_enqueued"] is True


def test_a_new_study_gets_the_reference_as_its_first_trial_once(tmp_path: Path,
                                                              monkeypatch) -> None:
    sleeps = _fake_time(monkeypatch)
    config = _config(tmp_path, enqueue_reference=True)
    study = tune_study.open_study(config)
    (trial,) = study.trials
    assert trial.state == TrialState.WAITING and trial.user_attrs == {"reference": True}
    assert trial.system_attrs["fixed_params"] == reference_params("ddpg-her")
    assert study.user_attrs["reference_enqueued"] is True
    again = tune_study.open_study(config)  # loaded: already enqueued, no wait
    assert len(again.trials) == 1 and sleeps == []


def test_a_loading_worker_waits_for_the_creator_then_enqueues_itself(tmp_path: Path,
                                                                   monkeypatch) -> None:
    config = _config(tmp_path)
    study = optuna.create_study()
    sleeps = _fake_time(monkeypatch)
    tune_study._enqueue_reference(study, config, created=False, wait_s=1.2)
    assert sleeps == [0.5, 0.5, 0.5]  # until the deadline, then it enqueues itself
    assert [t.user_attrs for t in study.trials] == [{"reference": True}]
    assert study.user_attrs["reference_enqueued"] is True


def test_a_loading_worker_stops_waiting_once_the_creator_has_enqueued(
        tmp_path: Path, monkeypatch) -> None:
    config = _config(tmp_path)
    study = optuna.create_study()
    sleeps = _fake_time(monkeypatch, on_sleep=lambda: study.set_user_attr(
        "reference_enqueued", True))
    tune_study._enqueue_reference(study, config, created=False, wait_s=60.0)
    assert sleeps == [0.5] and study.trials == []
    # A creator that died between enqueueing and saying so: its reference trial counts.
    sleeps.clear()
    orphan = optuna.create_study()
    orphan.enqueue_trial({"x": 0.5}, user_attrs={"reference": True})
    _fake_time(monkeypatch)
    tune_study._enqueue_reference(orphan, config, created=False, wait_s=1.0)
    assert len(orphan.trials) == 1 and "reference_enqueued" not in orphan.user_attrs


# ----- the trial loop ------------------------------------------------------------------------
def _journal_study(config: TuneConfig) -> Any:
    return tune_study.open_study(config)


def test_trials_run_until_the_study_holds_its_count(tmp_path: Path) -> None:
    config = _config(tmp_path, trials=2)
    study = _journal_study(config)
    study.enqueue_trial({"actor_lr": 1e-3, "critic_lr": 1e-3, "batch_size": 256,
                         "polyak": 0.95, "noise_std": 0.2, "random_action_probability": 0.3})
    first = tune_study.run_one_trial(study, config, _scored_by_polyak)
    assert first.number == 0 and first.state == TrialState.COMPLETE and first.value == 0.95
    second = tune_study.run_one_trial(study, config, _scored_by_polyak)
    assert second.number == 1 and second.value == second.params["polyak"]
    assert tune_study.run_one_trial(study, config, _scored_by_polyak) is None
    assert len(study.trials) == 2


def test_a_resumed_study_samples_as_an_unbroken_one(tmp_path: Path) -> None:
    config = _config(tmp_path / "a", trials=2)
    unbroken = _journal_study(config)
    while tune_study.run_one_trial(unbroken, config, _scored_by_polyak) is not None:
        pass
    resumed_config = _config(tmp_path / "b", trials=2)
    tune_study.run_one_trial(_journal_study(resumed_config), resumed_config, _scored_by_polyak)
    resumed = _journal_study(resumed_config)  # another process: a new sampler
    tune_study.run_one_trial(resumed, resumed_config, _scored_by_polyak)
    assert [t.params for t in resumed.trials] == [t.params for t in unbroken.trials]
    assert unbroken.trials[0].params != unbroken.trials[1].params


def test_running_trials_count_toward_the_trials_due(tmp_path: Path) -> None:
    config = _config(tmp_path, trials=1)
    study = _journal_study(config)
    _running(study, {"host": platform.node(), "pid": os.getpid()})  # another live worker's
    assert tune_study.run_one_trial(study, config, _scored_by_polyak) is None
    assert [t.state for t in study.trials] == [TrialState.RUNNING]


def test_a_trial_that_lost_the_last_slot_is_given_back_unrun(tmp_path: Path,
                                                            monkeypatch) -> None:
    """Another worker took the last slot between the count and the ask: the trial is failed
    as surplus, unrun; a waiting one (here the enqueued reference) gets a waiting copy."""
    config = _config(tmp_path, trials=1)
    study = _journal_study(config)
    tune_study.run_one_trial(study, config, _scored_by_polyak)
    monkeypatch.setattr(tune_study, "count_trials", lambda study, *states: 0)  # the race
    ran: list[int] = []
    assert tune_study.run_one_trial(study, config, lambda t: ran.append(t.number)) is None
    assert ran == [] and study.trials[1].state == TrialState.FAIL
    assert study.trials[1].user_attrs == {"surplus": True}
    assert len(study.trials) == 2  # a sampled trial: no copy
    study.enqueue_trial({"polyak": 0.9}, user_attrs={"reference": True})
    assert tune_study.run_one_trial(study, config, lambda t: ran.append(t.number)) is None
    assert ran == [] and [t.state for t in study.trials[2:]] == [TrialState.FAIL,
                                                                 TrialState.WAITING]
    assert study.trials[2].user_attrs == {"reference": True, "surplus": True}
    copy = study.trials[3]
    assert copy.user_attrs == {"reference": True}
    assert copy.system_attrs["fixed_params"] == {"polyak": 0.9}


def test_a_surplus_retry_is_requeued_too(tmp_path: Path, monkeypatch) -> None:
    config = _config(tmp_path, trials=1)
    study = _journal_study(config)
    tune_study.run_one_trial(study, config, _scored_by_polyak)
    study.add_trial(optuna.trial.create_trial(
        state=TrialState.WAITING, params={"x": 0.25}, distributions={"x": FLOAT},
        system_attrs={"failed_trial": 0}))
    monkeypatch.setattr(tune_study, "count_trials", lambda study, *states: 0)
    assert tune_study.run_one_trial(study, config, _scored_by_polyak) is None
    assert [t.state for t in study.trials] == [TrialState.COMPLETE, TrialState.FAIL,
                                               TrialState.WAITING]
    assert study.trials[2].system_attrs["failed_trial"] == 0
    assert study.trials[2].params == {"x": 0.25}


def test_a_trial_on_a_heartbeat_storage_runs_without_optunas_warning(tmp_path: Path) -> None:
    config = _config(tmp_path, trials=1, storage=f"sqlite:///{tmp_path / 'tune.db'}",
                     heartbeat_interval_s=30, heartbeat_grace_s=60)
    study = _journal_study(config)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trial = tune_study.run_one_trial(study, config, _scored_by_polyak)
    assert trial.state == TrialState.COMPLETE
    assert [str(w.message) for w in caught if "eartbeat" in str(w.message)] == []


def test_a_pruned_trial_is_told_pruned(tmp_path: Path) -> None:
    config = _config(tmp_path, trials=1)
    study = _journal_study(config)

    def prune(trial: Any) -> float:
        raise optuna.TrialPruned()

    pruned = tune_study.run_one_trial(study, config, prune)
    assert pruned.state == TrialState.PRUNED and study.trials[0].state == TrialState.PRUNED


def test_an_interrupted_trial_is_failed_and_retried_and_an_error_is_failed(
        tmp_path: Path) -> None:
    config = _config(tmp_path, trials=3)
    study = _journal_study(config)

    def interrupt(trial: Any) -> float:
        trial.suggest_float("x", 0.0, 1.0)
        raise KeyboardInterrupt

    def error(trial: Any) -> float:
        raise RuntimeError("the run failed")

    with pytest.raises(KeyboardInterrupt):
        _quietly(tune_study.run_one_trial, study, config, interrupt)
    assert [t.state for t in study.trials] == [TrialState.FAIL, TrialState.WAITING]
    assert study.trials[1].system_attrs["failed_trial"] == 0
    assert study.trials[1].params == study.trials[0].params
    with pytest.raises(KeyboardInterrupt):  # the retry interrupted too: not retried again
        tune_study.run_one_trial(study, config, interrupt)
    assert [t.state for t in study.trials] == [TrialState.FAIL, TrialState.FAIL]
    with pytest.raises(RuntimeError, match="the run failed"):
        tune_study.run_one_trial(study, config, error)
    assert [t.state for t in study.trials] == [TrialState.FAIL] * 3


class _Bar:
    """Stands in for tqdm: what it was made with, what it showed, whether it was closed."""

    def __init__(self, kwargs: dict[str, Any]) -> None:
        self.kwargs, self.n, self.shown, self.closed = kwargs, kwargs["initial"], [], False

    def refresh(self) -> None:
        self.shown.append(self.n)

    def close(self) -> None:
        self.closed = True


def test_tune_runs_the_trials_due_and_writes_the_best(tmp_path: Path, monkeypatch) -> None:
    made: list[Any] = []

    def make_objective(config, space, bar, command):
        made.append((config, space, command))
        return _scored_by_polyak

    bars: list[_Bar] = []
    monkeypatch.setattr(tune_study, "make_objective", make_objective)
    monkeypatch.setattr(tune_study, "tqdm", lambda **kwargs: bars.append(_Bar(kwargs))
                        or bars[-1])
    config = _config(tmp_path, trials=2)
    assert tune_study.tune(config, progress=False, command=["x"], write=False) is None
    assert made == [(config, search_space_for("ddpg-her"), ["x"])]
    (bar,) = bars
    assert bar.kwargs == {"total": 2, "initial": 0, "disable": True, "unit": "trial",
                          "desc": "tune ddpg-her-Reach"}
    assert (bar.shown, bar.closed) == ([1, 2, 2], True)
    study = _journal_study(config)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2
    more = dataclasses.replace(config, trials=3)
    result = tune_study.tune(more, progress=False, command=["pytest"])
    assert len(_journal_study(config).trials) == 3
    best = _journal_study(config).best_trial
    assert (result.trials_complete, result.best_trial, result.best_value) == \
        (3, best.number, best.value)
    assert result.best_params == best.user_attrs["config_overrides"]
    document = tomllib.loads(result.tuned_file.read_text())
    assert document["tuning"]["provenance"]["command"] == "pytest"
    assert bars[-1].kwargs["initial"] == 2 and bars[-1].shown == [3, 3]
    assert tune_study.tune(more, progress=True).rewritten is False  # nothing new
    assert bars[-1].kwargs == {"total": 3, "initial": 3, "disable": False, "unit": "trial",
                               "desc": "tune ddpg-her-Reach"}
    assert bars[-1].shown == [3]


# ----- the tuned file ------------------------------------------------------------------------
def _finished_study(config: TuneConfig, values: list[tuple[TrialState, float | None, dict]],
                    ) -> Any:
    study = _journal_study(config)
    for number, (state, value, user_attrs) in enumerate(values):
        polyak = 0.9 + number / 100
        study.add_trial(optuna.trial.create_trial(
            state=state, value=value, params={"polyak": polyak, "noise_std": 0.1 * number},
            distributions={"polyak": optuna.distributions.FloatDistribution(0.9, 0.99),
                           "noise_std": optuna.distributions.FloatDistribution(0.0, 0.5)},
            user_attrs={"config_overrides": {"polyak": polyak}, **user_attrs}))
    return study


def test_the_tuned_file_records_the_best_trial_and_how_it_was_found(tmp_path: Path) -> None:
    config = _config(tmp_path, trials=6, sampler_seed=5, sampler_startup_trials=3,
                     sampler_multivariate=True, pruner_startup_trials=4,
                     pruner_warmup_evaluations=1, study_name="s1",
                     storage=str(tmp_path / "j.log"))
    study = _finished_study(config, [
        (TrialState.COMPLETE, 0.25, {"reference": True}),
        (TrialState.COMPLETE, 0.75, {}),
        (TrialState.COMPLETE, 0.5, {"diverged": "seed10000: non-finite"}),
        (TrialState.PRUNED, None, {}),
        (TrialState.FAIL, None, {}),
        (TrialState.FAIL, None, {"surplus": True})])
    result = tune_study.write_tuned(study, config, protocol_record={"sha256_12": "abc"},
                                    provenance_facts={"command": "fake"})
    path = tmp_path / "tuned" / "Reach" / "ddpg-her.toml"
    plot = tmp_path / "tuned" / "Reach" / "ddpg-her-importance.png"
    text = path.read_text()
    assert text.startswith(
        "# Tuned hyper-parameters of ddpg-her on Reach, written by benchmark.tune.\n"
        "# [params]: config overrides of the best trial (what studies pass as "
        "config_overrides); [tuning]: how they were found.\n")
    document = tomllib.loads(text)
    importances = document["tuning"].pop("importance")
    note = document["tuning"].pop("importance_note", None)
    assert document == {"schema_version": 1, "params": {"polyak": 0.91}, "tuning": {
        "method": "ddpg-her", "task": "Reach", "demo_levels": [], "study_name": "s1",
        "storage": str(tmp_path / "j.log"), "objective": config.objective_description(),
        "best_value": 0.75, "best_trial": 1, "reference_value": 0.25,
        "reference_state": "complete", "trials_target": 6, "trials_complete": 3,
        "trials_pruned": 1, "trials_failed": 1, "trials_diverged": 1,
        "budget_env_steps": 200, "eval_every_env_steps": 100, "eval_episodes": 2,
        "seeds": [10000], "demo_episodes": 100, "demo_seed": 0,
        "sampler": "TPESampler (seed 5 + worker, per-trial reseeding, 3 startup trials, "
                   "multivariate true, constant_liar false)",
        "pruner": "MedianPruner (4 startup trials, 1 warm-up evaluations)",
        "importance_plot": "ddpg-her-importance.png",
        "optuna_params": {"polyak": 0.91, "noise_std": 0.1},
        "base_overrides": SMALL, "protocol": {"sha256_12": "abc"},
        "provenance": {"command": "fake"}}}
    assert importances == result.importances and set(importances) == {"polyak", "noise_std"}
    assert note is None
    assert plot.read_bytes() == importance_png(importances, None,
                                               "ddpg-her on Reach: 3 complete, 1 pruned trials")
    assert result == tune_study.TuneResult(
        study_name="s1", storage=str(tmp_path / "j.log"), best_value=0.75,
        best_params={"polyak": 0.91}, best_trial=1, trials_complete=3, trials_pruned=1,
        trials_diverged=1, tuned_file=path, importance_plot=plot, importances=importances,
        rewritten=True)
    # Written again with another provenance: the same file, left as it was.
    again = tune_study.write_tuned(study, config, protocol_record={"sha256_12": "abc"},
                                   provenance_facts={"command": "other"})
    assert again.rewritten is False and path.read_text() == text
    plot.unlink()  # a missing plot is written again, with the file
    assert tune_study.write_tuned(study, config, provenance_facts={"command": "x"}).rewritten
    assert plot.is_file() and "protocol" not in tomllib.loads(path.read_text())["tuning"]


def test_a_tuned_file_of_levels_names_them_and_a_pruned_reference_has_no_value(
        tmp_path: Path) -> None:
    config = _config(tmp_path, method="rail", task="Push", demo_levels=("expert",),
                     trials=2, base_overrides={})
    study = _finished_study(config, [(TrialState.PRUNED, None, {"reference": True}),
                                     (TrialState.COMPLETE, 0.5, {})])
    result = tune_study.write_tuned(study, config, provenance_facts={"command": "fake"})
    assert result.tuned_file == tmp_path / "tuned" / "Push" / "rail-expert.toml"
    text = result.tuned_file.read_text()
    assert text.startswith("# Tuned hyper-parameters of rail on Push (expert demos), "
                           "written by benchmark.tune.\n")
    tuning = tomllib.loads(text)["tuning"]
    assert (tuning["reference_state"], "reference_value" in tuning) == ("pruned", False)
    assert tuning["importance_note"] == ("importances need at least 2 complete trials; the "
                                         "study has 1")
    assert tuning["study_name"] == "rail-Push-expert" and tuning["demo_levels"] == ["expert"]


def test_without_a_complete_trial_nothing_is_written(tmp_path: Path) -> None:
    config = _config(tmp_path, trials=1)
    study = _finished_study(config, [(TrialState.PRUNED, None,
                                            {"reference": True, "diverged": "x"})])
    result = tune_study.write_tuned(study, config)
    assert result == tune_study.TuneResult(
        study_name="ddpg-her-Reach", storage=config.resolved_storage, best_value=None,
        best_params=None, best_trial=None, trials_complete=0, trials_pruned=1,
        trials_diverged=0, tuned_file=None, importance_plot=None, importances={})
    assert not (tmp_path / "tuned").exists()
    assert tune_study.reference_trial(study) is not None  # pruned counts as finished
    assert tune_study.reference_trial(_journal_study(_config(tmp_path / "e"))) is None
