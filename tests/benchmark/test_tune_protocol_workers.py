"""A tuning worker's loop (benchmark/tune/protocol.py ``work``), its deadline check and a
trial's price, in-process: the study, its trials and the trial runner are stand-ins, so the
order of the methods, the rounds, the configs each study is opened with and every log line
are pinned without training (tests/benchmark/test_tune_workers.py runs real workers)."""

from __future__ import annotations

import datetime
import importlib.util
import time
import types
from pathlib import Path
from typing import Any

import pytest

from benchmark.tune import protocol as tune_protocol
from benchmark.tune.protocol import ProtocolError
from benchmark.tune.search import search_space_for
from tests.benchmark.test_tune_protocol_file import _file

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

START = datetime.datetime(2026, 12, 25, 9, 0, 0)


def _trial(number: int, state: str, value: float | None = None, seconds: float | None = None,
           **user_attrs: Any) -> types.SimpleNamespace:
    from optuna.trial import TrialState

    return types.SimpleNamespace(
        number=number, state=TrialState[state], value=value, user_attrs=user_attrs,
        datetime_start=START if seconds is not None else None,
        datetime_complete=START + datetime.timedelta(seconds=seconds)
        if seconds is not None else None)


class Study:
    """A stand-in study: its trials, filtered by state as optuna's ``get_trials``."""

    def __init__(self, trials: list[types.SimpleNamespace] | None = None) -> None:
        self.trials = list(trials or [])

    def get_trials(self, deepcopy: bool = True, states: Any = None) -> list[Any]:
        assert deepcopy is False
        return [t for t in self.trials if states is None or t.state in states]


class Stubs:
    """``open_study``, ``make_objective`` and ``run_one_trial`` for :func:`work`: each run of
    a method's study finishes the next of its scripted trials (None: nothing left)."""

    def __init__(self, script: dict[str, list[Any]], studies: dict[str, Study]) -> None:
        self.script, self.studies = script, studies
        self.opened: list[Any] = []
        self.objectives: list[tuple[Any, ...]] = []
        self.runs: list[str] = []

    def open_study(self, config: Any) -> Study:
        self.opened.append(config)
        return self.studies[config.method]

    def make_objective(self, config: Any, space: Any, bar: Any, command: Any) -> str:
        self.objectives.append((config.method, space, bar, command))
        return f"objective of {config.method}"

    def run_one_trial(self, study: Study, config: Any, objective: str) -> Any:
        assert study is self.studies[config.method]
        assert objective == f"objective of {config.method}"
        self.runs.append(config.method)
        trial = self.script[config.method].pop(0)
        if trial is not None:
            study.trials.append(trial)
        return trial


def _install(monkeypatch: pytest.MonkeyPatch, stubs: Stubs) -> None:
    import benchmark.tune.search
    import benchmark.tune.study

    monkeypatch.setattr(benchmark.tune.study, "open_study", stubs.open_study)
    monkeypatch.setattr(benchmark.tune.study, "run_one_trial", stubs.run_one_trial)
    monkeypatch.setattr(benchmark.tune.search, "make_objective", stubs.make_objective)


def test_a_worker_works_the_methods_in_order_then_once_more(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Round 1 runs each method's trials until its study says none is left; round 2 goes
    round again (a failed trial retried); every study is opened with the worker's config."""
    protocol = tune_protocol.load_protocol(_file(tmp_path))
    script = {"ddpg-her": [_trial(0, "COMPLETE", 0.5), _trial(1, "PRUNED"), None, None],
              "ddpg-her-bc": [_trial(0, "COMPLETE", 0.25), None, _trial(1, "FAIL"), None]}
    stubs = Stubs(script, {"ddpg-her": Study(), "ddpg-her-bc": Study()})
    _install(monkeypatch, stubs)
    lines: list[str] = []
    tune_protocol.work(protocol, storage="sqlite:///t.db", out_dir=tmp_path / "out", worker=1,
                       log=lines.append, heartbeat_interval_s=7, heartbeat_grace_s=30)
    assert lines == [
        "worker 1: ddpg-her (round 1)",
        "worker 1: ddpg-her: trial 0 complete, value 0.5",
        "worker 1: ddpg-her: trial 1 pruned, value None",
        "worker 1: ddpg-her-bc (round 1)",
        "worker 1: ddpg-her-bc: trial 0 complete, value 0.25",
        "worker 1: ddpg-her (round 2)",
        "worker 1: ddpg-her-bc (round 2)",
        "worker 1: ddpg-her-bc: trial 1 fail, value None",
        "worker 1: nothing left to run"]
    assert stubs.runs == ["ddpg-her"] * 3 + ["ddpg-her-bc"] * 2 + ["ddpg-her"] + \
        ["ddpg-her-bc"] * 2
    expected = {method: tune_protocol.tune_config(
        protocol, method, storage="sqlite:///t.db", out_dir=tmp_path / "out", worker=1,
        heartbeat_interval_s=7, heartbeat_grace_s=30) for method in protocol.methods}
    assert stubs.opened == [expected["ddpg-her"], expected["ddpg-her-bc"]] * 2
    assert [(m, space, command) for m, space, _, command in stubs.objectives] == [
        (m, search_space_for(m), None) for m in ("ddpg-her", "ddpg-her-bc")] * 2
    # The trial's progress bar is log lines under the worker's and method's name.
    stubs.objectives[1][2].set_postfix_str("eval 2/4")
    assert lines[-1] == "worker 1: ddpg-her-bc: eval 2/4"


def test_a_worker_given_methods_works_those_in_that_order(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    protocol = tune_protocol.load_protocol(_file(tmp_path))
    stubs = Stubs({"ddpg-her": [None, None], "ddpg-her-bc": [None, None]},
                  {"ddpg-her": Study(), "ddpg-her-bc": Study()})
    _install(monkeypatch, stubs)
    lines: list[str] = []
    tune_protocol.work(protocol, storage="s", out_dir=tmp_path, methods=["ddpg-her-bc"],
                       log=lines.append)
    assert lines == ["worker 0: ddpg-her-bc (round 1)", "worker 0: ddpg-her-bc (round 2)",
                     "worker 0: nothing left to run"]
    # worker 0, the default heartbeats
    assert stubs.opened == [tune_protocol.tune_config(protocol, "ddpg-her-bc", storage="s",
                                                      out_dir=tmp_path)] * 2
    assert [(c.sampler_seed, c.heartbeat_interval_s, c.heartbeat_grace_s)
            for c in stubs.opened] == [(5, 60, 300)] * 2
    with pytest.raises(ProtocolError) as error:
        tune_protocol.work(protocol, storage="s", out_dir=tmp_path,
                           methods=["rail", "ddpg-her", "gail"], log=lines.append)
    assert str(error.value) == (f"{protocol.path}: methods ['gail', 'rail'] are not in the "
                                "protocol (it has ['ddpg-her', 'ddpg-her-bc'])")


def test_a_worker_past_its_deadline_starts_no_trial(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """A study with one trial of two hours done and one hour left: no trial starts, and
    the worker says so per method and round."""
    protocol = tune_protocol.load_protocol(_file(tmp_path))
    priced = Study([_trial(0, "COMPLETE", 0.5, seconds=7200)])
    stubs = Stubs({"ddpg-her": [], "ddpg-her-bc": []},
                  {"ddpg-her": priced, "ddpg-her-bc": Study()})
    _install(monkeypatch, stubs)
    monkeypatch.setattr(time, "time", lambda: 100_000.0)
    lines: list[str] = []
    tune_protocol.work(protocol, storage="s", out_dir=tmp_path, methods=["ddpg-her"],
                       log=lines.append, deadline=100_000.0 + 3600)
    assert stubs.runs == []
    assert lines == [
        "worker 0: ddpg-her (round 1)",
        "worker 0: ddpg-her: no trial started: priced 2.00 h, 1.00 h left (--max-hours)",
        "worker 0: ddpg-her (round 2)",
        "worker 0: ddpg-her: no trial started: priced 2.00 h, 1.00 h left (--max-hours)",
        "worker 0: nothing left to run"]


@pytest.mark.parametrize(("trials", "left_s", "out", "line"), [
    ([], None, False, None),  # no deadline
    ([], 3600.0, False, None),  # unpriced, time left: start
    ([], 0.0, True, "p: no trial started: unpriced, 0.00 h left (--max-hours)"),
    ([], -7200.0, True, "p: no trial started: unpriced, 0.00 h left (--max-hours)"),
    ([("COMPLETE", 1800.0)], 1800.0, False, None),  # just fits
    ([("COMPLETE", 1800.0)], 1799.0, True,
     "p: no trial started: priced 0.50 h, 0.50 h left (--max-hours)"),
    ([("COMPLETE", 1800.0), ("RUNNING", None)], 900.0, True,
     "p: no trial started: priced 0.50 h, 0.25 h left (--max-hours)"),
    # the study holds its 3 trials (complete, pruned or running): nothing to start
    ([("COMPLETE", 1800.0), ("PRUNED", 60.0), ("RUNNING", None)], -1.0, False, None),
    # failed and waiting ones do not count
    ([("COMPLETE", 1800.0), ("FAIL", 60.0), ("WAITING", None)], 900.0, True,
     "p: no trial started: priced 0.50 h, 0.25 h left (--max-hours)"),
])
def test_the_deadline_check(monkeypatch: pytest.MonkeyPatch, trials: list[tuple[str, Any]],
                            left_s: float | None, out: bool, line: str | None) -> None:
    study = Study([_trial(k, state, seconds=seconds) for k, (state, seconds) in
                   enumerate(trials)])
    monkeypatch.setattr(time, "time", lambda: 50_000.0)
    lines: list[str] = []
    deadline = None if left_s is None else 50_000.0 + left_s
    assert tune_protocol._out_of_time(study, 3, deadline, lines.append, "p") is out
    assert lines == ([] if line is None else [line])


def test_a_trials_price_is_the_mean_wall_time_of_the_completed_ones() -> None:
    """Pruned, failed and surplus trials, and one without both times, do not count."""
    assert tune_protocol.trial_price_s(Study()) is None
    study = Study([_trial(0, "COMPLETE", seconds=100.0), _trial(1, "PRUNED", seconds=5.0),
                   _trial(2, "COMPLETE", seconds=300.0), _trial(3, "FAIL", seconds=9.0),
                   _trial(4, "COMPLETE", seconds=1000.0, surplus=True),
                   _trial(5, "COMPLETE")])
    assert tune_protocol.trial_price_s(study) == 200.0
    started = _trial(6, "COMPLETE", seconds=50.0)
    started.datetime_complete = None
    only_start = Study([started])
    assert tune_protocol.trial_price_s(only_start) is None
    ended = _trial(7, "COMPLETE", seconds=50.0)
    ended.datetime_start = None
    assert tune_protocol.trial_price_s(Study([ended])) is None
    assert tune_protocol.trial_price_s(Study([_trial(8, "PRUNED", seconds=5.0)])) is None
