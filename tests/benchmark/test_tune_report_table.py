"""``railbench tune report`` on hand-made studies, without training
(:mod:`benchmark.tune.report`): each method's row (trial counts, core-hours, the reference
and the best objective, the chosen parameters) and when a study counts as done, the
core-hours of trials and their retries, and the table's exact text. Expected numbers are
written by hand, their arithmetic beside them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from benchmark.tune import report as tune_report
from benchmark.tune.protocol import load_protocol
from benchmark.tune.search import ATTEMPT_WALL_ATTR, TuneConfig
from tests.benchmark.test_tune_report_code import PROTOCOL
from tests.benchmark.test_tune_workers import GRID

optuna = pytest.importorskip("optuna", reason="needs the 'tune' extra (optuna)")
State = optuna.trial.TrialState

DISTRIBUTIONS = {"actor_lr": optuna.distributions.FloatDistribution(1e-5, 1e-2, log=True),
                 "batch_size": optuna.distributions.CategoricalDistribution([128, 256]),
                 "her": optuna.distributions.CategoricalDistribution([True, False])}


def _trial(state: Any, value: float | None = None, actor_lr: float = 1e-3,
           **user_attrs: Any) -> Any:
    return optuna.trial.create_trial(
        state=state, value=value, distributions=DISTRIBUTIONS, user_attrs=user_attrs,
        params={"actor_lr": actor_lr, "batch_size": 256, "her": True})


def _run(directory: Path, name: str, walls: list[float], git: dict | None = None) -> None:
    """A run folder with a curve (its evaluations' wall_s) and a run.json."""
    run = directory / name
    run.mkdir(parents=True)
    (run / "curve.jsonl").write_text("".join(json.dumps({"wall_s": w}) + "\n" for w in walls))
    (run / "run.json").write_text(json.dumps({"provenance": {"git": git or {
        "commit": "a" * 40, "dirty": False}}}))


def test_run_core_hours_add_each_runs_last_wall(tmp_path: Path) -> None:
    _run(tmp_path, "seed10000", [0.0, 1800.0, 3600.0])
    _run(tmp_path, "seed10001", [0.0, 5400.0])
    (tmp_path / "seed10002").mkdir()
    (tmp_path / "seed10002" / "curve.jsonl").write_text("")  # no evaluation yet
    (tmp_path / "seed10003").mkdir()
    (tmp_path / "seed10003" / "curve.jsonl").write_text("{}\n")  # no wall: 0
    assert tune_report.run_core_hours(tmp_path) == pytest.approx(2.5)  # (3600 + 5400) / 3600
    assert tune_report.run_core_hours(tmp_path / "none") == 0.0


def test_core_hours_take_the_larger_of_attempts_and_runs_per_directory(
        tmp_path: Path) -> None:
    """trial-0000: attempts 7200 s (2 h) > runs 1 h; trial-0001 (and its retry, same
    directory): attempts 900 + 900 s (0.5 h) < runs 1.5 h; trial-0002 predates attempt
    walls (runs only: 0.25 h, a lower bound); surplus and waiting trials are skipped."""
    _run(tmp_path, "trial-0000/seed10000", [3600.0])
    _run(tmp_path, "trial-0001/seed10000", [5400.0])
    _run(tmp_path, "trial-0002/seed10000", [900.0])
    _run(tmp_path, "trial-0003/seed10000", [36000.0])
    trials = [_trial(State.COMPLETE, 0.5, directory="trial-0000", **{ATTEMPT_WALL_ATTR: 7200.0}),
              _trial(State.FAIL, directory="trial-0001", **{ATTEMPT_WALL_ATTR: 900.0}),
              _trial(State.COMPLETE, 0.4, directory="trial-0001",
                     **{ATTEMPT_WALL_ATTR: 900.0})]
    assert tune_report.trials_core_hours(trials, tmp_path) == (pytest.approx(2 + 1.5), False)
    old = _trial(State.COMPLETE, 0.1, directory="trial-0002")
    surplus = _trial(State.FAIL, directory="trial-0003", surplus=True,
                     **{ATTEMPT_WALL_ATTR: 1.0})
    waiting = optuna.trial.FrozenTrial(
        number=9, state=State.WAITING, value=None, datetime_start=None, datetime_complete=None,
        params={}, distributions={}, user_attrs={"directory": "trial-0003"}, system_attrs={},
        intermediate_values={}, trial_id=9)
    no_directory = _trial(State.FAIL, **{ATTEMPT_WALL_ATTR: 99999.0})
    assert tune_report.trials_core_hours([*trials, old, surplus, waiting, no_directory],
                                         tmp_path) == (pytest.approx(3.5 + 0.25), True)


def _study(trials: list[Any]) -> Any:
    study = optuna.create_study(direction="maximize")
    for trial in trials:
        study.add_trial(trial)
    return study


def test_a_studys_row_counts_its_trials_and_finds_the_best(tmp_path: Path) -> None:
    config = TuneConfig(method="ddpg-her", task="Reach", out_dir=tmp_path)
    study_dir = config.study_dir
    _run(study_dir, "trial-0000/seed10000", [3600.0], {"commit": "b" * 40, "dirty": True})
    _run(study_dir, "trial-0001/seed10000", [1800.0])
    study = _study([
        _trial(State.COMPLETE, 0.3, directory="trial-0000", reference=True,
               **{ATTEMPT_WALL_ATTR: 0.0}),
        _trial(State.COMPLETE, 0.6, 2e-4, directory="trial-0001", **{ATTEMPT_WALL_ATTR: 0.0}),
        _trial(State.PRUNED, 0.1, directory="trial-0002", **{ATTEMPT_WALL_ATTR: 0.0}),
        _trial(State.COMPLETE, 0.6, 5e-4, directory="trial-0003", **{ATTEMPT_WALL_ATTR: 0.0}),
        _trial(State.FAIL, directory="trial-0004", **{ATTEMPT_WALL_ATTR: 0.0}),
        _trial(State.FAIL, directory="trial-0005", surplus=True),
        _trial(State.COMPLETE, 0.2, directory="trial-0006", **{ATTEMPT_WALL_ATTR: 0.0}),
    ])
    row = tune_report.summarize(study, config)
    assert (row.method, row.complete, row.pruned, row.failed, row.running) == (
        "ddpg-her", 4, 1, 1, 0)
    assert row.core_hours == pytest.approx(1.5) and not row.core_hours_lower_bound
    assert row.reference_value == 0.3
    # the best: 0.6, first reached by trial 1 (a tie goes to the earlier trial)
    assert (row.best_value, row.best_trial) == (0.6, 1)
    assert row.best_params == {"actor_lr": 2e-4, "batch_size": 256, "her": True}
    assert row.history == [(0, 0.3), (1, 0.6), (3, 0.6), (6, 0.6)]
    assert row.code == ["aaaaaaaaaaaa", "bbbbbbbbbbbb+dirty"]
    # finished: 4 complete + 1 pruned
    assert row.unfinished(5) is None and row.unfinished(4) is None
    assert row.unfinished(6) == "5 of 6 trials finished"


def test_an_empty_study_has_no_best_and_a_running_trial_keeps_it_unfinished(
        tmp_path: Path) -> None:
    config = TuneConfig(method="ddpg-her", task="Reach", out_dir=tmp_path)
    row = tune_report.summarize(_study([]), config)
    assert (row.complete, row.best_value, row.best_trial, row.best_params,
            row.reference_value, row.history, row.code) == (0, None, None, None, None, [], [])
    assert row.unfinished(1) == "0 of 1 trials finished"
    pruned_reference = tune_report.summarize(_study([
        _trial(State.PRUNED, 0.1, reference=True)]), config)
    assert pruned_reference.reference_value == pytest.approx(0.1)
    running = tune_report.MethodSummary(
        method="m", complete=2, pruned=0, failed=0, running=2, core_hours=0.0,
        core_hours_lower_bound=False, reference_value=None, best_value=None, best_trial=None,
        best_params=None, history=[], code=[])
    assert running.unfinished(2) == "2 trial(s) still running"
    assert running.unfinished(3) == "2 of 3 trials finished"


def _protocol(tmp_path: Path) -> Any:
    (tmp_path / "grid.toml").write_text(GRID)
    (tmp_path / "tuning.toml").write_text(PROTOCOL.format(grid=tmp_path / "grid.toml"))
    return load_protocol(tmp_path / "tuning.toml")


def _row(**changes: Any) -> Any:
    fields = {"method": "ddpg-her", "complete": 1, "pruned": 0, "failed": 0, "running": 0,
              "core_hours": 1.23456, "core_hours_lower_bound": False,
              "reference_value": 0.5, "best_value": 0.71234, "best_trial": 0,
              "best_params": {"actor_lr": 0.000123456, "batch_size": 256, "her": True,
                              "kind": "a"},
              "history": [(0, 0.5)], "code": ["abc"]}
    return tune_report.MethodSummary(**{**fields, **changes})


def test_the_table_says_each_methods_trials_time_values_and_parameters(
        tmp_path: Path) -> None:
    protocol = _protocol(tmp_path)
    text = tune_report.table_markdown(protocol, [_row()], str(tmp_path / "journal.log"))
    lines = text.splitlines()
    assert lines[0] == f"# Tuning on Reach (`{protocol.path}`, sha256 {protocol.digest})"
    assert lines[2] == (f"> Generated by `railbench tune report` from {tmp_path / 'journal.log'}"
                        "; do not edit, rerun it.")
    assert lines[4].startswith("Objective: `auc` of each run over the trial budget (1 of the "
                               f"method's `{protocol.grid}` budget), averaged over the runs at  "
                               "demonstrations with tuning seed(s) 10000. 1 trials per "
                               "method; trial 0 is the reference parameters.")
    assert lines[6] == ("| method | trial budget (env steps) | trials complete/pruned/failed "
                        "| core-hours | reference objective | best objective (trial) | "
                        "chosen parameters |")
    assert lines[7] == "|---|---|---|---|---|---|---|"
    assert lines[8] == ("| ddpg-her | 300 | 1/0/0 | 1.23 | 0.500 | 0.712 (0) | "
                        "`actor_lr`=0.000123, `batch_size`=256, `her`=true, `kind`=a |")
    assert lines[9:] == ["", "Trial runs' code (commit of every run segment): `abc`."]
    assert text.endswith("`abc`.\n")


def test_an_unfinished_or_lower_bound_row_says_so(tmp_path: Path) -> None:
    protocol = _protocol(tmp_path)
    row = _row(complete=0, pruned=1, failed=2, running=1, core_hours_lower_bound=True,
               reference_value=None, best_value=None, best_trial=None, best_params=None,
               code=["b", "a"])
    lines = tune_report.table_markdown(protocol, [row, _row(method="x", code=["a"])],
                                       "j").splitlines()
    assert lines[8] == ("| ddpg-her | 300 | 0/1/2 (+1 running) | >=1.23 | – | – | none yet "
                        "(tuning unfinished: 1 trial(s) still running; best so far –) |")
    assert lines[-1] == "Trial runs' code (commit of every run segment): `a`, `b`."
    unfinished = _row(complete=0, pruned=0)
    assert tune_report.table_markdown(protocol, [unfinished], "j").splitlines()[8] == (
        "| ddpg-her | 300 | 0/0/0 | 1.23 | 0.500 | – | none yet (tuning unfinished: 0 of 1 "
        "trials finished; best so far 0.712 (0)) |")
    empty = tune_report.table_markdown(protocol, [], "j").splitlines()
    assert empty[8] == "| ddpg-her | 300 | not started | 0.00 | – | – | none yet |"
    assert empty[-1] == "Trial runs' code (commit of every run segment): none yet."
    assert tune_report.table_markdown(protocol, [_row(best_params={})], "j").splitlines()[8] \
        .endswith("| 0.712 (0) | – |")
