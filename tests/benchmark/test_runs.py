"""Run directories: resume from a checkpoint reproduces the uninterrupted run exactly."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import tasks
from benchmark.cli import main
from benchmark.core.evaluation import EvaluationConfig
from benchmark.methods.registry import get_method
from benchmark.run.checkpoint import FileCheckpointer
from benchmark.run.directory import read_status
from benchmark.run.spec import RunSpec
from benchmark.run.train import (
    ALLOW_DIRTY_ENV,
    UncommittedCodeError,
    check_code_committed,
    train_run,
)

EVALUATION = EvaluationConfig(every_env_steps=1000, episodes=3)
SMALL = {"hidden_sizes": (32, 32), "batch_size": 32, "updates_per_cycle": 5}


class SimulatedKillError(Exception):
    pass


class StepClock:
    """A fake clock for time-based checkpoints: 10 ms per env step, set by the recorder's
    progress hook (which the run calls once per cycle, when it asks whether an evaluation
    is due), so a run's checkpoints by time fall at env steps known in advance."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Recorder:
    """Hears the records a run hands it, where it resumed, and its progress (moving a
    :class:`StepClock`)."""

    def __init__(self, clock: StepClock | None = None) -> None:
        self.clock = clock
        self.seen: list[int] = []
        self.resumed_at: list[int] = []

    def __call__(self, record) -> None:
        self.seen.append(record.env_steps)

    def progress(self, env_steps: int) -> None:
        if self.clock is not None:
            self.clock.now = env_steps * 0.01

    def resumed(self, env_steps: int, wall_s: float) -> None:
        self.resumed_at.append(env_steps)


class CountingCheckpointer(FileCheckpointer):
    """A file checkpointer that notes the env steps of each save and can die just after
    one (as a process killed right after writing that checkpoint)."""

    def __init__(self, *args, kill_after: int | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.kill_after = kill_after
        self.saved: list[int] = []

    def save(self, state: dict) -> None:
        super().save(state)
        self.saved.append(state["env_steps"])
        if state["env_steps"] == self.kill_after:
            raise SimulatedKillError


def _curve(records) -> list[dict]:
    return [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in records]


def _train(method: str, checkpointer, recorder=None):
    config = RunSpec(method=method, task="Reach", seed=3, budget_env_steps=3000,
                          demo_level=None, config_overrides=SMALL).method_config()
    return get_method(method).train(lambda: tasks.make("Reach"), None, 3000, 3, config,
                                    evaluation=EVALUATION, recorder=recorder,
                                    checkpointer=checkpointer)


def test_resumed_run_equals_the_uninterrupted_run(tmp_path: Path) -> None:
    """Killed just after a checkpoint by time, mid-way between two evaluations: the rerun
    resumes there (its recorder hears only the later records), and its curve, diagnostics
    averaged across the kill included, equals a run never checkpointed nor interrupted."""
    reference = _train("ddpg-her", None)
    clock = StepClock()
    # Cycles of 100 env steps; every 4 clock seconds = 400 env steps since the last save.
    killed = CountingCheckpointer(tmp_path / "b.pt", every_s=4.0, clock=clock,
                                  kill_after=1400)
    first = Recorder(clock)
    with pytest.raises(SimulatedKillError):
        _train("ddpg-her", killed, first)
    assert killed.saved == [0, 400, 800, 1000, 1400]  # evaluations at 0, 1000; time between
    assert first.seen == [0, 1000]

    resumed_checkpointer = CountingCheckpointer(tmp_path / "b.pt", every_s=4.0, clock=clock)
    again = Recorder(clock)
    resumed = _train("ddpg-her", resumed_checkpointer, again)
    assert again.resumed_at == [1400]
    assert again.seen == [2000, 3000]  # not 0 or 1000: those were before the checkpoint
    assert resumed_checkpointer.saved == [1800, 2000, 2400, 2800, 3000]
    assert [r.env_steps for r in resumed] == [0, 1000, 2000, 3000]
    assert _curve(resumed) == _curve(reference)


def test_train_run_writes_a_run_directory_and_refuses_another_spec(tmp_path: Path) -> None:
    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=1000,
                        config_overrides=SMALL, eval_every_env_steps=500, eval_episodes=2)
    result = train_run(spec, tmp_path, progress=False)
    assert not result.already_done
    assert [r.env_steps for r in result.records] == [0, 500, 1000]
    recorded = json.loads((tmp_path / "run.json").read_text())
    assert recorded["run_id"] == spec.run_id
    assert recorded["method_config"]["hidden_sizes"] == [32, 32]
    assert "git" in json.dumps(recorded["provenance"])
    assert read_status(tmp_path)["state"] == "done"
    again = train_run(spec, tmp_path, progress=False)
    assert again.already_done and _curve(again.records) == _curve(result.records)
    other = RunSpec(method="ddpg-her", task="Reach", seed=1, budget_env_steps=1000)
    with pytest.raises(ValueError, match=r"holds another run.*seed"):
        train_run(other, tmp_path, progress=False)
    assert not list(tmp_path.glob(".*"))  # no temp files left behind


def test_bad_specs_and_checkpoints_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="needs demonstrations"):
        RunSpec(method="rail", task="Push", seed=0, budget_env_steps=10)
    with pytest.raises(ValueError, match="uses no demonstrations"):
        RunSpec(method="ddpg-her", task="Push", seed=0, budget_env_steps=10,
                     demo_level="poor")
    with pytest.raises(ValueError, match="unknown method"):
        RunSpec(method="nope", task="Push", seed=0, budget_env_steps=10)
    with pytest.raises(ValueError, match="not_a_field"):
        RunSpec(method="ddpg-her", task="Push", seed=0, budget_env_steps=10,
                     config_overrides={"not_a_field": 1}).method_config()
    broken = tmp_path / "checkpoint.pt"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="unreadable checkpoint"):
        FileCheckpointer(broken).load()


def test_cli_lists_methods_and_trains(tmp_path: Path, capsys) -> None:
    assert main(["methods"]) == 0
    names = capsys.readouterr().out.split()
    assert {"rail", "rail-no-vr", "rail-no-hc", "rail-no-vr-no-hc", "ddpg-her",
            "ddpg-her-bc"} <= set(names)
    out = tmp_path / "run"
    argv = ["train", "--method", "ddpg-her", "--task", "Reach", "--steps", "500",
            "--eval-every", "500", "--eval-episodes", "2", "--set", "hidden_sizes=[16]",
            "--set", "batch_size=16", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert "final success" in capsys.readouterr().out
    assert main(argv) == 0
    assert "already done" in capsys.readouterr().out
    assert main(["train", "--method", "ddpg-her", "--task", "Reach", "--set", "oops",
                 "--out", str(tmp_path / "x"), "--quiet"]) == 2


def test_run_id_follows_the_resolved_method_config(monkeypatch) -> None:
    """A change of a method's defaults is a new run (not one the study thinks is done)."""
    import dataclasses

    from benchmark.core.config import config_to_dict
    from benchmark.methods.registry import get_method
    from benchmark.run.spec import RunSpec, recorded_run_id

    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=100)
    before = spec.run_id
    record = {"spec": spec.to_dict(), "method_config": config_to_dict(spec.method_config())}
    assert recorded_run_id(record) == before
    method = get_method("ddpg-her")

    @dataclasses.dataclass(frozen=True)
    class QuieterNoise(method.config_type):
        noise_std: float = 0.1

    monkeypatch.setattr(method, "config_type", QuieterNoise)
    assert spec.run_id != before
    assert recorded_run_id(record) == before  # the record keeps its own identity


def test_stale_temp_files_of_atomic_writes_are_removed(tmp_path) -> None:
    from benchmark.run.directory import remove_stale_temp_files

    (tmp_path / "status.json").write_text("{}")
    stale = [tmp_path / ".status.json.k3j2h1g0", tmp_path / ".curve.jsonl.abcdefgh"]
    for path in stale:
        path.write_text("half")
    keep = tmp_path / ".notes.x"  # not a temp file of a run file
    keep.write_text("mine")
    assert sorted(remove_stale_temp_files(tmp_path)) == sorted(stale)
    assert keep.exists() and (tmp_path / "status.json").exists()


def test_uncommitted_code_is_refused_unless_allowed(tmp_path: Path, monkeypatch) -> None:
    from benchmark.common import provenance

    monkeypatch.delenv(ALLOW_DIRTY_ENV, raising=False)
    monkeypatch.setattr(provenance, "uncommitted_code", lambda: ["benchmark/core/ddpg.py"])
    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=100,
                        config_overrides=SMALL, eval_every_env_steps=100, eval_episodes=1)
    with pytest.raises(UncommittedCodeError, match=r"ddpg\.py.*--allow-dirty"):
        train_run(spec, tmp_path, progress=False)
    assert not (tmp_path / "run.json").exists()  # nothing recorded
    assert not train_run(spec, tmp_path, progress=False, allow_dirty=True).already_done
    monkeypatch.setattr(provenance, "uncommitted_code", lambda: [])
    check_code_committed()  # a clean tree passes
    monkeypatch.setattr(provenance, "uncommitted_code", lambda: None)
    check_code_committed()  # no git: nothing to compare, nothing refused


def test_a_resumed_run_keeps_each_segments_provenance(tmp_path: Path, monkeypatch) -> None:
    from benchmark.common import provenance

    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=1000,
                        config_overrides=SMALL, eval_every_env_steps=500, eval_episodes=1)
    commits = iter(["first", "second"])
    real_collect = provenance.collect

    def collect(command=None):
        facts = real_collect(command)
        facts["git"] = {"commit": next(commits), "dirty": False}
        return facts

    monkeypatch.setattr(provenance, "collect", collect)
    first = train_run(spec, tmp_path, progress=False,
                           on_record=lambda r: r.env_steps >= 500)
    assert first.stopped_early and first.resumed_from_env_steps is None
    seen: list[int] = []
    second = train_run(spec, tmp_path, progress=False,
                            on_record=lambda r: seen.append(r.env_steps))
    assert seen == [1000]  # the resumed run trained on from its checkpoint at 500
    assert second.resumed_from_env_steps == 500
    assert [r.env_steps for r in second.records] == [0, 500, 1000]
    recorded = json.loads((tmp_path / "run.json").read_text())
    segments = recorded["segments"]
    assert [s["provenance"]["git"]["commit"] for s in segments] == ["first", "second"]
    assert [s["from_env_steps"] for s in segments] == [0, 500]
    assert [s["resumed_from_env_steps"] for s in segments] == [None, 500]
    assert segments[1]["from_wall_s"] > 0.0
    assert recorded["provenance"]["git"]["commit"] == "first"
    assert read_status(tmp_path)["state"] == "done"


def test_an_option_added_at_its_neutral_value_keeps_recorded_runs_identity() -> None:
    """A record written before ``discriminator_agent_actions`` existed is the run today's
    default config plans; the option set to anything else is another run."""
    from benchmark.core.config import config_to_dict
    from benchmark.run.spec import RunSpec, recorded_run_id

    spec = RunSpec(method="rail", task="Push", seed=0, budget_env_steps=100,
                   demo_level="expert")
    config = config_to_dict(spec.method_config())
    assert config["discriminator_agent_actions"] == "all"
    older = {name: value for name, value in config.items()
             if name != "discriminator_agent_actions"}
    assert recorded_run_id({"spec": spec.to_dict(), "method_config": older}) == spec.run_id
    policy = RunSpec(method="rail", task="Push", seed=0, budget_env_steps=100,
                     demo_level="expert",
                     config_overrides={"discriminator_agent_actions": "policy"})
    assert policy.run_id != spec.run_id


def test_run_directories_are_found_and_read_in_one_place(tmp_path: Path) -> None:
    from benchmark.run.directory import find_run_directories, read_run_record

    for name in ("b/run", "a/run"):
        (tmp_path / name).mkdir(parents=True)
    (tmp_path / "a/run/run.json").write_text(json.dumps(
        {"spec": {"method": "bc", "task": "Push", "seed": 0, "budget_env_steps": 0},
         "method_config": {}, "provenance": {}}))
    (tmp_path / "b/run/run.json").write_text('{"spec": {"method": "bc"}}')
    assert find_run_directories(tmp_path) == [tmp_path / "a/run", tmp_path / "b/run"]
    assert read_run_record(tmp_path / "a/run")["spec"]["task"] == "Push"
    with pytest.raises(ValueError, match=r"b/run/run.json: not a run record"):
        read_run_record(tmp_path / "b/run")
    with pytest.raises(FileNotFoundError, match="no run record"):
        read_run_record(tmp_path)
    # Nothing else in the package looks for run directories on its own.
    package = Path(__file__).resolve().parents[2] / "benchmark"
    finders = [str(p.relative_to(package)) for p in package.rglob("*.py")
               if 'rglob("run.json")' in p.read_text()]
    assert finders == ["run/directory.py"]


def test_folders_whose_name_starts_with_a_dot_hold_no_runs(tmp_path: Path) -> None:
    """A killed Ray driver's staging (``runs/.<name>.<random>/``, a whole run directory) and
    any hidden folder are not runs; the root itself may sit below one."""
    from benchmark.run.directory import find_run_directories

    root = tmp_path / ".cache" / "study"
    for name in ("runs/a", "runs/.a.k2x9_q7b", "runs/.a.old.p0m3zz1a", ".git/x", "b/.hidden/c"):
        (root / name).mkdir(parents=True)
        (root / name / "run.json").write_text("{}")
    assert find_run_directories(root) == [root / "runs/a"]
    assert find_run_directories(root / "runs/.a.k2x9_q7b") == [root / "runs/.a.k2x9_q7b"]
