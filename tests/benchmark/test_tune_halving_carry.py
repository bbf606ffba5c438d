"""A halving search carried to another machine without its checkpoints
(benchmark/tune/halving_carry.py): stopped in time (``fits``), copied (state and run records
only), copied back onto a machine that never ran it, and continued. The carried runs are
trained again from env step 0 and must reproduce their recorded curves; the search then ends
exactly as the unbroken one. ``train_run`` is test_tune_halving_resume.py's stand-in (its
contract, no environment)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import pytest

from benchmark.core.evaluation import EvaluationRecord
from benchmark.run.directory import read_curve, read_status
from benchmark.run.train import NonFiniteLossError
from benchmark.study.pricing import MeasuredSpeeds
from benchmark.tune import halving_carry, halving_search
from tests.benchmark.test_tune_halving_resume import (
    StandInTraining,
    _curves,
    _protocol,
    _timeless,
)

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

METHOD = "ddpg-her-bc"


def _write_curve(directory: Path, points: list[tuple[int, float]]) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "curve.jsonl").write_text("".join(
        json.dumps(EvaluationRecord(s, v, 0.0, 0.0, 0.0, 10).to_dict()) + "\n"
        for s, v in points))


# ----- the carried curve ---------------------------------------------------------------------
def test_a_run_without_checkpoint_keeps_its_curve_once(tmp_path: Path) -> None:
    run = tmp_path / "run"
    _write_curve(run, [(0, 0.1), (100, 0.2)])
    original = (run / "curve.jsonl").read_bytes()
    assert halving_search.keep_carried_curve(run)
    assert (run / halving_search.CARRIED_CURVE_FILE).read_bytes() == original
    _write_curve(run, [(0, 0.1)])  # the retrained run's first record replaced the curve
    assert halving_search.keep_carried_curve(run)  # the original stays
    assert (run / halving_search.CARRIED_CURVE_FILE).read_bytes() == original


@pytest.mark.parametrize("case", ["checkpoint", "no curve", "empty curve"])
def test_a_run_with_a_checkpoint_or_no_records_carries_nothing(tmp_path: Path,
                                                               case: str) -> None:
    run = tmp_path / "run"
    run.mkdir()
    if case == "checkpoint":
        _write_curve(run, [(0, 0.1)])
        (run / "checkpoint.pt").write_bytes(b"state")
    elif case == "empty curve":
        (run / "curve.jsonl").write_text("\n")
    assert not halving_search.keep_carried_curve(run)
    assert not (run / halving_search.CARRIED_CURVE_FILE).exists()


CARRIED = [(0, 0.1), (100, 0.2), (200, 0.3)]


def _carrying(tmp_path: Path) -> Path:
    run = tmp_path / "run"
    _write_curve(run, CARRIED)
    halving_search.keep_carried_curve(run)
    return run


def _retrained(run: Path, points: list[tuple[int, float]], **changed: Any) -> int:
    """The run's curve replaced by a retrained one (``changed``: fields of its record at
    100 set otherwise), then checked."""
    _write_curve(run, points)
    if changed:
        records = [r.to_dict() for r in read_curve(run)]
        records[1].update(changed)
        (run / "curve.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return halving_search.check_carried_curve(run)


def test_a_retrained_run_that_reproduces_its_curve_drops_the_carried_file(
        tmp_path: Path) -> None:
    """Its timing may differ (another sitting); every other field matches."""
    run = _carrying(tmp_path)
    assert _retrained(run, [*CARRIED, (300, 0.9)], wall_s=123.0) == 3
    assert not (run / halving_search.CARRIED_CURVE_FILE).exists()
    assert halving_search.check_carried_curve(run) == 0  # nothing carried now


def test_a_retrained_run_short_of_its_carried_curve_keeps_the_rest_to_check(
        tmp_path: Path) -> None:
    """Killed on the way, the part retrained so far is checked and the file stays for the
    rest."""
    run = _carrying(tmp_path)
    assert _retrained(run, CARRIED[:2]) == 2
    assert (run / halving_search.CARRIED_CURVE_FILE).exists()
    assert _retrained(run, CARRIED) == 3
    assert not (run / halving_search.CARRIED_CURVE_FILE).exists()


@pytest.mark.parametrize(("curve", "changed", "at", "shown"), [
    ([(0, 0.1), (100, 0.25), (200, 0.3)], {}, 100, "success_rate 0.2 recorded, 0.25 now"),
    ([(0, 0.1), (200, 0.3)], {}, 100, "no evaluation there"),
    ([(0, 0.0), (100, 0.2), (200, 0.3)], {}, 0, "success_rate 0.1 recorded, 0.0 now"),
    (CARRIED, {"critic_loss": 0.5}, 100, "critic_loss None recorded, 0.5 now"),
    (CARRIED, {"mean_return": -3.0}, 100, "mean_return 0.0 recorded, -3.0 now"),
])
def test_a_retrained_run_that_differs_stops_the_search(
        tmp_path: Path, curve: Any, changed: Any, at: int, shown: str) -> None:
    run = _carrying(tmp_path)
    with pytest.raises(halving_search.CarriedRunMismatchError,
                       match=f"at env step {at}: {shown}"):
        _retrained(run, curve, **changed)
    assert (run / halving_search.CARRIED_CURVE_FILE).exists()  # the evidence stays


def test_a_bad_carried_file_is_named(tmp_path: Path) -> None:
    run = _carrying(tmp_path)
    (run / halving_search.CARRIED_CURVE_FILE).write_text('{"success_rate": 0}\n')
    with pytest.raises(halving_search.HalvingStateError,
                       match=r"curve\.carried\.jsonl:1: not an evaluation record"):
        halving_search.check_carried_curve(run)


class _Spec:
    budget_env_steps = 400


def test_train_carried_keeps_and_checks_only_a_run_it_trains(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A carried run already at the rung, or done, is read, not trained: nothing kept,
    checked or said. One it trains is checked and said to have reproduced."""
    run = tmp_path / "run"
    _write_curve(run, CARRIED)
    trained: list[int] = []

    def train_to(spec: Any, directory: Path, env_steps: int, command: Any = None) -> Any:
        if halving_search.trains(read_curve(directory), read_status(directory)["state"],
                                 env_steps, 400):
            trained.append(env_steps)
            _write_curve(directory, [*CARRIED, (300, 0.4)])
        return [(r.env_steps, r.success_rate) for r in read_curve(directory)]

    monkeypatch.setattr(halving_search, "train_to", train_to)
    lines: list[str] = []
    halving_search.train_carried(_Spec(), run, 200, log=lines.append)
    (run / "status.json").write_text('{"state": "done"}')
    halving_search.train_carried(_Spec(), run, 400, log=lines.append)
    assert trained == [] and lines == []
    assert not (run / halving_search.CARRIED_CURVE_FILE).exists()
    (run / "status.json").write_text('{"state": "running"}')
    halving_search.train_carried(_Spec(), run, 300, log=lines.append)
    assert trained == [300]
    assert lines == [f"{run}: trained again from env step 0 (carried without its "
                     "checkpoint): its 3 recorded evaluations reproduced"]


@pytest.mark.parametrize(("diverged_at", "raised"), [
    (100, halving_search.CarriedRunMismatchError),  # before the recorded curve's end
    (300, NonFiniteLossError),  # past it: the run's own divergence, scored as such
])
def test_a_carried_run_that_diverges_early_did_not_reproduce(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, diverged_at: int,
        raised: type[Exception]) -> None:
    run = tmp_path / "run"
    _write_curve(run, CARRIED)

    def train_to(spec: Any, directory: Path, env_steps: int, command: Any = None) -> Any:
        _write_curve(directory, [p for p in [*CARRIED, (300, 0.4)] if p[0] < diverged_at])
        raise NonFiniteLossError(f"critic_loss nan at env step {diverged_at}")

    monkeypatch.setattr(halving_search, "train_to", train_to)
    with pytest.raises(raised, match=f"nan at env step {diverged_at}"):
        halving_search.train_carried(_Spec(), run, 400)
    kept = (run / halving_search.CARRIED_CURVE_FILE).exists()
    assert kept == (raised is halving_search.CarriedRunMismatchError)


# ----- stopping in time ----------------------------------------------------------------------
class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_fits_until_prices_a_scoring_at_measured_speeds() -> None:
    """0.1 s an env step (one 1000-step run of 100 s), 30 s a bc run; 100 s to go."""
    speeds = MeasuredSpeeds()
    speeds.add("Push", METHOD, 1000, 100.0)
    speeds.add("Push", "bc", 0, 30.0)
    clock = Clock()
    deadline = clock() + 100
    online = halving_carry.fits_until(deadline, "Push", METHOD, speeds, "x", clock)
    offline = halving_carry.fits_until(deadline, "Push", "bc", speeds, "x", clock)
    assert online(1000, 2) and not online(1001, 2)  # 100 s fits, 100.1 s does not
    assert offline(0, 3) and not offline(0, 4)  # 90 s, 120 s
    assert online(0, 0) and offline(0, 0)  # nothing to train
    clock.now += 60
    assert online(400, 1) and not online(500, 1)  # 40 s left
    unmeasured = halving_carry.fits_until(clock(), "Push", "gail", speeds, "x", clock)
    assert unmeasured(10**9, 2)  # no speed to go by: let it start
    clock.now += 3600  # past the deadline: only a scoring with nothing to train starts
    assert online(0, 0) and offline(0, 0) and not online(1, 1) and not offline(0, 1)


def test_a_search_stops_before_a_scoring_that_does_not_fit(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``fits`` is asked with what the trial's runs would train: 100 env steps each at rung
    1, from their checkpoints at rung 2; told no, the search stops there, state written."""
    protocol = _protocol(tmp_path)
    monkeypatch.setattr("benchmark.run.train.train_run", StandInTraining(tmp_path / "out"))
    asked: list[tuple[int, int]] = []

    def fits(env_steps: int, runs: int) -> bool:
        asked.append((env_steps, runs))
        return len(asked) <= 6  # rung 1's six trials, not rung 2's first

    state = halving_search.run_search(protocol, METHOD, tmp_path / "out", tuned_root=None,
                                      log=lambda line: None, fits=fits)
    assert asked == [(200, 2)] * 6 + [(200, 2)]  # rung 2: 100 more env steps a run
    assert state["decision"] is None and len(state["rungs"][0]["scores"]) == 6
    assert state["rungs"][1]["members"] == [0, 1, 4] and state["rungs"][1]["scores"] == {}
    assert halving_search.read_state(tmp_path / "out", METHOD) == state


def test_what_a_trial_would_train_counts_from_a_checkpoint_or_from_zero(
        tmp_path: Path) -> None:
    protocol = _protocol(tmp_path)
    trial = halving_search.trial_dir(tmp_path, METHOD, 1)
    expert, poor = trial / "expert-seed10000", trial / "poor-seed10000"

    def to_train(env_steps: int) -> tuple[int, int]:
        return halving_search._to_train(protocol, METHOD, 1, tmp_path, 10000, env_steps,
                                        set())

    assert to_train(100) == (200, 2)  # neither started
    _write_curve(expert, [(0, 0.1), (100, 0.2)])
    _write_curve(poor, [(0, 0.1), (100, 0.2)])
    (expert / "checkpoint.pt").write_bytes(b"state")
    assert to_train(100) == (0, 0)  # both at the rung
    assert to_train(200) == (100 + 200, 2)  # from its checkpoint; carried, from 0
    assert halving_search._to_train(protocol, METHOD, 1, tmp_path, 10000, 200,
                                    {"poor-seed10000"}) == (100, 1)  # diverged: not trained
    (poor / "status.json").write_text('{"state": "done"}')
    assert to_train(400) == (300, 1)
    _write_curve(expert, [(0, 0.1), (400, 0.2)])  # at the budget, not yet said done
    assert to_train(400) == (0, 0)


# ----- carried across machines ---------------------------------------------------------------
def _search(protocol: Any, out: Path, monkeypatch: pytest.MonkeyPatch,
            fits: Any = None) -> tuple[dict[str, Any], StandInTraining, list[str]]:
    training = StandInTraining(out)
    monkeypatch.setattr("benchmark.run.train.train_run", training)
    lines: list[str] = []
    state = halving_search.run_search(protocol, METHOD, out, tuned_root=None,
                                      log=lines.append, fits=fits)
    return state, training, lines


def _stop_after(scorings: int) -> Any:
    asked: list[int] = []

    def fits(env_steps: int, runs: int) -> bool:
        asked.append(env_steps)
        return len(asked) <= scorings

    return fits


def test_a_search_carried_without_checkpoints_ends_as_the_unbroken_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Stopped in rung 2 (its first trial scored), snapshotted, put onto a new machine and
    continued: rung 2's carried runs are trained again from 0 (reproducing their rung-1
    curves), and the runs, curves and state are the unbroken search's."""
    protocol = _protocol(tmp_path)
    whole, _, _ = _search(protocol, tmp_path / "a", monkeypatch)

    first, _, _ = _search(protocol, tmp_path / "b", monkeypatch, fits=_stop_after(7))
    assert first["decision"] is None and sorted(first["rungs"][1]["scores"]) == ["0"]
    committed = tmp_path / "committed"
    assert halving_carry.snapshot_search(tmp_path / "b", METHOD, committed) == \
        committed / METHOD
    assert not list(committed.rglob("checkpoint.pt"))
    new_machine = tmp_path / "c"
    halving_carry.snapshot_search(committed, METHOD, new_machine)

    resumed, training, lines = _search(protocol, new_machine, monkeypatch)
    # Rung 2's other two trials (1, 4) were carried at rung 1: trained again from 0.
    assert [start for start in training.starts[:4]] == [
        (f"{METHOD}/trial-0001/expert-seed10000", 0), (f"{METHOD}/trial-0001/poor-seed10000", 0),
        (f"{METHOD}/trial-0004/expert-seed10000", 0), (f"{METHOD}/trial-0004/poor-seed10000", 0)]
    assert sum("its 2 recorded evaluations reproduced" in line for line in lines) == 4
    assert not list(new_machine.rglob(halving_search.CARRIED_CURVE_FILE))
    assert _curves(new_machine) == _curves(tmp_path / "a")
    assert _timeless(resumed) == _timeless(whole)


def test_a_carried_run_that_trains_differently_stops_the_search(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A carried record that the retrained run does not reproduce (here planted: the
    record of another machine) stops the search before it scores the trial."""
    protocol = _protocol(tmp_path)
    _search(protocol, tmp_path / "b", monkeypatch, fits=_stop_after(6))
    halving_carry.snapshot_search(tmp_path / "b", METHOD, tmp_path / "c")
    victim = tmp_path / "c" / METHOD / "trial-0001" / "poor-seed10000"
    records = [r.to_dict() for r in read_curve(victim)]
    records[1]["success_rate"] += 0.5
    (victim / "curve.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    with pytest.raises(halving_search.CarriedRunMismatchError, match="at env step 100"):
        _search(protocol, tmp_path / "c", monkeypatch)
    state = halving_search.read_state(tmp_path / "c", METHOD)
    assert sorted(state["rungs"][1]["scores"]) == ["0"]  # trial 1 not scored
    assert (victim / halving_search.CARRIED_CURVE_FILE).exists()


# ----- the snapshot --------------------------------------------------------------------------
def _stopped_search(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, scorings: int,
                    name: str = "live") -> Path:
    _search(_protocol(tmp_path), tmp_path / name, monkeypatch, fits=_stop_after(scorings))
    return tmp_path / name


def test_a_snapshot_holds_the_state_and_run_records_only(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    live = _stopped_search(tmp_path, monkeypatch, 6)
    run = live / METHOD / "trial-0000" / "expert-seed10000"
    (run / "progress.json").write_text("{}")
    (run / "run.json").write_text("{}")  # the stand-in writes none
    (run / halving_search.CARRIED_CURVE_FILE).write_text("\n")
    (run / "policies").mkdir()
    (run / "policies" / "final.pt").write_bytes(b"policy")
    (live / METHOD / "decided-Push-ddpg-her-bc.toml").write_text("x = 1\n")
    copy = halving_carry.snapshot_search(live, METHOD, tmp_path / "copy")
    names = {p.relative_to(copy).as_posix() for p in copy.rglob("*") if p.is_file()}
    assert names == {"halving.json", "decided-Push-ddpg-her-bc.toml"} | {
        f"trial-{k:04d}/{level}-seed10000/{file}" for k in range(6)
        for level in ("expert", "poor") for file in ("curve.jsonl", "status.json")} | {
        f"trial-0000/expert-seed10000/{file}"
        for file in ("run.json", halving_search.CARRIED_CURVE_FILE)}
    assert (copy / "halving.json").read_bytes() == (live / METHOD / "halving.json").read_bytes()
    # Beside it no staging nor old copy, only the search's lock.
    assert [p.name for p in tmp_path.joinpath("copy").iterdir() if p.name.startswith(".")] \
        == [f".{METHOD}.lock"]


def test_a_snapshot_replaces_an_older_copy_and_refuses_to_go_back(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    early = _stopped_search(tmp_path, monkeypatch, 5, "early")  # one score behind
    late = _stopped_search(tmp_path, monkeypatch, 6, "late")
    copy = tmp_path / "copy"
    halving_carry.snapshot_search(early, METHOD, copy)
    (copy / METHOD / "stray.txt").write_text("from the old copy")
    halving_carry.snapshot_search(late, METHOD, copy)
    assert halving_search.read_state(copy, METHOD) == halving_search.read_state(late, METHOD)
    assert not (copy / METHOD / "stray.txt").exists()
    with pytest.raises(halving_search.HalvingStateError,
                       match=r"as far along or further \(6 scores\) than .*early.* \(5\) "
                             r"and not the same: copying would lose its progress$"):
        halving_carry.snapshot_search(early, METHOD, copy)
    # Onto the live search it came from (as far along, with checkpoints): left as it is.
    assert halving_carry.snapshot_search(copy, METHOD, late) is None
    assert list((late / METHOD).rglob("checkpoint.pt"))


def test_a_snapshot_is_refused_without_a_search_into_itself_or_while_it_runs(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(halving_search.HalvingStateError,
                       match=r"none/ddpg-her-bc: no search of ddpg-her-bc to copy \(no "
                             r"halving\.json\)$"):
        halving_carry.snapshot_search(tmp_path / "none", METHOD, tmp_path / "copy")
    assert not (tmp_path / "none").exists()
    live = _stopped_search(tmp_path, monkeypatch, 1)
    with pytest.raises(halving_search.HalvingStateError,
                       match=r"the snapshot's source and destination are one folder$"):
        halving_carry.snapshot_search(live, METHOD, live)
    with halving_search.search_lock(live / METHOD), pytest.raises(
            halving_search.HalvingStateError, match="another process is running"):
        halving_carry.snapshot_search(live, METHOD, tmp_path / "copy")
    assert not (tmp_path / "copy" / METHOD).exists()


def test_the_command_copies_every_search_under_runs(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from benchmark.cli import tune

    live = _stopped_search(tmp_path, monkeypatch, 2)
    protocol = tmp_path / "tuning.toml"
    assert tune.main(["halving-snapshot", "--protocol", str(protocol), "--runs", str(live),
                      "--to", str(tmp_path / "copy")]) == 0
    assert capsys.readouterr().out == (f"{METHOD}: copied to {tmp_path / 'copy' / METHOD} "
                                       "(9 files, 2 scores, undecided)\n")
    assert tune.main(["halving-snapshot", "--protocol", str(protocol), "--runs",
                      str(tmp_path / "empty"), "--to", str(tmp_path / "copy")]) == 2
    assert "no search to copy" in capsys.readouterr().err


def test_a_snapshot_onto_the_same_state_leaves_it_and_onto_another_protocol_refuses(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same state (a decided bc search has no checkpoints, but kept policies): nothing
    copied, nothing lost. A state of another protocol file: refused."""
    live = _stopped_search(tmp_path, monkeypatch, 4)
    copy = tmp_path / "copy"
    halving_carry.snapshot_search(live, METHOD, copy)
    for path in (live / METHOD).rglob("checkpoint.pt"):
        path.unlink()
    kept = live / METHOD / "trial-0000" / "expert-seed10000" / "policies" / "final.pt"
    kept.parent.mkdir()
    kept.write_bytes(b"policy")
    assert halving_carry.snapshot_search(copy, METHOD, live) is None
    assert kept.read_bytes() == b"policy"
    state = json.loads((copy / METHOD / "halving.json").read_text())
    state["protocol"]["sha256_12"] = "0" * 12
    (copy / METHOD / "halving.json").write_text(json.dumps(state))
    with pytest.raises(halving_search.HalvingStateError,
                       match=r"another protocol file \(sha256 000000000000, not \w{12}\): "
                             r"copy to another folder$"):
        halving_carry.snapshot_search(live, METHOD, copy)


def test_progress_counts_every_score_and_the_decision() -> None:
    state = {"rungs": [{"scores": {"0": 1, "1": 1, "2": 1}}, {"scores": {"0": 1, "2": 1}}],
             "selection": {"scores": {"0": 1, "2": 1}}, "decision": None}
    assert halving_carry.progress(state) == 3 + 2 + 2
    assert halving_carry.progress({**state, "decision": {"decision": "x"}}) == 8


def test_a_snapshot_onto_another_state_as_far_along_is_refused(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two states with as many scores that differ went apart: neither is copied over the
    other."""
    live = _stopped_search(tmp_path, monkeypatch, 4)
    copy = tmp_path / "copy"
    halving_carry.snapshot_search(live, METHOD, copy)
    state = json.loads((copy / METHOD / "halving.json").read_text())
    state["rungs"][0]["scores"]["0"]["value"] += 0.5
    (copy / METHOD / "halving.json").write_text(json.dumps(state))
    with pytest.raises(halving_search.HalvingStateError, match=r"as far along or further"):
        halving_carry.snapshot_search(live, METHOD, copy)
    assert json.loads((copy / METHOD / "halving.json").read_text()) == state


def test_a_failed_swap_puts_the_old_copy_back_and_leaves_no_staging(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    early = _stopped_search(tmp_path, monkeypatch, 3, "early")
    late = _stopped_search(tmp_path, monkeypatch, 5, "late")
    copy = tmp_path / "copy"
    halving_carry.snapshot_search(early, METHOD, copy)
    (late / METHOD / ".halving.json.a1b2c3d4.tmp").write_text("a killed writer's")
    before = halving_search.read_state(copy, METHOD)
    rename = Path.rename

    def failing(self: Path, target: Path) -> Path:
        if self.name.startswith(f".{METHOD}.") and ".old." not in self.name:
            raise OSError("no room")  # the staged copy cannot take the folder's place
        return rename(self, target)

    monkeypatch.setattr(Path, "rename", failing)
    with pytest.raises(OSError, match="no room"):
        halving_carry.snapshot_search(late, METHOD, copy)
    monkeypatch.setattr(Path, "rename", rename)
    assert halving_search.read_state(copy, METHOD) == before
    assert sorted(p.name for p in copy.iterdir()) == [f".{METHOD}.lock", METHOD]
    halving_carry.snapshot_search(late, METHOD, copy)
    assert not [p for p in (copy / METHOD).iterdir() if p.name.startswith(".")]
