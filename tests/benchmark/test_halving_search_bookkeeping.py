"""One method's halving search (benchmark/tune/halving_search.py) held to exact values: the
state file a search writes (every field, its JSON layout, each write as the search goes),
the log lines users read, the rung promotions and the selection on the second seed, a run
that diverged, the decision and its line, the tuned file and its copies, the refusals (each
naming the file), and when ``train_to`` trains.

The trainer is a stand-in whose curves are hand-written per trial, run and env steps, so
every score, promotion and decision below is computed by hand from the tables here."""

from __future__ import annotations

import dataclasses
import datetime
import fcntl
import importlib.util
import json
import shlex
import tomllib
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from benchmark.common import provenance
from benchmark.run.train import NonFiniteLossError
from benchmark.study.tuned_params import TUNED_SCHEMA_VERSION
from benchmark.tune import halving, halving_search

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

GRID = """schema_version = 1
name = "tiny"
tasks = ["{task}"]
seeds = [0]
budget_env_steps = 400
{grid_levels}
[evaluation]
every_env_steps = 100
episodes = 2
[methods.{method}]
"""

PROTOCOL = """schema_version = 2
kind = "successive-halving"
task = "{task}"
grid = "{grid}"
demo_levels = {levels}
demo_episodes = 2
objective = "auc"
[search]
sampled = {sampled}
rungs = {rungs}
reduction_factor = 3
sampler = "random"
seed = 7
[selection]
seeds = [10000, 10001]
margin = {margin}
[methods.{method}]
base_overrides = {{hidden_sizes = [32, 32], updates_per_cycle = 5}}
transfer_to = {transfer}
"""

BC = "ddpg-her-bc"
STAMP = "2026-12-25T09:30:05Z"
"""What the frozen clock (:func:`_frozen_clock`) gives every score's ``at``."""
COMMAND = ["railbench", "tune", "halving", "--protocol", "tuning.toml"]


def _protocol_file(tmp_path: Path, *, task: str = "Push", method: str = BC,
                   levels: tuple[str, ...] = ("expert", "poor"), sampled: int = 2,
                   rungs: str = "[0.5, 1.0]", margin: float = 0.03,
                   transfer: tuple[str, ...] = ()) -> Path:
    """A protocol over a one-task grid (400 env steps, evaluations every 100)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID.format(task=task, method=method, grid_levels=f"demo_levels = "
                                f"{json.dumps(list(levels))}" if levels else ""))
    path = tmp_path / "tuning.toml"
    path.write_text(PROTOCOL.format(task=task, grid=grid, method=method, sampled=sampled,
                                    levels=json.dumps(list(levels)), rungs=rungs,
                                    margin=margin, transfer=json.dumps(list(transfer))))
    return path


class Scripted:
    """A stand-in trainer: ``values[(trial, run name, env steps)]`` is the success of every
    evaluation of that call's curve (a missing key fails the test: no call unplanned);
    ``diverge`` holds the calls that raise :class:`NonFiniteLossError`, ``interrupt`` the
    one that raises ``KeyboardInterrupt`` (a killed search). Each call is recorded with the
    state file as it was then (None before there is one)."""

    def __init__(self, values: Mapping[tuple[int, str, int], float], out: Path, method: str,
                 diverge: tuple[tuple[int, str, int], ...] = (),
                 interrupt: tuple[int, str, int] | None = None) -> None:
        self.values, self.out, self.method = values, out, method
        self.diverge, self.interrupt = diverge, interrupt
        self.calls: list[tuple[int, str, int]] = []
        self.commands: list[Any] = []
        self.seen: list[dict[str, Any] | None] = []

    def __call__(self, spec: Any, directory: Path, env_steps: int,
                 command: Any = "not passed") -> list[tuple[int, float]]:
        trial = int(directory.parent.name.removeprefix("trial-"))
        key = (trial, directory.name, env_steps)
        if key == self.interrupt:
            raise KeyboardInterrupt("killed")
        assert directory == self.out / self.method / f"trial-{trial:04d}" / directory.name
        assert directory.name.endswith(f"seed{spec.seed}")
        assert spec.demo_level == (directory.name.split("-")[0] if "-" in directory.name
                                   else None)
        self.calls.append(key)
        self.commands.append(command)
        self.seen.append(halving_search.read_state(self.out, self.method))
        if key in self.diverge:
            raise NonFiniteLossError("loss is nan")
        return [(step, self.values[key]) for step in range(0, env_steps + 1, 100)]


@pytest.fixture
def _frozen_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    """The module's clock frozen at :data:`STAMP` when asked for UTC (any other zone gives
    another hour, so a stamp in local time shows)."""
    fixed = datetime.datetime(2026, 12, 25, 9, 30, 5, tzinfo=datetime.UTC)

    class Clock:
        @staticmethod
        def now(tz: Any = None) -> datetime.datetime:
            return fixed if tz is datetime.UTC else fixed + datetime.timedelta(hours=5)

    monkeypatch.setattr(halving_search, "datetime",
                        types.SimpleNamespace(UTC=datetime.UTC, datetime=Clock))


@pytest.fixture
def _fake_provenance(monkeypatch: pytest.MonkeyPatch) -> None:
    """Provenance reduced to the command it was given (no git, no package scan)."""
    monkeypatch.setattr(provenance, "collect", lambda command=None: {
        "command": "<this process>" if command is None else shlex.join(command)})


# ----- a whole search, every value by hand ----------------------------------------------------
# Two rungs (200, 400 env steps) of trials 0 (the reference), 1 and 2, each two runs
# (expert, poor); the selection adds seed 10001 at 400.
#   rung 1 (200): trial 0 (0.25, 0.25) 0.25; trial 1 (0.125, 0.125) 0.125;
#                 trial 2 (0.5, 0.25) 0.375: the top ceil(2/3) = 1 challenger, 2, goes on
#   rung 2 (400): trial 0 (0.5, 0.25) 0.375; trial 2 (0.75, 0.5) 0.625
#   seed 10001:   trial 0 (0.25, 0.0) 0.125; trial 2 (0.75, 0.5) 0.625
#   selection:    trial 0 (0.5 + 0.25 + 0.25 + 0) / 4 = 0.25; trial 2 0.625
#   decision:     0.625 - 0.25 = +0.375 > 0.03, fresh seed 0.625 - 0.125 = +0.5 > 0: adopted
SEARCH = {
    (0, "expert-seed10000", 200): 0.25, (0, "poor-seed10000", 200): 0.25,
    (1, "expert-seed10000", 200): 0.125, (1, "poor-seed10000", 200): 0.125,
    (2, "expert-seed10000", 200): 0.5, (2, "poor-seed10000", 200): 0.25,
    (0, "expert-seed10000", 400): 0.5, (0, "poor-seed10000", 400): 0.25,
    (2, "expert-seed10000", 400): 0.75, (2, "poor-seed10000", 400): 0.5,
    (0, "expert-seed10001", 400): 0.25, (0, "poor-seed10001", 400): 0.0,
    (2, "expert-seed10001", 400): 0.75, (2, "poor-seed10001", 400): 0.5,
}


def _score(value: float, **by_run: float) -> dict[str, Any]:
    return {"value": value, "by_run": {k.replace("_", "-"): v for k, v in by_run.items()},
            "diverged": [], "at": STAMP}


def _expected_state(protocol: halving.HalvingProtocol) -> dict[str, Any]:
    """The state of the search of :data:`SEARCH`, written out by hand."""
    return {
        "schema_version": 1, "method": BC, "task": "Push", "protocol": protocol.record(),
        "trials": [dataclasses.asdict(t) for t in halving.sample_trials(protocol, BC)],
        "rungs": [
            {"env_steps": 200, "members": [0, 1, 2], "promoted": [0, 2], "scores": {
                "0": _score(0.25, expert_seed10000=0.25, poor_seed10000=0.25),
                "1": _score(0.125, expert_seed10000=0.125, poor_seed10000=0.125),
                "2": _score(0.375, expert_seed10000=0.5, poor_seed10000=0.25)}},
            {"env_steps": 400, "members": [0, 2], "promoted": None, "scores": {
                "0": _score(0.375, expert_seed10000=0.5, poor_seed10000=0.25),
                "2": _score(0.625, expert_seed10000=0.75, poor_seed10000=0.5)}}],
        "selection": {"seed": 10001, "members": [0, 2], "scores": {
            "0": {**_score(0.25, expert_seed10000=0.5, poor_seed10000=0.25,
                           expert_seed10001=0.25, poor_seed10001=0.0), "fresh_value": 0.125},
            "2": {**_score(0.625, expert_seed10000=0.75, poor_seed10000=0.5,
                           expert_seed10001=0.75, poor_seed10001=0.5), "fresh_value": 0.625}}},
        "decision": {"decision": "challenger adopted", "adopted_trial": 2,
                     "reference_trial": 0, "challenger_trial": 2, "reference_value": 0.25,
                     "challenger_value": 0.625, "difference": 0.375, "margin": 0.03,
                     "fresh_seed_difference": 0.5},
    }


DECISION_LINE = ("challenger adopted: challenger (trial 2) 0.625 v reference 0.250 "
                 "(difference +0.375, margin 0.03; on the fresh seed alone +0.500)")


@pytest.mark.usefixtures("_frozen_clock", "_fake_provenance")
def test_a_search_writes_its_state_log_and_tuned_files_exactly(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The default trainer (``train_to``, here the stand-in) gets the command; the state
    file holds every field as computed by hand, laid out as sorted JSON with indent 1; the
    log says each score, promotion, selection score and the decision; the tuned file and
    its copy for the ``transfer_to`` task hold the adopted trial and how it was chosen."""
    path = _protocol_file(tmp_path, transfer=("Reach",))
    protocol = halving.load_halving_protocol(path)
    out, tuned = tmp_path / "out", tmp_path / "tuned"
    trainer = Scripted(SEARCH, out, BC)
    monkeypatch.setattr(halving_search, "train_to", trainer)
    lines: list[str] = []
    state = halving_search.run_search(protocol, BC, out, tuned_root=tuned, log=lines.append,
                                      command=COMMAND)
    expected = _expected_state(protocol)
    assert state == expected
    text = (out / BC / "halving.json").read_text()
    assert text == json.dumps(expected, indent=1, sort_keys=True) + "\n"
    assert trainer.commands == [COMMAND] * len(SEARCH)
    assert trainer.calls == list(SEARCH)  # rung by rung, trial by trial, expert then poor
    push, reach = tuned / "Push" / f"{BC}.toml", tuned / "Reach" / f"{BC}.toml"
    assert lines == [
        f"{BC}: rung 1/2 (200 env steps): trial 0 (1 of 3): 0.250 "
        "(expert-seed10000 0.250, poor-seed10000 0.250)",
        f"{BC}: rung 1/2 (200 env steps): trial 1 (2 of 3): 0.125 "
        "(expert-seed10000 0.125, poor-seed10000 0.125)",
        f"{BC}: rung 1/2 (200 env steps): trial 2 (3 of 3): 0.375 "
        "(expert-seed10000 0.500, poor-seed10000 0.250)",
        f"{BC}: rung 1: trials [0, 2] continue",
        f"{BC}: rung 2/2 (400 env steps): trial 0 (1 of 2): 0.375 "
        "(expert-seed10000 0.500, poor-seed10000 0.250)",
        f"{BC}: rung 2/2 (400 env steps): trial 2 (2 of 2): 0.625 "
        "(expert-seed10000 0.750, poor-seed10000 0.500)",
        f"{BC}: selection: trial 0: 0.250 over 4 full-budget runs",
        f"{BC}: selection: trial 2: 0.625 over 4 full-budget runs",
        f"{BC}: {DECISION_LINE}",
        f"{BC}: wrote {push}",
        f"{BC}: wrote {reach}",
    ]
    # The tuned file: a header saying the decision, the adopted overrides, the record.
    trials = expected["trials"]
    written = push.read_text()
    assert written.startswith(
        f"# Tuned hyper-parameters of {BC} on Push, written by `railbench tune halving` "
        f"({path}): {DECISION_LINE}.\n# [params]: the config overrides studies pass (the "
        "reference's when it is kept); [tuning]: how they were chosen.\n")
    document = tomllib.loads(written)
    assert document["schema_version"] == TUNED_SCHEMA_VERSION
    assert document["params"] == trials[2]["overrides"]
    assert document["tuning"] == {
        "method": BC, "task": "Push", "demo_levels": ["expert", "poor"],
        "decision": "challenger adopted", "margin": 0.03, "reference_value": 0.25,
        "reference_state": "complete", "best_value": 0.625, "best_trial": 2,
        "adopted_trial": 2, "fresh_seed_difference": 0.5,
        "objective": "auc over the full budget ([0, 400] env steps; offline: the one "
                     "evaluation's success), averaged over the levels and tuning seeds "
                     "10000 and 10001",
        "budget_env_steps": 400, "rung_env_steps": [200, 400], "trials_per_rung": [3, 2],
        "seeds": [10000, 10001], "eval_every_env_steps": 100, "eval_episodes": 2,
        "demo_episodes": 2, "demo_seed": 0, "optuna_params": trials[2]["params"],
        "challenger_params": trials[2]["overrides"],
        "base_overrides": {"hidden_sizes": [32, 32], "updates_per_cycle": 5},
        "protocol": protocol.record(), "provenance": {"command": shlex.join(COMMAND)}}
    copy = tomllib.loads(reach.read_text())
    assert copy["params"] == trials[2]["overrides"]
    assert copy["tuning"] == {**document["tuning"], "applied_to_task": "Reach",
                              "transferred_from": str(push)}


@pytest.mark.usefixtures("_frozen_clock", "_fake_provenance")
def test_every_step_of_a_search_is_in_the_state_file_before_the_next_run_trains(
        tmp_path: Path) -> None:
    """The state file is rewritten after each step (the new state, each trial scored, a
    rung's promotions, the selection's members, each selection score), so a search killed
    at any run loses no finished step: each call of the trainer sees all earlier ones."""
    protocol = halving.load_halving_protocol(_protocol_file(tmp_path))
    out = tmp_path / "out"
    trainer = Scripted(SEARCH, out, BC)
    halving_search.run_search(protocol, BC, out, tuned_root=None, trainer=trainer,
                              log=lambda line: None)
    whole = _expected_state(protocol)
    calls = list(SEARCH)
    for seen, (trial, run, steps) in zip(trainer.seen, calls, strict=True):
        assert seen is not None
        done = calls[:calls.index((trial, run, steps))]
        first, second = seen["rungs"]
        scored_first = sorted({t for t, _, s in done if s == 200 and (t, "poor-seed10000", 200)
                               in done})
        assert sorted(int(k) for k in first["scores"]) == scored_first
        assert first["members"] == [0, 1, 2]
        at_second = steps == 400
        assert first["promoted"] == ([0, 2] if at_second else None)
        assert second["members"] == ([0, 2] if at_second else None)
        assert second["promoted"] is None
        in_selection = run.endswith("seed10001")
        if at_second and not in_selection:
            assert sorted(second["scores"]) == (["0"] if trial == 2 else [])
        assert seen["selection"]["members"] == ([0, 2] if in_selection else None)
        assert seen["selection"]["scores"] == (
            {"0": whole["selection"]["scores"]["0"]} if in_selection and trial == 2 else {})
        assert seen["decision"] is None
    assert trainer.seen[0] == {**whole, "rungs": [
        {"env_steps": 200, "members": [0, 1, 2], "scores": {}, "promoted": None},
        {"env_steps": 400, "members": None, "scores": {}, "promoted": None}],
        "selection": {"seed": 10001, "members": None, "scores": {}}, "decision": None}


@pytest.mark.usefixtures("_frozen_clock")
def test_a_search_killed_in_the_selection_trains_only_the_unscored_trial_again(
        tmp_path: Path) -> None:
    """Killed at the challenger's second-seed run, the rerun trains that trial's selection
    runs only (the reference's selection score is kept) and ends as the unbroken search."""
    protocol = halving.load_halving_protocol(_protocol_file(tmp_path))
    out = tmp_path / "out"
    killed = Scripted(SEARCH, out, BC, interrupt=(2, "expert-seed10001", 400))
    with pytest.raises(KeyboardInterrupt):
        halving_search.run_search(protocol, BC, out, tuned_root=None, trainer=killed,
                                  log=lambda line: None)
    assert len(killed.calls) == len(SEARCH) - 2
    rest = Scripted(SEARCH, out, BC)
    lines: list[str] = []
    state = halving_search.run_search(protocol, BC, out, tuned_root=None, trainer=rest,
                                      log=lines.append)
    assert rest.calls == [(2, "expert-seed10001", 400), (2, "poor-seed10001", 400)]
    assert state == _expected_state(protocol)
    assert lines == [f"{BC}: selection: trial 2: 0.625 over 4 full-budget runs",
                     f"{BC}: {DECISION_LINE}"]


# ----- selection from the last rung; divergence ----------------------------------------------
def test_the_selection_takes_the_last_rungs_best_and_its_last_rung_scores(
        tmp_path: Path) -> None:
    """Ten sampled trials, one run each (ddpg-her), three rungs (100, 200, 400 env steps):
    trials 7-10 lead rung 1 (k/16), rung 2 keeps 9 and 10 (10 first), rung 3 ranks 9 first,
    so the selection is trial 9, scored from its rung-3 run and its second seed."""
    path = _protocol_file(tmp_path, task="Reach", method="ddpg-her", levels=(), sampled=10,
                          rungs="[0.25, 0.5, 1.0]")
    protocol = halving.load_halving_protocol(path)
    values = {(k, "seed10000", 100): k / 16 for k in range(11)}
    values |= {(0, "seed10000", 200): 0.5, (7, "seed10000", 200): 0.125,
               (8, "seed10000", 200): 0.25, (9, "seed10000", 200): 0.625,
               (10, "seed10000", 200): 0.75}
    values |= {(0, "seed10000", 400): 0.375, (9, "seed10000", 400): 0.875,
               (10, "seed10000", 400): 0.5}
    values |= {(0, "seed10001", 400): 0.25, (9, "seed10001", 400): 0.625}
    out = tmp_path / "out"
    state = halving_search.run_search(protocol, "ddpg-her", out, tuned_root=None,
                                      trainer=Scripted(values, out, "ddpg-her"),
                                      log=lambda line: None)
    rungs = state["rungs"]
    assert [r["members"] for r in rungs] == [list(range(11)), [0, 7, 8, 9, 10], [0, 9, 10]]
    assert [r["promoted"] for r in rungs] == [[0, 7, 8, 9, 10], [0, 9, 10], None]
    selection = state["selection"]
    assert selection["members"] == [0, 9]
    assert {k: (v["value"], v["fresh_value"], v["by_run"]) for k, v in
            selection["scores"].items()} == {
        "0": (0.3125, 0.25, {"seed10000": 0.375, "seed10001": 0.25}),
        "9": (0.75, 0.625, {"seed10000": 0.875, "seed10001": 0.625})}
    assert state["decision"]["decision"] == halving_search.CHALLENGER_ADOPTED
    assert state["decision"]["difference"] == 0.4375


def test_a_run_that_diverged_scores_zero_and_is_not_trained_again(tmp_path: Path) -> None:
    """Trial 2's expert run diverges at rung 1: it scores 0 there and at rung 2 without
    being trained again, its poor run still trains; the selection trains its fresh seed's
    runs (another run), and its poor run there diverges too: both listed."""
    protocol = halving.load_halving_protocol(_protocol_file(tmp_path))
    out = tmp_path / "out"
    values = {**SEARCH, (2, "poor-seed10000", 200): 1.0, (2, "poor-seed10000", 400): 1.0}
    trainer = Scripted(values, out, BC, diverge=((2, "expert-seed10000", 200),
                                                 (2, "poor-seed10001", 400)))
    lines: list[str] = []
    state = halving_search.run_search(protocol, BC, out, tuned_root=None, trainer=trainer,
                                      log=lines.append)
    assert (2, "expert-seed10000", 400) not in trainer.calls
    assert trainer.calls.count((2, "poor-seed10000", 400)) == 1
    assert (2, "poor-seed10001", 400) in trainer.calls
    first, second = state["rungs"]
    assert {k: first["scores"]["2"][k] for k in ("value", "by_run", "diverged")} == {
        "value": 0.5, "by_run": {"expert-seed10000": 0.0, "poor-seed10000": 1.0},
        "diverged": ["expert-seed10000"]}
    assert first["promoted"] == [0, 2]
    assert {k: second["scores"]["2"][k] for k in ("value", "by_run", "diverged")} == {
        "value": 0.5, "by_run": {"expert-seed10000": 0.0, "poor-seed10000": 1.0},
        "diverged": ["expert-seed10000"]}
    chosen = state["selection"]["scores"]["2"]
    assert {k: chosen[k] for k in ("value", "fresh_value", "by_run", "diverged")} == {
        "value": 0.4375, "fresh_value": 0.375,
        "by_run": {"expert-seed10000": 0.0, "poor-seed10000": 1.0,
                   "expert-seed10001": 0.75, "poor-seed10001": 0.0},
        "diverged": ["expert-seed10000", "poor-seed10001"]}
    assert f"{BC}: rung 1/2 (200 env steps): trial 2 (3 of 3): 0.500 " \
        "(expert-seed10000 0.000, poor-seed10000 1.000)" in lines


# ----- the refusals, each naming the file -----------------------------------------------------
def _start(protocol: halving.HalvingProtocol, out: Path, method: str = BC) -> None:
    """Open a search and kill it at its first run: its state file is the new one."""
    with pytest.raises(KeyboardInterrupt):
        halving_search.run_search(protocol, method, out, tuned_root=None,
                                  trainer=Scripted({}, out, method,
                                                   interrupt=(0, "expert-seed10000", 200)),
                                  log=lambda line: None)


def test_a_method_not_in_the_protocol_is_refused(tmp_path: Path) -> None:
    path = _protocol_file(tmp_path)
    protocol = halving.load_halving_protocol(path)
    with pytest.raises(halving_search.HalvingStateError) as error:
        halving_search.run_search(protocol, "rail", tmp_path / "out", tuned_root=None,
                                  trainer=Scripted({}, tmp_path, "rail"))
    assert str(error.value) == f"{path}: no method 'rail' (it has ['{BC}'])"


def test_a_state_of_another_schema_is_refused_and_none_is_read_before_a_search(
        tmp_path: Path) -> None:
    assert halving_search.read_state(tmp_path, BC) is None
    path = tmp_path / BC / "halving.json"
    path.parent.mkdir()
    path.write_text('{"schema_version": 2}\n')
    with pytest.raises(halving_search.HalvingStateError) as error:
        halving_search.read_state(tmp_path, BC)
    assert str(error.value) == f"{path}: schema_version 2; this code reads 1"


def test_a_state_of_another_protocol_file_is_refused_naming_both(tmp_path: Path) -> None:
    first = halving.load_halving_protocol(_protocol_file(tmp_path / "a"))
    other = halving.load_halving_protocol(_protocol_file(tmp_path / "b", margin=0.05))
    out = tmp_path / "out"
    _start(first, out)
    with pytest.raises(halving_search.HalvingStateError) as error:
        halving_search.run_search(other, BC, out, tuned_root=None,
                                  trainer=Scripted({}, out, BC), log=lambda line: None)
    assert str(error.value) == (
        f"{out / BC / 'halving.json'}: this search was run under {first.path} (sha256 "
        f"{first.digest}), not {other.path} (sha256 {other.digest}); use another --out")


def test_a_state_whose_trials_are_not_the_protocols_draws_is_refused(tmp_path: Path) -> None:
    protocol = halving.load_halving_protocol(_protocol_file(tmp_path))
    out = tmp_path / "out"
    _start(protocol, out)
    path = out / BC / "halving.json"
    state = json.loads(path.read_text())
    state["trials"][1]["params"] = {"changed": 1}
    path.write_text(json.dumps(state))
    with pytest.raises(halving_search.HalvingStateError) as error:
        halving_search.run_search(protocol, BC, out, tuned_root=None,
                                  trainer=Scripted({}, out, BC), log=lambda line: None)
    assert str(error.value) == (f"{path}: its trials are not the configurations the protocol "
                                "draws now (the search space changed?); use another --out")


def test_a_search_another_process_holds_is_refused(tmp_path: Path) -> None:
    protocol = halving.load_halving_protocol(_protocol_file(tmp_path))
    out = tmp_path / "out"
    directory = out / BC
    directory.mkdir(parents=True)
    with (out / f".{BC}.lock").open("w") as held:  # the lock beside the search
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(halving_search.HalvingStateError) as error:
            halving_search.run_search(protocol, BC, out, tuned_root=None,
                                      trainer=Scripted({}, out, BC), log=lambda line: None)
    assert str(error.value) == f"{directory}: another process is running this search"
    assert not (directory / "halving.json").exists()
    _start(protocol, out)  # released: the next search opens
    assert halving_search.read_state(out, BC) is not None


# ----- the decision, its line, a run's auc ---------------------------------------------------
def test_a_tie_on_the_fresh_seed_keeps_the_reference() -> None:
    """+0.25 over both seeds (past the 0.03 margin) but exactly 0 on the fresh seed: no win
    the unseen seed shares, so the reference is kept."""
    selection = {"members": [0, 3], "scores": {"0": {"value": 0.25, "fresh_value": 0.25},
                                               "3": {"value": 0.5, "fresh_value": 0.25}}}
    decision = halving_search.decide(selection, 0.03)
    assert decision == {"decision": "reference kept", "adopted_trial": 0, "reference_trial": 0,
                        "challenger_trial": 3, "reference_value": 0.25,
                        "challenger_value": 0.5, "difference": 0.25, "margin": 0.03,
                        "fresh_seed_difference": 0.0}
    assert halving_search.describe_decision(decision) == (
        "reference kept: challenger (trial 3) 0.500 v reference 0.250 (difference +0.250, "
        "margin 0.03; on the fresh seed alone +0.000)")


def test_a_runs_auc_ignores_later_evaluations_and_needs_one_in_range() -> None:
    curve = [(0, 0.0), (100, 1.0), (200, 0.0)]
    assert halving_search.curve_auc(curve, 100) == 0.5
    assert halving_search.curve_auc([(0, 0.75)], 0) == 0.75  # offline: the one evaluation
    with pytest.raises(ValueError) as error:
        halving_search.curve_auc([(100, 0.5)], 50)
    assert str(error.value) == "no evaluation at or before env step 50"


# ----- when train_to trains ---------------------------------------------------------------------
@dataclasses.dataclass
class _Record:
    env_steps: int
    success_rate: float


@pytest.mark.parametrize(("state", "reached", "env_steps", "trains"), [
    ("pending", None, 200, True),  # nothing yet: train to the rung
    ("running", 100, 200, True),  # short of the rung
    ("running", 200, 200, False),  # already at this rung, short of the budget: skip
    ("running", 400, 400, True),  # at the budget, not done: finish it
    ("done", 400, 400, False),  # done
    ("done", 400, 200, False),  # done, asked for an earlier rung
])
def test_train_to_trains_only_a_run_short_of_the_rung_or_unfinished(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, state: str, reached: int | None,
        env_steps: int, trains: bool) -> None:
    """``train_run`` is called (quietly, with the command, stopping at the first record at
    or past the rung) only when the run is neither done nor already at a rung short of its
    budget; the curve returned is the one read after training, as (int, float) pairs."""
    import benchmark.run.directory
    import benchmark.run.train

    before = [] if reached is None else [_Record(s, 0.5) for s in range(0, reached + 1, 100)]
    after = [_Record(s, 0.25) for s in range(0, env_steps + 1, 100)]
    curves = {"now": before}
    calls: list[dict[str, Any]] = []

    def train_run(spec: Any, directory: Path, **kwargs: Any) -> None:
        calls.append({"spec": spec, "directory": directory, **kwargs})
        curves["now"] = after

    monkeypatch.setattr(benchmark.run.train, "train_run", train_run)
    monkeypatch.setattr(benchmark.run.directory, "read_curve",
                        lambda directory: list(curves["now"]))
    monkeypatch.setattr(benchmark.run.directory, "read_status",
                        lambda directory: {"state": state})
    spec = types.SimpleNamespace(budget_env_steps=400)
    curve = halving_search.train_to(spec, tmp_path, env_steps, COMMAND)
    if not trains:
        assert calls == []
        assert curve == [(r.env_steps, r.success_rate) for r in before]
        return
    assert curve == [(s, 0.25) for s in range(0, env_steps + 1, 100)]
    assert all(type(s) is int and type(v) is float for s, v in curve)
    (call,) = calls
    stop = call.pop("on_record")
    assert call == {"spec": spec, "directory": tmp_path, "progress": False, "command": COMMAND}
    assert [stop(_Record(s, 0.0)) for s in (env_steps - 100, env_steps, env_steps + 100)] == \
        [False, True, True]
