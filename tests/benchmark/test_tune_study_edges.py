"""Edges of one tuning study (benchmark.tune.study) that test_tune_study.py leaves open:
a URL holding ``://`` twice, an error that carries no driver error, probing a live
process without disturbing it, which warnings each step silences (only optuna's
"experimental" ones), what :func:`tune` hands the objective and which reference trial
counts. In process, with the stand-in objective of test_tune_study.py."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path
from typing import Any

import pytest

optuna = pytest.importorskip("optuna")

from optuna.trial import TrialState  # noqa: E402

from benchmark.tune import study as tune_study  # noqa: E402
from tests.benchmark.test_tune_study import _Bar, _config, _scored_by_polyak  # noqa: E402


def _escaping(call: Any, *args: Any, **kwargs: Any) -> list[tuple[type, str]]:
    """The warnings that ``call`` lets out, by category and text."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        call(*args, **kwargs)
    return [(w.category, str(w.message)) for w in caught]


def _warn_both() -> None:
    warnings.warn("experimental", optuna.exceptions.ExperimentalWarning, stacklevel=1)
    warnings.warn("its own", UserWarning, stacklevel=1)


def test_only_the_scheme_before_the_first_separator_counts(monkeypatch) -> None:
    from benchmark.common import extras

    monkeypatch.setattr(extras, "require_extra", lambda module: None)
    url = "postgresql://u@h/db?options=a://b"
    assert tune_study.rdb_url(url) == "postgresql+psycopg://u@h/db?options=a://b"


def test_an_error_without_a_driver_error_is_no_race() -> None:
    assert not tune_study.lost_schema_race(ValueError("no orig"))


def test_probing_a_live_process_leaves_it_running() -> None:
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert tune_study._process_alive(child.pid)
        with pytest.raises(subprocess.TimeoutExpired):  # still running a moment later: the
            child.wait(timeout=0.3)  # probe sent nothing that ends it (a delivery takes time)
    finally:
        child.kill()
        child.wait()


def test_the_probe_is_signal_0_which_delivers_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Signal 0 only asks whether the process exists; any other is delivered (SIGHUP ends a
    live worker, unless it ignores SIGHUP, as under nohup, where probing one cannot tell)."""
    sent: list[tuple[int, int]] = []
    monkeypatch.setattr(tune_study.os, "kill", lambda pid, signal: sent.append((pid, signal)))
    assert tune_study._process_alive(4321)
    assert sent == [(4321, 0)]


def test_the_sampler_and_the_reference_silence_only_experimental_warnings(
        tmp_path: Path, monkeypatch) -> None:
    made: list[dict[str, Any]] = []

    def sampler(**kwargs: Any) -> dict[str, Any]:
        made.append(kwargs)
        _warn_both()
        return kwargs

    monkeypatch.setattr(optuna.samplers, "TPESampler", sampler)
    assert _escaping(tune_study._sampler, _config(tmp_path), 0) == [(UserWarning, "its own")]
    assert len(made) == 1
    study = optuna.create_study()
    enqueue = study.enqueue_trial

    def warning_enqueue(*args: Any, **kwargs: Any) -> None:
        _warn_both()
        enqueue(*args, **kwargs)

    monkeypatch.setattr(study, "enqueue_trial", warning_enqueue)
    assert _escaping(tune_study._enqueue_reference, study, _config(tmp_path), True) == [
        (UserWarning, "its own")]
    assert len(study.trials) == 1


def test_tune_hands_its_pruner_and_bar_to_the_study_and_objective(tmp_path: Path,
                                                                 monkeypatch) -> None:
    seen: list[Any] = []
    bars: list[_Bar] = []

    def make_objective(config: Any, space: Any, bar: Any, command: Any) -> Any:
        seen.append(bar)

        def objective(trial: Any) -> float:
            seen.append(trial.study.pruner)
            return _scored_by_polyak(trial)

        return objective

    monkeypatch.setattr(tune_study, "make_objective", make_objective)
    monkeypatch.setattr(tune_study, "tqdm", lambda **kwargs: bars.append(_Bar(kwargs))
                        or bars[-1])
    pruner = optuna.pruners.ThresholdPruner(lower=0.0)
    config = _config(tmp_path, trials=1)
    tune_study.tune(config, pruner=pruner, write=False)
    assert seen == [bars[0], pruner]
    assert bars[0].kwargs["disable"] is False  # progress shown unless asked not to
    tune_study.tune(dataclasses.replace(config, trials=2), write=False)
    assert isinstance(seen[-1], optuna.pruners.MedianPruner)  # the default one


def test_only_a_finished_reference_trial_counts(tmp_path: Path) -> None:
    """The reference enqueued but not run (waiting), or its attempt that failed, is none;
    its retry that finished is."""
    study = optuna.create_study()
    study.enqueue_trial({"x": 0.5}, user_attrs={"reference": True})
    assert tune_study.reference_trial(study) is None
    failed = study.ask({"x": optuna.distributions.FloatDistribution(0, 1)})
    study.tell(failed, state=TrialState.FAIL)
    assert tune_study.reference_trial(study) is None
    study.add_trial(optuna.trial.create_trial(
        state=TrialState.COMPLETE, value=0.25, params={"x": 0.5},
        distributions={"x": optuna.distributions.FloatDistribution(0, 1)},
        user_attrs={"reference": True}))
    assert tune_study.reference_trial(study).number == 1


def test_the_failed_trials_counted_leave_the_surplus_ones_out(tmp_path: Path) -> None:
    """Two attempts that failed and one surplus trial (given back unrun): 2 failed."""
    config = _config(tmp_path, trials=1)
    study = optuna.create_study()
    distributions = {"polyak": optuna.distributions.FloatDistribution(0.9, 0.99)}
    for state, attrs in ((TrialState.COMPLETE, {}), (TrialState.FAIL, {}),
                         (TrialState.FAIL, {}), (TrialState.FAIL, {"surplus": True})):
        study.add_trial(optuna.trial.create_trial(
            state=state, value=0.5 if state == TrialState.COMPLETE else None,
            params={"polyak": 0.95}, distributions=distributions,
            user_attrs={"config_overrides": {"polyak": 0.95}, **attrs}))
    result = tune_study.write_tuned(study, config, provenance_facts={"command": "fake"})
    assert tomllib.loads(result.tuned_file.read_text())["tuning"]["trials_failed"] == 2


def test_asking_for_a_trial_silences_only_the_heartbeat_warning(tmp_path: Path,
                                                               monkeypatch) -> None:
    config = _config(tmp_path, trials=1)
    study = tune_study.open_study(config)
    ask = study.ask

    def warning_ask(*args: Any, **kwargs: Any) -> Any:
        warnings.warn("Heartbeat of storage is supposed to be used with Study.optimize.",
                      UserWarning, stacklevel=1)
        warnings.warn("its own", UserWarning, stacklevel=1)
        return ask(*args, **kwargs)

    monkeypatch.setattr(study, "ask", warning_ask)
    assert _escaping(tune_study.run_one_trial, study, config, _scored_by_polyak) == [
        (UserWarning, "its own")]


def _levels_study(config: Any, values: list[float]) -> Any:
    study = tune_study.open_study(config)
    for value in values:
        study.add_trial(optuna.trial.create_trial(
            state=TrialState.COMPLETE, value=value, params={"polyak": 0.9 + value / 10},
            distributions={"polyak": optuna.distributions.FloatDistribution(0.9, 0.99)},
            user_attrs={"config_overrides": {"polyak": 0.9 + value / 10}}))
    return study


def test_a_tuned_file_of_several_levels_names_them_all(tmp_path: Path) -> None:
    config = _config(tmp_path, method="rail", task="Push", demo_levels=("expert", "poor"),
                     base_overrides={})
    result = tune_study.write_tuned(_levels_study(config, [0.5]), config,
                                    provenance_facts={"command": "fake"})
    assert result.tuned_file == tmp_path / "tuned" / "Push" / "rail.toml"
    assert result.tuned_file.read_text().startswith(
        "# Tuned hyper-parameters of rail on Push (expert, poor demos), written by "
        "benchmark.tune.\n")


def test_the_plot_of_one_level_is_named_by_it_and_shows_the_note(tmp_path: Path) -> None:
    from benchmark.tune.output import importance_png

    config = _config(tmp_path, method="rail", task="Push", demo_levels=("expert",),
                     base_overrides={})
    result = tune_study.write_tuned(_levels_study(config, [0.5]), config,
                                    provenance_facts={"command": "fake"})
    plot = tmp_path / "tuned" / "Push" / "rail-expert-importance.png"
    assert result.importance_plot == plot
    note = "importances need at least 2 complete trials; the study has 1"
    assert plot.read_bytes() == importance_png(
        {}, note, "rail on Push (expert demos): 1 complete, 0 pruned trials")


def test_a_study_that_changed_is_written_again_beside_its_plot(tmp_path: Path) -> None:
    config = _config(tmp_path, trials=3)
    study = _levels_study(config, [0.5])
    first = tune_study.write_tuned(study, config, provenance_facts={"command": "fake"})
    assert first.rewritten and first.importance_plot.exists()
    _levels_study(config, [0.75])  # one more trial, better
    again = tune_study.write_tuned(tune_study.open_study(config), config,
                                   provenance_facts={"command": "fake"})
    assert again.rewritten and again.best_value == 0.75
    assert tomllib.loads(again.tuned_file.read_text())["tuning"]["best_value"] == 0.75


# ----- opening a study, and the trial loop's bookkeeping -------------------------------------
def test_a_study_opens_with_the_configs_heartbeats_and_seeded_sampler(tmp_path: Path) -> None:
    import numpy as np

    config = _config(tmp_path, storage=f"sqlite:///{tmp_path / 'tune.db'}",
                     heartbeat_interval_s=7, heartbeat_grace_s=30, sampler_seed=3)
    seed = int(np.random.SeedSequence([3, 0]).generate_state(1)[0])
    for _ in range(2):  # created, then loaded
        study = tune_study.open_study(config)
        assert study._storage.get_heartbeat_interval() == 7
        assert study._storage._backend.grace_period == 30
        assert study.sampler._rng.rng.random() == np.random.RandomState(seed).random()


def test_a_study_is_loaded_by_its_name_beside_others(tmp_path: Path) -> None:
    config = _config(tmp_path, storage=str(tmp_path / "j.log"))
    optuna.create_study(study_name="another", storage=tune_study.open_storage(config.storage))
    tune_study.open_study(config)
    loaded = tune_study.open_study(config)
    assert loaded.study_name == "ddpg-her-Reach"
    assert loaded.user_attrs["protocol"] == config.protocol()


def test_failed_trials_take_no_slot(tmp_path: Path) -> None:
    config = _config(tmp_path, trials=1)
    study = tune_study.open_study(config)
    failed = study.ask()
    study.tell(failed, state=TrialState.FAIL)
    trial = tune_study.run_one_trial(study, config, _scored_by_polyak)
    assert trial is not None and trial.state == TrialState.COMPLETE


def _optuna_warnings(call: Any, *args: Any) -> list[str]:
    """What optuna logs at WARNING or above, or warns, during ``call(*args)`` (it raises
    through): optuna 5 warns (a UserWarning) where older versions logged."""
    import logging

    records: list[logging.LogRecord] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = records.append  # type: ignore[method-assign]
    logger = logging.getLogger("optuna")
    logger.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            call(*args)
    except (KeyboardInterrupt, RuntimeError):
        pass
    finally:
        logger.removeHandler(handler)
    return [record.getMessage() for record in records] + [str(w.message) for w in caught]


def test_a_trial_given_back_or_failed_is_told_failed_not_left_to_optuna(
        tmp_path: Path, monkeypatch) -> None:
    """Each failed trial is told ``state=FAIL``: told without a value (or ``state=None``)
    optuna would fail it too, but warn that the objective returned nothing ("The value None
    could not be cast to float.")."""
    config = _config(tmp_path, trials=1)
    study = tune_study.open_study(config)
    tune_study.run_one_trial(study, config, _scored_by_polyak)
    monkeypatch.setattr(tune_study, "count_trials", lambda study, *states: 0)
    assert _optuna_warnings(tune_study.run_one_trial, study, config, _scored_by_polyak) == []
    monkeypatch.undo()
    more = dataclasses.replace(config, trials=5)

    def interrupt(trial: Any) -> float:
        raise KeyboardInterrupt

    def error(trial: Any) -> float:
        raise RuntimeError("the run failed")

    assert _optuna_warnings(tune_study.run_one_trial, study, more, interrupt) == []
    assert _optuna_warnings(tune_study.run_one_trial, study, more, error) == []
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] + [TrialState.FAIL] * 3


def test_a_running_trial_beats_its_heartbeat(tmp_path: Path) -> None:
    import sqlite3

    database = tmp_path / "tune.db"
    config = _config(tmp_path, trials=1, storage=f"sqlite:///{database}",
                     heartbeat_interval_s=30, heartbeat_grace_s=60)
    study = tune_study.open_study(config)
    beats: list[list[tuple[int]]] = []

    def objective(trial: Any) -> float:
        import time

        for _ in range(200):  # the heartbeat thread's first beat: at once, but in a thread
            with sqlite3.connect(database) as connection:
                rows = connection.execute("SELECT trial_id FROM trial_heartbeats").fetchall()
            if rows:
                break
            time.sleep(0.05)
        beats.append(rows)
        return _scored_by_polyak(trial)

    trial = tune_study.run_one_trial(study, config, objective)
    assert beats == [[(trial._trial_id,)]]


def test_the_retry_of_an_interrupted_trial_silences_only_experimental_warnings(
        tmp_path: Path, monkeypatch) -> None:
    real = optuna.storages.RetryHeartbeatStaleTrialCallback

    def callback(**kwargs: Any) -> Any:
        _warn_both()
        return real(**kwargs)

    monkeypatch.setattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", callback)
    config = _config(tmp_path, trials=1)
    study = tune_study.open_study(config)

    def interrupt(trial: Any) -> float:
        raise KeyboardInterrupt

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(KeyboardInterrupt):
            tune_study.run_one_trial(study, config, interrupt)
    # Made twice: by the dead workers' check that starts each trial, and for the retry; the
    # retry's own warning gets out too, not only the check's.
    assert [(w.category, str(w.message)) for w in caught] == [(UserWarning, "its own")] * 2


def test_a_protocol_recorded_without_a_field_is_another_protocol(tmp_path: Path) -> None:
    """A study recorded before a protocol field existed: the field counts as differing, and
    the message names it with the value the study recorded (none)."""
    config = _config(tmp_path)
    study = tune_study.open_study(config)
    older = {k: v for k, v in config.protocol().items() if k != "objective_last_evaluations"}
    study.set_user_attr("protocol", older)
    with pytest.raises(tune_study.StudyMismatchError,
                       match=r"another protocol \(objective_last_evaluations=None\); "):
        tune_study.open_study(config)


def test_failing_dead_workers_trials_silences_only_experimental_warnings(
        tmp_path: Path, monkeypatch) -> None:
    """Optuna's stale-trial check and retry callback are "experimental"; any other warning
    they give gets out (here both are stand-ins that warn twice)."""
    import platform

    from tests.benchmark.test_tune_study import _dead_pid

    real = optuna.storages.RetryHeartbeatStaleTrialCallback

    class Retry:
        def __init__(self, **kwargs: Any) -> None:
            _warn_both()
            self.real = real(**kwargs)

        def __call__(self, study: Any, trial: Any) -> None:
            _warn_both()
            self.real(study, trial)

    def fail_stale_trials(study: Any) -> None:
        _warn_both()

    monkeypatch.setattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", Retry)
    monkeypatch.setattr(optuna.storages, "fail_stale_trials", fail_stale_trials)
    study = optuna.create_study(storage=tune_study.open_storage(tmp_path / "j.log"))
    trial = study.ask()
    trial.set_user_attr("worker", {"host": platform.node(), "pid": _dead_pid()})
    assert _escaping(tune_study.fail_dead_workers_trials, study) == [
        (UserWarning, "its own")] * 2  # the callback made, and called
    rdb = optuna.create_study(storage=tune_study.open_storage(
        f"sqlite:///{tmp_path / 'tune.db'}"))
    assert _escaping(tune_study.fail_dead_workers_trials, rdb) == [(UserWarning, "its own")]
