"""``train_run`` (benchmark/run/train.py) on a stub method that trains nothing: it walks 100
env steps a cycle, evaluates at every ``every_env_steps`` and at the budget, hands the
recorder its progress, policies and records as the real evaluator does, checkpoints after
each evaluation and resumes from the checkpoint, and can be killed at a given env step, so
every file the run writes can be checked exactly, in process and in well under a second:

- run.json (spec, config, provenance, segments, kept policies), curve.jsonl and status.json
  of a fresh, a stopped, a resumed, a failed and an interrupted run;
- a resumed run's segments and the line it prints; the records after its checkpoint
  replaced, the policies kept after it dropped and kept again;
- what the method is handed (env factory, demonstrations, budget, seed, config, evaluation
  protocol, checkpointer) and the progress bar it moves (a stand-in for tqdm);
- the progress file between evaluations, on a fake clock.

The provenance is a stand-in too (commits ``c1``, ``c2``... one per segment), so run.json is
known to the byte."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any, ClassVar

import pytest
import torch

import tasks
from benchmark.common import provenance
from benchmark.core.config import config_to_dict
from benchmark.core.evaluation import EvaluationConfig, EvaluationRecord
from benchmark.core.training import announce_resume
from benchmark.methods import registry
from benchmark.run import train
from benchmark.run.checkpoint import CheckpointError
from benchmark.run.directory import PROGRESS_FILE, read_curve
from benchmark.run.spec import RunSpec, config_digest
from benchmark.run.train import NonFiniteLossError, RunResult, UncommittedCodeError, train_run


@dataclasses.dataclass(frozen=True)
class StubConfig:
    width: int = 8


class Policy:
    """An exportable test policy: its payload says at which env step and in which segment
    (call of train) it was made."""

    def __init__(self, env_steps: int, segment: int) -> None:
        self.env_steps = env_steps
        self.segment = segment

    def __call__(self, obs: Any) -> Any:
        return None

    def export(self) -> dict[str, Any]:
        return {"weights": torch.tensor([float(self.env_steps), float(self.segment)])}


class Opaque:
    """A test policy without ``export()``: nothing to keep."""

    def __call__(self, obs: Any) -> Any:
        return None


class Stub:
    """Trains nothing (see the module docstring). ``kill``: (env steps, "kept", "before
    save" or "after save", the exception) raised at that evaluation, after its policy is
    handed over, after its record or after its checkpoint; ``checkpoint_first``: checkpoint
    at env step 0 before the first evaluation too; ``nan_at``: the env steps
    whose record has a NaN loss; ``ignore_stop``: train on though the recorder asks to
    stop; ``returns``: what train returns instead of its records; ``on_cycle``: called with
    the env steps of each cycle before the progress hook hears of them; ``at_start``: called
    as train begins, before it loads its checkpoint."""

    config_type = StubConfig
    uses_demos = False
    supports_checkpointing = True

    def __init__(self) -> None:
        self.calls: list[dict[str, Any]] = []
        self.kill: tuple[int, str, BaseException] | None = None
        self.nan_at: int | None = None
        self.ignore_stop = False
        self.returns: list[EvaluationRecord] | None = None
        self.exportable = True
        self.checkpoint_first = False
        self.on_cycle: Callable[[int], None] | None = None
        self.at_start: Callable[[], None] | None = None

    def _record(self, env_steps: int, budget: int) -> EvaluationRecord:
        loss = math.nan if env_steps == self.nan_at else 0.5
        return EvaluationRecord(env_steps=env_steps, success_rate=min(env_steps / budget, 1.0),
                                mean_return=-1.0, mean_final_distance=0.1,
                                wall_s=env_steps / 100, episodes=2,
                                diagnostics={"loss": loss, "segment": float(len(self.calls))})

    def _maybe_kill(self, env_steps: int, when: str) -> None:
        if self.kill is not None and self.kill[:2] == (env_steps, when):
            raise self.kill[2]

    def train(self, env_factory: Any, demos: Any, budget_env_steps: int, seed: int,
              config: Any = None, **kwargs: Any) -> list[EvaluationRecord]:
        evaluation, recorder = kwargs.pop("evaluation"), kwargs.pop("recorder")
        checkpointer = kwargs.get("checkpointer")
        self.calls.append({
            "env_factory": env_factory, "demos": demos, "budget": budget_env_steps,
            "seed": seed, "config": config, "evaluation": evaluation, "kwargs": sorted(kwargs),
            "checkpointer": None if checkpointer is None else (
                checkpointer.path, checkpointer.run_id, checkpointer.config_digest,
                checkpointer.every_s, checkpointer.on_save),
            "threads": torch.get_num_threads()})
        if self.at_start is not None:
            self.at_start()
        state = checkpointer.load() if checkpointer is not None else None
        if state is None:
            env_steps, records, due = 0, [], True
            if self.checkpoint_first and checkpointer is not None:
                checkpointer.save({"env_steps": 0, "records": [], "due": True})
        else:
            env_steps = state["env_steps"]
            records = [EvaluationRecord.from_dict(row) for row in state["records"]]
            announce_resume(recorder, env_steps, env_steps / 100)
            due = state.get("due", False)
        while True:
            if due:
                final = env_steps >= budget_env_steps
                records.append(self._record(env_steps, budget_env_steps))
                recorder.keep_policy(env_steps, Policy(env_steps, len(self.calls))
                                     if self.exportable else Opaque(), final)
                self._maybe_kill(env_steps, "kept")
                stop = recorder(records[-1])
                self._maybe_kill(env_steps, "before save")
                if checkpointer is not None:
                    checkpointer.save({"env_steps": env_steps,
                                       "records": [r.to_dict() for r in records]})
                self._maybe_kill(env_steps, "after save")
                if final or (stop and not self.ignore_stop):
                    return records if self.returns is None else self.returns
            env_steps += 100
            if self.on_cycle is not None:
                self.on_cycle(env_steps)
            recorder.progress(env_steps)
            due = env_steps % evaluation.every_env_steps == 0 or env_steps >= budget_env_steps


class StubOnce(Stub):
    """The stub as a method without checkpoints: a rerun starts again from env step 0."""

    supports_checkpointing = False


class StubDemos(Stub):
    uses_demos = True


class Bar:
    """Stands in for tqdm: logs what the run shows (``events``, shared by the class)."""

    events: ClassVar[list[tuple[Any, ...]]] = []

    def __init__(self, **kwargs: Any) -> None:
        self.n = kwargs["initial"]
        Bar.events.append(("open", kwargs))

    def update(self, steps: int) -> None:
        self.n += steps
        Bar.events.append(("update", steps))

    def set_postfix(self, **kwargs: Any) -> None:
        Bar.events.append(("postfix", kwargs))

    def refresh(self) -> None:
        Bar.events.append(("refresh", self.n))

    def close(self) -> None:
        Bar.events.append(("close", self.n))

    @staticmethod
    def write(text: str) -> None:
        Bar.events.append(("write", text))


@pytest.fixture
def stub(monkeypatch: pytest.MonkeyPatch) -> Iterator[Stub]:
    """``stub`` (and ``stub-once``, ``stub-demos``) in a throwaway copy of the registry; the
    provenance of segment k says commit ``ck``; the bar is :class:`Bar`; demonstrations are
    ``("demos", level, progress)`` with quality ``{"level": level}``; no progress file (its
    tests set the time between writes); torch at 3 threads."""
    registry.method_names()
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    method = Stub()
    registry.register_method("stub")(method)
    registry.register_method("stub-once")(StubOnce())
    registry.register_method("stub-demos")(StubDemos())
    commits = iter(range(1, 100))
    monkeypatch.setattr(provenance, "collect", lambda command=None: {
        "git": {"commit": f"c{next(commits)}", "dirty": False}, "command": command})
    monkeypatch.setattr(provenance, "uncommitted_code", lambda: [])
    monkeypatch.setattr(train, "tqdm", Bar)
    monkeypatch.setattr(train, "PROGRESS_EVERY_S", 1e9)  # no progress file unless asked
    monkeypatch.setattr(Bar, "events", [])
    monkeypatch.setattr(train, "load_demos", lambda spec, progress=False: (
        ("demos", spec.demo_level, progress), {"level": spec.demo_level}))
    threads = torch.get_num_threads()
    torch.set_num_threads(3)
    yield method
    torch.set_num_threads(threads)


def _spec(method: str = "stub", budget: int = 300, **changes: Any) -> RunSpec:
    return RunSpec(**{"method": method, "task": "Reach", "seed": 3, "budget_env_steps": budget,
                      "eval_every_env_steps": 100, "eval_episodes": 2,
                      "config_overrides": {"width": 16}, **changes})


def _read(directory: Path, name: str) -> Any:
    return json.loads((directory / name).read_text())


def _curve_text(records: list[EvaluationRecord]) -> str:
    return "".join(json.dumps(r.to_dict(), sort_keys=True) + "\n" for r in records)


def _segment(commit: int, from_env_steps: int = 0, resumed: int | None = None,
             command: Any = None) -> dict[str, Any]:
    return {"provenance": {"git": {"commit": f"c{commit}", "dirty": False}, "command": command},
            "from_env_steps": from_env_steps, "from_wall_s": from_env_steps / 100,
            "resumed_from_env_steps": resumed}


def _policy(directory: Path, label: str, at: int | None, env_steps: int) -> dict[str, Any]:
    data = (directory / "policies" / f"{label}.pt").read_bytes()
    return {"label": label, "at": at, "env_steps": env_steps, "file": f"policies/{label}.pt",
            "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def _steps(records: list[EvaluationRecord]) -> list[tuple[int, float]]:
    """Each record's env steps and the segment (the call of train) that made it."""
    return [(r.env_steps, r.diagnostics["segment"]) for r in records]


# ----- a run from start to end ---------------------------------------------------------------
def test_a_run_writes_its_record_curve_and_status(stub: Stub, tmp_path: Path) -> None:
    spec = _spec(eval_final_episodes=5)
    saves: list[int] = []

    def on_checkpoint() -> None:
        saves.append(len(read_curve(tmp_path / "run")))

    result = train_run(spec, tmp_path / "run", command=["railbench", "train"],
                       keep_policies_at=(100,), checkpoint_every_s=7,
                       on_checkpoint=on_checkpoint)
    directory = tmp_path / "run"
    records = read_curve(directory)
    assert _steps(records) == [(0, 1.0), (100, 1.0), (200, 1.0), (300, 1.0)]
    assert result == RunResult(directory, records, None, already_done=False)
    assert (directory / "curve.jsonl").read_text() == _curve_text(records)
    config = spec.method_config()
    assert _read(directory, "run.json") == {
        "schema_version": 3, "run_id": spec.run_id, "spec": spec.to_dict(),
        "method_config": config_to_dict(config), "demonstrations": {"level": None},
        "provenance": _segment(1, command=["railbench", "train"])["provenance"],
        "segments": [_segment(1, command=["railbench", "train"])],
        "policies": [_policy(directory, "100", 100, 100), _policy(directory, "final", None, 300)]}
    assert _read(directory, "status.json") == {"state": "done", "env_steps": 300, "wall_s": 3.0,
                                               "success_rate": 1.0, "resumable": True}
    assert saves == [1, 2, 3, 4]  # after each checkpoint, with its record written
    assert sorted(p.name for p in directory.iterdir()) == [
        "checkpoint.pt", "curve.jsonl", "policies", "run.json", "status.json"]
    (call,) = stub.calls
    assert isinstance(call["env_factory"], tasks.EnvFactory)
    assert call["env_factory"].task == "Reach"
    assert (call["demos"], call["budget"], call["seed"], call["config"]) == (
        ("demos", None, True), 300, 3, config)
    assert config.width == 16
    assert call["evaluation"] == EvaluationConfig(every_env_steps=100, episodes=2,
                                                  final_episodes=5)
    assert call["kwargs"] == ["checkpointer"]
    assert call["checkpointer"] == (directory / "checkpoint.pt", spec.run_id,
                                    config_digest(config_to_dict(config)), 7.0, on_checkpoint)
    assert call["threads"] == 1 and torch.get_num_threads() == 1


def test_the_kept_policy_files_hold_their_run_and_env_steps(stub: Stub, tmp_path: Path) -> None:
    spec = _spec(budget=250)
    train_run(spec, tmp_path, keep_policies_at=(200, 100, 100, 5000))
    assert [(p["label"], p["at"], p["env_steps"]) for p in _read(tmp_path, "run.json")[
        "policies"]] == [("100", 100, 100), ("200", 200, 200), ("final", None, 300)]
    for label, env_steps in (("100", 100), ("200", 200), ("final", 300)):
        saved = torch.load(tmp_path / "policies" / f"{label}.pt", weights_only=True)
        assert saved.pop("weights").tolist() == [float(env_steps), 1.0]
        assert {k: v for k, v in saved.items() if k not in ("format", "version")} == {
            "task": "Reach", "method": "stub", "demo_level": None, "seed": 3,
            "run_id": spec.run_id, "env_steps": env_steps, "label": label}
    demos = _spec(method="stub-demos", demo_level="expert", seed=5)
    train_run(demos, tmp_path / "demos", keep_policies_at=())
    saved = torch.load(tmp_path / "demos" / "policies" / "final.pt", weights_only=True)
    assert (saved["method"], saved["demo_level"], saved["seed"], saved["run_id"]) == (
        "stub-demos", "expert", 5, demos.run_id)


def test_a_run_over_its_budget_shows_the_budget_and_records_the_steps(
        stub: Stub, tmp_path: Path) -> None:
    """250 env steps in cycles of 100: the last evaluation is at 300; the bar stops at 250."""
    result = train_run(_spec(budget=250), tmp_path, progress=False, keep_policies_at=())
    assert [r.env_steps for r in result.records] == [0, 100, 200, 300]
    assert _read(tmp_path, "status.json") == {"state": "done", "env_steps": 300, "wall_s": 3.0,
                                              "success_rate": 1.0, "resumable": True}
    open_, *moves = Bar.events
    assert open_ == ("open", {"total": 250, "disable": True, "unit": "step", "initial": 0,
                              "desc": "stub Reach s3"})
    assert moves == [
        ("postfix", {"success": "0.00"}), ("refresh", 0),
        ("update", 100), ("postfix", {"success": "0.40"}), ("refresh", 100),
        ("update", 100), ("postfix", {"success": "0.80"}), ("refresh", 200),
        ("update", 50), ("postfix", {"success": "1.00"}), ("refresh", 250),
        ("close", 250)]


def test_the_bar_names_the_demo_level_and_starts_where_the_curve_ends(
        stub: Stub, tmp_path: Path) -> None:
    spec = _spec(method="stub-demos", demo_level="expert", budget=400)
    train_run(spec, tmp_path, on_record=lambda r: r.env_steps >= 200)
    assert Bar.events[0] == ("open", {"total": 400, "disable": False, "unit": "step",
                                      "initial": 0, "desc": "stub-demos Reach expert s3"})
    Bar.events.clear()
    train_run(spec, tmp_path, progress=False)
    assert Bar.events[0] == ("open", {"total": 400, "disable": True, "unit": "step",
                                      "initial": 200, "desc": "stub-demos Reach expert s3"})
    assert _read(tmp_path, "run.json")["demonstrations"] == {"level": "expert"}


def test_a_demo_method_is_handed_the_demonstrations_loaded_for_its_spec(
        stub: Stub, tmp_path: Path) -> None:
    demos = registry.get_method("stub-demos")
    train_run(_spec(method="stub-demos", demo_level="poor"), tmp_path / "a", progress=False)
    train_run(_spec(method="stub-demos", demo_level="poor"), tmp_path / "b")
    assert [call["demos"] for call in demos.calls] == [("demos", "poor", False),
                                                       ("demos", "poor", True)]


# ----- done, refused -------------------------------------------------------------------------
def test_a_done_run_is_returned_as_it_is_without_training(
        stub: Stub, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    spec = _spec()
    train_run(spec, tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    (tmp_path / ".status.json.k3j2").write_text("half")
    monkeypatch.setattr(provenance, "uncommitted_code", lambda: ["benchmark/core/ddpg.py"])
    monkeypatch.delenv(train.ALLOW_DIRTY_ENV, raising=False)
    again = train_run(spec, tmp_path)
    assert again == RunResult(tmp_path, read_curve(tmp_path), None, already_done=True)
    assert len(again.records) == 4 and len(stub.calls) == 1
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


def test_another_runs_directory_is_refused_naming_what_differs(stub: Stub, tmp_path: Path) -> None:
    train_run(_spec(), tmp_path)
    before = (tmp_path / "run.json").read_bytes()
    with pytest.raises(ValueError) as error:
        train_run(_spec(seed=4, budget=500), tmp_path)
    assert str(error.value) == (f"{tmp_path} holds another run (differs in budget_env_steps, "
                                "seed); use another --out")
    with pytest.raises(ValueError, match=r"differs in config_overrides\)"):
        train_run(_spec(config_overrides={"width": 4}), tmp_path)
    assert (tmp_path / "run.json").read_bytes() == before and len(stub.calls) == 1


def test_uncommitted_code_is_refused_before_anything_is_written(
        stub: Stub, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(provenance, "uncommitted_code", lambda: ["tasks/x.py"])
    monkeypatch.delenv(train.ALLOW_DIRTY_ENV, raising=False)
    with pytest.raises(UncommittedCodeError, match=r"\(tasks/x\.py\)"):
        train_run(_spec(), tmp_path / "run")
    assert not (tmp_path / "run").exists() and stub.calls == []
    assert not train_run(_spec(), tmp_path / "run", allow_dirty=True).already_done
    monkeypatch.setenv(train.ALLOW_DIRTY_ENV, "1")
    with pytest.raises(UncommittedCodeError):
        train_run(_spec(), tmp_path / "other", allow_dirty=False)


def test_a_checkpoint_of_another_run_is_refused_before_anything_is_recorded(
        stub: Stub, tmp_path: Path) -> None:
    train_run(_spec(), tmp_path / "a", progress=False)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "checkpoint.pt").write_bytes((tmp_path / "a" / "checkpoint.pt").read_bytes())
    with pytest.raises(CheckpointError, match="not of this run"):
        train_run(_spec(seed=4), tmp_path / "b", progress=False)
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["checkpoint.pt"]


# ----- stopping ------------------------------------------------------------------------------
def test_a_run_stopped_on_request_stays_running_and_resumable(stub: Stub, tmp_path: Path) -> None:
    seen: list[int] = []
    result = train_run(_spec(), tmp_path, on_record=lambda r: seen.append(r.env_steps)
                       or r.env_steps >= 100)
    assert seen == [0, 100]
    assert result == RunResult(tmp_path, read_curve(tmp_path), None, already_done=False,
                               stopped_early=True)
    assert _read(tmp_path, "status.json") == {"state": "running", "env_steps": 100,
                                              "wall_s": 1.0, "success_rate": 100 / 300}


def test_a_stop_asked_at_the_budget_or_ignored_is_a_done_run(stub: Stub, tmp_path: Path) -> None:
    last = train_run(_spec(), tmp_path / "last", on_record=lambda r: r.env_steps >= 300)
    assert not last.stopped_early and _read(tmp_path / "last", "status.json")["state"] == "done"
    stub.ignore_stop = True
    once = train_run(_spec(), tmp_path / "once", on_record=lambda r: r.env_steps == 100)
    assert not once.stopped_early and [r.env_steps for r in once.records] == [0, 100, 200, 300]
    assert _read(tmp_path / "once", "status.json")["state"] == "done"


def test_a_run_whose_method_returns_no_records_is_done_at_step_0(stub: Stub,
                                                                tmp_path: Path) -> None:
    stub.returns = []
    result = train_run(_spec(), tmp_path, on_record=lambda r: r.env_steps >= 300)
    assert not result.stopped_early
    assert _read(tmp_path, "status.json") == {"state": "done", "env_steps": 0, "wall_s": 0.0,
                                              "success_rate": None, "resumable": True}


# ----- failed, interrupted -------------------------------------------------------------------
@pytest.mark.parametrize("error, status", [
    (RuntimeError("boom"), {"state": "failed", "reason": "RuntimeError: boom",
                            "env_steps": 200}),
    (KeyboardInterrupt(), {"state": "interrupted", "env_steps": 200}),
    (SystemExit(3), {"state": "interrupted", "env_steps": 200}),
])
def test_a_failed_or_interrupted_run_says_so_at_its_last_record(
        stub: Stub, tmp_path: Path, error: BaseException, status: dict[str, Any]) -> None:
    stub.kill = (200, "after save", error)
    with pytest.raises(type(error)):
        train_run(_spec(), tmp_path)
    assert _read(tmp_path, "status.json") == status
    assert Bar.events[-1] == ("close", 200)


@pytest.mark.parametrize("error, status", [
    (OSError("disk"), {"state": "failed", "reason": "OSError: disk", "env_steps": 0}),
    (KeyboardInterrupt(), {"state": "interrupted", "env_steps": 0})])
def test_a_run_that_dies_before_its_first_record_says_env_step_0(
        stub: Stub, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: BaseException,
        status: dict[str, Any]) -> None:
    def die(*args: Any, **kwargs: Any) -> list[EvaluationRecord]:
        raise error

    monkeypatch.setattr(stub, "train", die)
    with pytest.raises(type(error)):
        train_run(_spec(), tmp_path)
    assert _read(tmp_path, "status.json") == status
    assert not (tmp_path / "curve.jsonl").exists()


def test_a_non_finite_loss_fails_the_run_before_its_record_is_written(
        stub: Stub, tmp_path: Path) -> None:
    stub.nan_at = 200
    with pytest.raises(NonFiniteLossError):
        train_run(_spec(), tmp_path)
    assert [r.env_steps for r in read_curve(tmp_path)] == [0, 100]
    assert _read(tmp_path, "status.json") == {
        "state": "failed", "reason": "NonFiniteLossError: non-finite loss at env step 200",
        "env_steps": 100}


# ----- resumed -------------------------------------------------------------------------------
def _age_checkpoint(directory: Path, seconds: float) -> None:
    then = time.time() - seconds
    os.utime(directory / "checkpoint.pt", (then, then))


def test_a_resumed_run_records_its_segment_and_says_where_it_resumed(
        stub: Stub, tmp_path: Path) -> None:
    spec = _spec(budget=400)
    directory = tmp_path / "seed3-400"
    first = train_run(spec, directory, on_record=lambda r: r.env_steps >= 200)
    assert first.stopped_early and first.resumed_from_env_steps is None
    _age_checkpoint(directory, 600)
    Bar.events.clear()
    seen: list[int] = []
    at_start: list[Any] = []
    stub.at_start = lambda: at_start.append(_read(directory, "run.json")["segments"])
    second = train_run(spec, directory, on_record=lambda r: seen.append(r.env_steps))
    # Before the method says where it resumed, the new segment starts at the last record.
    assert at_start == [[_segment(1), _segment(2, 200)]]
    assert seen == [300, 400]
    assert second == RunResult(directory, read_curve(directory), 200, already_done=False)
    assert _steps(second.records) == [(0, 1.0), (100, 1.0), (200, 1.0), (300, 2.0), (400, 2.0)]
    recorded = _read(directory, "run.json")
    assert recorded["segments"] == [_segment(1), _segment(2, 200, resumed=200)]
    assert recorded["provenance"] == _segment(1)["provenance"]
    assert Bar.events[:4] == [
        ("open", {"total": 400, "disable": False, "unit": "step", "initial": 200,
                  "desc": "stub Reach s3"}),
        ("write", "resuming seed3-400: segment 2, from env step 200, checkpoint written 10 "
                  "min ago"),
        ("refresh", 200), ("update", 100)]
    # A third start of a done run is no segment.
    assert train_run(spec, directory).already_done
    assert len(_read(directory, "run.json")["segments"]) == 2


def test_a_quiet_resume_prints_nothing_but_records_its_segment(stub: Stub, tmp_path: Path) -> None:
    spec = _spec(budget=400)
    train_run(spec, tmp_path, on_record=lambda r: r.env_steps >= 100)
    Bar.events.clear()
    quiet = train_run(spec, tmp_path, announce=False, on_record=lambda r: r.env_steps >= 200)
    assert quiet == RunResult(tmp_path, read_curve(tmp_path), 100, already_done=False,
                              stopped_early=True)
    assert not [event for event in Bar.events if event[0] == "write"]
    train_run(spec, tmp_path)
    assert _read(tmp_path, "run.json")["segments"] == [
        _segment(1), _segment(2, 100, resumed=100), _segment(3, 200, resumed=200)]
    (write,) = [event for event in Bar.events if event[0] == "write"]
    assert write[1].startswith(f"resuming {tmp_path.name}: segment 3, from env step 200, "
                               "checkpoint written ")


def test_a_resume_replaces_the_records_and_policies_after_its_checkpoint(
        stub: Stub, tmp_path: Path) -> None:
    """Killed after the record (and policy) of 300 but before its checkpoint: the rerun
    resumes at 200 and makes 300 again; the curve holds the new record once, run.json the
    new policy, and between the resume and 300 run.json lists no policy past 200."""
    spec = _spec(budget=400)
    stub.kill = (300, "before save", KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        train_run(spec, tmp_path, keep_policies_at=(100, 300))
    assert _steps(read_curve(tmp_path)) == [(0, 1.0), (100, 1.0), (200, 1.0), (300, 1.0)]
    assert [p["label"] for p in _read(tmp_path, "run.json")["policies"]] == ["100", "300"]
    assert _read(tmp_path, "status.json") == {"state": "interrupted", "env_steps": 300}
    stub.kill = None
    at_resume: list[Any] = []
    stub.on_cycle = lambda env_steps: at_resume.append(_read(tmp_path, "run.json"))
    result = train_run(spec, tmp_path, keep_policies_at=(100, 300))
    assert result.resumed_from_env_steps == 200
    assert [p["label"] for p in at_resume[0]["policies"]] == ["100"]
    assert at_resume[0]["segments"][-1] == _segment(2, 200, resumed=200)
    assert _steps(read_curve(tmp_path)) == [(0, 1.0), (100, 1.0), (200, 1.0), (300, 2.0),
                                            (400, 2.0)]
    assert _read(tmp_path, "run.json")["policies"] == [
        _policy(tmp_path, "100", 100, 100), _policy(tmp_path, "300", 300, 300),
        _policy(tmp_path, "final", None, 400)]


def test_a_method_without_checkpoints_starts_again_as_a_new_segment(
        stub: Stub, tmp_path: Path) -> None:
    spec = _spec(method="stub-once", budget=400)
    once = registry.get_method("stub-once")
    train_run(spec, tmp_path, keep_policies_at=(100,), on_record=lambda r: r.env_steps >= 200)
    policies = _read(tmp_path, "run.json")["policies"]
    assert [p["label"] for p in policies] == ["100"]
    result = train_run(spec, tmp_path, keep_policies_at=(100,))
    assert once.calls[-1]["kwargs"] == [] and once.calls[-1]["checkpointer"] is None
    assert result.resumed_from_env_steps is None
    assert _steps(result.records) == [(0, 2.0), (100, 2.0), (200, 2.0), (300, 2.0),
                                      (400, 2.0)]
    recorded = _read(tmp_path, "run.json")
    assert recorded["segments"] == [_segment(1), _segment(2)]  # again from env step 0
    # The policy of 100 is kept once (the rerun's 100 is not kept again), then the final.
    assert recorded["policies"] == [policies[0], _policy(tmp_path, "final", None, 400)]
    assert _read(tmp_path, "status.json") == {"state": "done", "env_steps": 400, "wall_s": 4.0,
                                              "success_rate": 1.0, "resumable": False}
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "curve.jsonl", "policies", "run.json", "status.json"]


def test_a_run_carried_without_checkpoint_and_policies_starts_again_and_keeps_them_again(
        stub: Stub, tmp_path: Path) -> None:
    """A run copied to another machine with its records only (a carried halving search):
    it trains again from env step 0, as a new segment that says so, and run.json lists no
    policy whose file did not come along; each is kept again as the run gets there."""
    spec = _spec(budget=400)
    train_run(spec, tmp_path, keep_policies_at=(100,), on_record=lambda r: r.env_steps >= 200)
    assert [p["label"] for p in _read(tmp_path, "run.json")["policies"]] == ["100"]
    (tmp_path / "checkpoint.pt").unlink()
    shutil.rmtree(tmp_path / "policies")
    result = train_run(spec, tmp_path, keep_policies_at=(100,))
    assert result.resumed_from_env_steps is None
    assert _steps(result.records) == [(0, 2.0), (100, 2.0), (200, 2.0), (300, 2.0),
                                      (400, 2.0)]
    recorded = _read(tmp_path, "run.json")
    assert recorded["segments"] == [_segment(1), _segment(2)]
    assert recorded["policies"] == [_policy(tmp_path, "100", 100, 100),
                                    _policy(tmp_path, "final", None, 400)]


def test_a_start_that_left_no_record_nor_checkpoint_is_a_fresh_start(
        stub: Stub, tmp_path: Path) -> None:
    spec = _spec()
    stub.kill = (0, "before save", KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        train_run(spec, tmp_path, keep_policies_at=(0,))
    (tmp_path / "curve.jsonl").unlink()
    stub.kill = None
    train_run(spec, tmp_path, keep_policies_at=())
    recorded = _read(tmp_path, "run.json")
    assert recorded["segments"] == [_segment(2)]
    assert recorded["policies"] == [_policy(tmp_path, "final", None, 300)]


def test_a_checkpoint_before_any_record_continues_the_run_with_its_policies(
        stub: Stub, tmp_path: Path) -> None:
    """Killed at env step 0 after its first checkpoint and kept policy, before any record:
    the rerun resumes (a second segment), keeps that policy (not kept again) and
    evaluates at 0."""
    spec = _spec()
    stub.checkpoint_first = True
    stub.kill = (0, "kept", KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        train_run(spec, tmp_path, keep_policies_at=(0,))
    assert not (tmp_path / "curve.jsonl").exists()
    first = _read(tmp_path, "run.json")
    assert [p["label"] for p in first["policies"]] == ["0k"]
    assert _read(tmp_path, "status.json") == {"state": "interrupted", "env_steps": 0}
    stub.kill = None
    result = train_run(spec, tmp_path, keep_policies_at=(0,))
    assert result.resumed_from_env_steps == 0
    assert _steps(result.records) == [(0, 2.0), (100, 2.0), (200, 2.0), (300, 2.0)]
    recorded = _read(tmp_path, "run.json")
    assert recorded["segments"] == [_segment(1), _segment(2, 0, resumed=0)]
    assert recorded["policies"] == [first["policies"][0],
                                    _policy(tmp_path, "final", None, 300)]


def test_a_record_from_before_segments_and_policies_is_its_first_segment(
        stub: Stub, tmp_path: Path) -> None:
    spec = _spec(budget=400)
    train_run(spec, tmp_path, on_record=lambda r: r.env_steps >= 200)
    recorded = _read(tmp_path, "run.json")
    del recorded["segments"], recorded["policies"]
    recorded["provenance"] = {"git": {"commit": "old"}}
    (tmp_path / "run.json").write_text(json.dumps(recorded))
    train_run(spec, tmp_path)
    recorded = _read(tmp_path, "run.json")
    assert recorded["segments"] == [
        {"provenance": {"git": {"commit": "old"}}, "from_env_steps": 0, "from_wall_s": 0.0},
        _segment(2, 200, resumed=200)]
    assert recorded["provenance"] == {"git": {"commit": "old"}}
    assert recorded["policies"] == [_policy(tmp_path, "final", None, 400)]


def test_a_policy_that_cannot_be_exported_is_said_so_in_the_record(
        stub: Stub, tmp_path: Path) -> None:
    stub.exportable = False
    train_run(_spec(), tmp_path, keep_policies_at=(100,))
    recorded = _read(tmp_path, "run.json")
    assert recorded["policies"] == []
    assert recorded["policies_unavailable"] == (
        "the test policy of method 'stub' has no export() "
        "(benchmark.core.policy.ExportablePolicy): nothing to keep")
    assert not (tmp_path / "policies").exists()


# ----- progress between evaluations ----------------------------------------------------------
def test_the_progress_file_is_written_every_few_seconds_between_evaluations(
        stub: Stub, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every 5 s, on a fake clock (the recorder is made at 0): 4.9 s after it nothing, at 5 s
    the env steps, 4.9 s after that nothing, at 10 s again; a stale file of a killed segment
    is gone before the run starts."""
    now = [0.0]
    monkeypatch.setattr(train, "time", SimpleNamespace(monotonic=lambda: now[0],
                                                       time=time.time))
    monkeypatch.setattr(train, "PROGRESS_EVERY_S", 5.0)
    clock = {100: 4.9, 200: 5.0, 300: 9.9, 400: 10.0, 500: 10.0}
    files: list[Any] = []

    def tick(env_steps: int) -> None:
        files.append((tmp_path / PROGRESS_FILE).exists() and _read(tmp_path, PROGRESS_FILE))
        now[0] = clock[env_steps]

    (tmp_path / PROGRESS_FILE).write_text('{"env_steps": 99999}')
    stub.on_cycle = tick
    train_run(_spec(budget=500, eval_every_env_steps=1000), tmp_path)
    files.append(_read(tmp_path, PROGRESS_FILE))
    assert files == [False, False, {"env_steps": 200}, {"env_steps": 200},
                     {"env_steps": 400}, {"env_steps": 400}]


def test_the_progress_file_waits_progress_every_s(stub: Stub, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    now = [0.0]
    monkeypatch.setattr(train, "time", SimpleNamespace(monotonic=lambda: now[0],
                                                       time=time.time))
    monkeypatch.setattr(train, "PROGRESS_EVERY_S", 1.0)
    stub.on_cycle = lambda env_steps: now.__setitem__(0, env_steps / 100)
    train_run(_spec(budget=500, eval_every_env_steps=1000), tmp_path)
    assert _read(tmp_path, PROGRESS_FILE) == {"env_steps": 500}
    monkeypatch.setattr(train, "PROGRESS_EVERY_S", 6.0)
    train_run(_spec(budget=500, eval_every_env_steps=1000), tmp_path / "b")
    assert not (tmp_path / "b" / PROGRESS_FILE).exists()
