"""A halving search killed mid-run and continued, in this process
(benchmark.tune.halving_search.run_search with its default trainer, train_to): each run
cut short continues from its checkpoint and ends with the curve of the unbroken search.
The in-process counterpart of test_tune_halving.py's
test_a_search_killed_by_sigkill_continues_each_run_from_its_checkpoint (a real search in
another process, SIGKILLed), which the mutation run leaves out
(benchmark.measure.mutation_targets HALVING_PROCESSES). Here ``train_run`` is a stand-in
with its contract (a checkpoint after each evaluation, ``on_record`` stopping it, the
records past the checkpoint replaced on a resume, ``done`` at the budget) and no
environment; that a real run resumed from its checkpoint is bit-identical to the unbroken
one is test_resume_every_method.py's."""

from __future__ import annotations

import hashlib
import importlib.util
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmark.core.evaluation import EvaluationRecord
from benchmark.run.directory import read_curve, read_status
from benchmark.run.spec import RunSpec
from benchmark.tune import halving, halving_search

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

GRID = """schema_version = 1
name = "tiny"
tasks = ["Push"]
seeds = [0]
budget_env_steps = 400
demo_levels = ["expert", "poor"]
[evaluation]
every_env_steps = 100
episodes = 2
[methods.ddpg-her-bc]
"""

PROTOCOL = """schema_version = 2
kind = "successive-halving"
task = "Push"
grid = "{grid}"
demo_levels = ["expert", "poor"]
demo_episodes = 2
objective = "auc"
[search]
sampled = 5
rungs = [0.25, 0.5, 1.0]
reduction_factor = 3
sampler = "random"
seed = 7
[selection]
seeds = [10000, 10001]
margin = 0.03
[methods.ddpg-her-bc]
base_overrides = {{hidden_sizes = [32, 32], updates_per_cycle = 5}}
"""


class Killed(BaseException):
    """What the stand-in raises where the run is killed (like SIGKILL, not an error of the
    run: nothing catches it)."""


class StandInTraining:
    """Stands in for ``benchmark.run.train.train_run``: evaluates every
    ``eval_every_env_steps`` up to the budget, each evaluation's success drawn from a
    generator seeded by the run's spec, and after each evaluation writes the curve and
    status, asks ``on_record`` whether to stop, and saves a checkpoint (the env steps and
    the generator's state, in ``checkpoint.pt`` as a real run names it: the search looks
    for that file); at the budget the run is done, stopped or not. A rerun
    resumes from the checkpoint, dropping the records past it. ``kill``: (run directory
    relative to the search's, env steps): the process dies after writing that
    evaluation's record, before its checkpoint."""

    def __init__(self, root: Path, kill: tuple[str, int] | None = None) -> None:
        self.root, self.kill = root, kill
        self.starts: list[tuple[str, int]] = []
        """(run, env steps it started from: 0 fresh, else its checkpoint's) per call."""

    def __call__(self, spec: RunSpec, directory: Path | str, progress: bool = True,
                 command: Any = None,
                 on_record: Callable[[EvaluationRecord], bool] | None = None,
                 **_: Any) -> None:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        name = directory.relative_to(self.root).as_posix()
        checkpoint = directory / "checkpoint.pt"
        generator = np.random.default_rng(int(hashlib.sha256(json.dumps(
            spec.to_dict(), sort_keys=True).encode()).hexdigest()[:8], 16))
        if checkpoint.exists():
            saved = json.loads(checkpoint.read_text())
            steps = saved["env_steps"]
            generator.bit_generator.state = saved["generator"]
            records = [r for r in read_curve(directory) if r.env_steps <= steps]
        else:
            steps, records = -spec.eval_every_env_steps, []
        self.starts.append((name, max(steps, 0)))
        while steps < spec.budget_env_steps:
            steps = min(steps + spec.eval_every_env_steps, spec.budget_env_steps)
            record = EvaluationRecord(steps, float(generator.random()), 0.0, 0.0, 0.0,
                                      spec.eval_episodes)
            records.append(record)
            (directory / "curve.jsonl").write_text("".join(
                json.dumps(r.to_dict(), sort_keys=True) + "\n" for r in records))
            (directory / "status.json").write_text(json.dumps(
                {"state": "running", "env_steps": steps}))
            if self.kill == (name, steps):
                raise Killed(name)
            stop = on_record is not None and on_record(record)
            checkpoint.write_text(json.dumps({"env_steps": steps,
                                              "generator": generator.bit_generator.state}))
            if stop and steps < spec.budget_env_steps:  # stopped early: resumable, not done
                return
        (directory / "status.json").write_text(json.dumps({"state": "done",
                                                           "env_steps": steps}))


def _protocol(tmp_path: Path) -> halving.HalvingProtocol:
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID)
    path = tmp_path / "tuning.toml"
    path.write_text(PROTOCOL.format(grid=grid))
    return halving.load_halving_protocol(path)


def _search(protocol: halving.HalvingProtocol, out: Path, training: StandInTraining,
            monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    monkeypatch.setattr("benchmark.run.train.train_run", training)
    return halving_search.run_search(protocol, "ddpg-her-bc", out, tuned_root=None,
                                     log=lambda line: None)


def _curves(out: Path) -> dict[str, str]:
    return {path.parent.relative_to(out).as_posix(): path.read_text()
            for path in sorted(out.glob("ddpg-her-bc/trial-*/*/curve.jsonl"))}


def _timeless(state: dict[str, Any]) -> dict[str, Any]:
    for part in [*state["rungs"], state["selection"]]:
        for score in part["scores"].values():
            score.pop("at")
    return state


VICTIM = "ddpg-her-bc/trial-0004/poor-seed10000"
"""A run of the last rung's challenger (trial 4, as the stand-in's curves rank the trials):
its expert run reached the full budget, this one is killed past its checkpoint at rung 2
(200 env steps), at the evaluation at 300."""


def test_a_search_killed_mid_run_continues_each_run_from_its_checkpoint(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Killed between an evaluation and its checkpoint, the search keeps what it scored;
    rerun, it continues the run cut short from its checkpoint (not from 0), starts no run
    twice, trains no scored trial again, and ends with every run's curve and the state of
    the same search run unbroken."""
    protocol = _protocol(tmp_path)
    unbroken = StandInTraining(tmp_path / "a")
    whole = _search(protocol, tmp_path / "a", unbroken, monkeypatch)
    assert whole["decision"] is not None
    # The reference reached the full budget through three rungs, one segment per rung.
    assert [start for start in unbroken.starts
            if start[0] == "ddpg-her-bc/trial-0000/expert-seed10000"] == \
        [("ddpg-her-bc/trial-0000/expert-seed10000", 0),
         ("ddpg-her-bc/trial-0000/expert-seed10000", 100),
         ("ddpg-her-bc/trial-0000/expert-seed10000", 200)]
    assert [r["members"] for r in whole["rungs"]] == [[0, 1, 2, 3, 4, 5], [0, 1, 4], [0, 4]]

    killed = StandInTraining(tmp_path / "b", kill=(VICTIM, 300))
    with pytest.raises(Killed):
        _search(protocol, tmp_path / "b", killed, monkeypatch)
    assert killed.starts[-1] == (VICTIM, 200)
    kept = halving_search.read_state(tmp_path / "b", "ddpg-her-bc")
    assert kept["decision"] is None and sorted(kept["rungs"][2]["scores"]) == ["0"]
    assert [r.env_steps for r in read_curve(tmp_path / "b" / VICTIM)] == [0, 100, 200, 300]
    assert read_status(tmp_path / "b" / VICTIM)["state"] == "running"

    rest = StandInTraining(tmp_path / "b")
    resumed = _search(protocol, tmp_path / "b", rest, monkeypatch)
    # Trial 4's expert run is at the budget (done): only its poor run is trained, from its
    # checkpoint; then the selection's runs, fresh.
    assert rest.starts == [(VICTIM, 200), ("ddpg-her-bc/trial-0000/expert-seed10001", 0),
                           ("ddpg-her-bc/trial-0000/poor-seed10001", 0),
                           ("ddpg-her-bc/trial-0004/expert-seed10001", 0),
                           ("ddpg-her-bc/trial-0004/poor-seed10001", 0)]
    fresh = [name for name, steps in killed.starts + rest.starts if steps == 0]
    assert sorted(fresh) == sorted(name for name, steps in unbroken.starts if steps == 0)
    assert len(set(fresh)) == len(fresh)
    assert _curves(tmp_path / "b") == _curves(tmp_path / "a")
    assert [r.env_steps for r in read_curve(tmp_path / "b" / VICTIM)] == [0, 100, 200, 300,
                                                                      400]
    assert _timeless(resumed) == _timeless(whole)


def test_a_run_already_at_its_rung_or_done_is_not_trained_again(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The default trainer returns the curve of a run that already evaluated at the rung
    (a search killed after training a trial's runs, before scoring it) or is done, without
    training; a run short of the rung trains on to exactly it."""
    protocol = _protocol(tmp_path)
    training = StandInTraining(tmp_path)
    monkeypatch.setattr("benchmark.run.train.train_run", training)
    spec = halving.run_spec(protocol, "ddpg-her-bc", {}, 10000, "expert")
    run = tmp_path / "run"
    first = halving_search.train_to(spec, run, 200)
    assert [steps for steps, _ in first] == [0, 100, 200] and training.starts == [("run", 0)]
    assert halving_search.train_to(spec, run, 200) == first
    assert halving_search.train_to(spec, run, 100) == first
    assert training.starts == [("run", 0)]
    whole = halving_search.train_to(spec, run, 400)
    assert whole[:3] == first and [steps for steps, _ in whole] == [0, 100, 200, 300, 400]
    assert training.starts == [("run", 0), ("run", 200)]
    assert read_status(run)["state"] == "done"
    assert halving_search.train_to(spec, run, 400) == whole
    assert len(training.starts) == 2
