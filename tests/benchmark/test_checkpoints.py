"""Checkpoint files are data only and belong to one run: a pickle that would run code is
refused unread, a checkpoint of another run or of the old format is refused in one line
saying how to restart, and what is saved loads back with every type and bit as it was."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import tasks
from benchmark.core.config import config_to_dict
from benchmark.core.discriminator import DiscriminatorTrainer
from benchmark.core.evaluation import EvaluationConfig
from benchmark.core.training import OffPolicyRun, as_episode_arrays
from benchmark.methods.rail import RAILConfig, VariableRewardSchedule
from benchmark.run.checkpoint import (
    CHECKPOINT_EVERY_ENV,
    DEFAULT_CHECKPOINT_EVERY_S,
    CheckpointError,
    FileCheckpointer,
    resolve_checkpoint_every_s,
)
from benchmark.run.spec import RunSpec, config_digest
from benchmark.run.train import train_run
from benchmark.study.jobs import RunJob
from tasks.demonstrator import expert_policy, run_episode

REPO = Path(__file__).resolve().parents[2]
TINY = {"hidden_sizes": (8,), "batch_size": 8, "updates_per_cycle": 1}


class RunsCode:
    """Unpickled, this creates ``marker``: what a planted checkpoint would do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').close()",))


def _tiny_spec(seed: int) -> RunSpec:
    return RunSpec(method="ddpg-her", task="Reach", seed=seed, budget_env_steps=100,
                        config_overrides=TINY, eval_every_env_steps=100, eval_episodes=1)


def _started_run(directory: Path, seed: int) -> None:
    """A run stopped after its first evaluation (env step 0), checkpoint saved."""
    result = train_run(_tiny_spec(seed), directory, progress=False,
                            on_record=lambda record: True)
    assert result.stopped_early


def test_a_checkpoint_whose_pickle_runs_code_is_refused_without_running_it(
        tmp_path: Path) -> None:
    marker = tmp_path / "code-ran"
    run_dir = tmp_path / "run"
    _started_run(run_dir, seed=0)
    before = {name: (run_dir / name).read_bytes() for name in ("run.json", "status.json")}
    planted = run_dir / "checkpoint.pt"
    torch.save({"state": RunsCode(marker)}, planted)  # a zip torch.save wrote, as ours

    with pytest.raises(CheckpointError) as refused:
        FileCheckpointer.of_run(run_dir).load()
    message = str(refused.value)
    assert "\n" not in message
    assert "refused unread" in message and "builtins.exec" in message
    assert f"delete {planted}" in message and "from env step 0" in message
    assert not marker.exists()
    with pytest.raises(CheckpointError, match="refused unread"):
        train_run(_tiny_spec(0), run_dir, progress=False)
    assert not marker.exists()
    # Refused before anything was recorded: the run's files are as they were.
    assert {name: (run_dir / name).read_bytes() for name in before} == before

    raw = tmp_path / "raw.pt"  # a bare pickle, not a torch.save file
    raw.write_bytes(pickle.dumps(RunsCode(marker)))
    with pytest.raises(CheckpointError, match="unreadable checkpoint"):
        FileCheckpointer(raw).load()
    assert not marker.exists()

    # The control: the payload is real, a full unpickle runs it.
    torch.load(planted, weights_only=False)
    assert marker.exists()


def test_a_checkpoint_of_another_run_is_refused_naming_both_runs(tmp_path: Path) -> None:
    _started_run(tmp_path / "a", seed=0)
    _started_run(tmp_path / "b", seed=1)
    a, b = _tiny_spec(0), _tiny_spec(1)
    status_b = (tmp_path / "b" / "status.json").read_bytes()
    shutil.copy(tmp_path / "a" / "checkpoint.pt", tmp_path / "b" / "checkpoint.pt")
    with pytest.raises(CheckpointError) as refused:
        train_run(b, tmp_path / "b", progress=False)
    message = str(refused.value)
    assert "\n" not in message
    digest = config_digest(config_to_dict(a.method_config()))
    assert f"checkpoint of run {a.run_id} (config {digest}), not of this run {b.run_id}" \
        in message
    assert "rerun the same command to restart this run from env step 0" in message
    assert (tmp_path / "b" / "status.json").read_bytes() == status_b
    # Its own checkpoint loads; so does a's in a, and a config change is another run.
    assert FileCheckpointer.of_run(tmp_path / "a").load()["env_steps"] == 0
    other_config = FileCheckpointer(tmp_path / "a" / "checkpoint.pt", a.run_id,
                                         "0" * 12)
    with pytest.raises(CheckpointError, match=r"\(config 0{12}\)"):
        other_config.load()


def test_an_old_format_checkpoint_is_refused_with_how_to_restart(tmp_path: Path) -> None:
    """A schema-1 checkpoint was a full pickle of the state (numpy arrays and scalars)."""
    old = tmp_path / "checkpoint.pt"
    torch.save({"schema_version": 1, "env_steps": 500, "episodes": 10,
                "buffer": {"observations": np.zeros((2, 3), np.float32)},
                "rngs": {"replay_rng": np.random.default_rng(0).bit_generator.state},
                "scale": np.float64(0.5)}, old)
    with pytest.raises(CheckpointError) as refused:
        FileCheckpointer(old).load()
    message = str(refused.value)
    assert "\n" not in message
    assert "format before schema 2" in message
    assert message.endswith(f"delete {old} and rerun the same command to restart this run "
                            "from env step 0")


def test_checkpoint_state_loads_back_with_every_type_and_bit(tmp_path: Path) -> None:
    """A RAIL run's whole state after one trained cycle (networks, optimisers, replay,
    normalisers, numpy generators, discriminator, schedule, diagnostics), through a file."""
    env = tasks.make("Reach")
    demos = as_episode_arrays([run_episode(env, expert_policy("Reach"), seed=7)])
    env.close()
    run = OffPolicyRun(lambda: tasks.make("Reach"), 100, 0, RAILConfig(**TINY),
                       EvaluationConfig(every_env_steps=100, episodes=1))
    run.buffer.store(demos, is_demo=True, permanent=True)
    size = run.dims.obs_size + run.dims.goal_size + run.dims.action_size
    trainer = DiscriminatorTrainer(size, run.config.discriminator, run.method_torch_generator)
    for name, obj in (("discriminator", trainer),
                      ("variable_reward_schedule", VariableRewardSchedule(run.config)),
                      ("numbers", _Numbers())):
        run.register_state(name, obj)
    run.collect_episodes()
    run.log(run.agent.train_step(run.sample_batch()))
    inputs = torch.randn(2, 8, size, generator=torch.Generator().manual_seed(0))
    run.log(trainer.train_step(inputs[0], inputs[1]))
    state = run.state_dict()
    checkpointer = FileCheckpointer(tmp_path / "c.pt", "run", "config")
    checkpointer.save(state)
    _assert_identical(checkpointer.load(), state, "state")
    for env in [*run.envs, run.eval_env]:
        env.close()

    for bad, where in (({"a": {1, 2}}, r"state\['a'\]: a set"),
                       ({"b": [np.array(["x"], dtype=object)]}, r"state\['b'\]\[0\]: .*object")):
        with pytest.raises(TypeError, match=where):
            FileCheckpointer(tmp_path / "bad.pt").save(bad)
    assert not (tmp_path / "bad.pt").exists()


class _Numbers:
    """Method state of numpy scalars and arrays of several dtypes."""

    def state_dict(self) -> dict:
        return {"f32": np.float32(0.1), "f64": np.float64(1 / 3), "i64": np.int64(-2 ** 62),
                "flag": np.bool_(True), "u8": np.arange(4, dtype=np.uint8),
                "mask": np.array([True, False]), "empty": np.zeros((0, 3)),
                "strided": np.arange(12.0).reshape(3, 4)[:, ::2], "nested": ({"x": 1.5},)}

    def load_state_dict(self, state: dict) -> None:
        pass


def _assert_identical(loaded, saved, where: str) -> None:
    """Same types, dtypes, shapes and bits all the way down."""
    assert type(loaded) is type(saved), where
    if isinstance(saved, np.ndarray | np.generic):
        assert loaded.dtype == saved.dtype and np.shape(loaded) == np.shape(saved), where
        assert np.asarray(loaded).tobytes() == np.ascontiguousarray(saved).tobytes(), where
    elif isinstance(saved, torch.Tensor):
        assert loaded.dtype == saved.dtype and torch.equal(loaded, saved), where
    elif isinstance(saved, dict):
        assert list(loaded) == list(saved), where
        # A module's state_dict keeps its format versions (read by load_state_dict).
        assert getattr(loaded, "_metadata", None) == getattr(saved, "_metadata", None), where
        for key in saved:
            _assert_identical(loaded[key], saved[key], f"{where}[{key!r}]")
    elif isinstance(saved, list | tuple):
        assert len(loaded) == len(saved), where
        for i, (a, b) in enumerate(zip(loaded, saved, strict=True)):
            _assert_identical(a, b, f"{where}[{i}]")
    else:
        assert loaded == saved, where


def test_no_checkpoint_is_read_by_a_full_unpickle() -> None:
    offenders = [f"{path.relative_to(REPO)}:{number}"
                 for folder in ("benchmark", "tasks") for path in (REPO / folder).rglob("*.py")
                 for number, line in enumerate(path.read_text().splitlines(), start=1)
                 if "weights_only=False" in line.replace(" ", "") or "pickle.load" in line
                 or "allow_pickle=True" in line.replace(" ", "")]
    assert offenders == []


def test_time_between_checkpoints_is_configured_once(monkeypatch) -> None:
    monkeypatch.delenv(CHECKPOINT_EVERY_ENV, raising=False)
    assert resolve_checkpoint_every_s() == DEFAULT_CHECKPOINT_EVERY_S == 120.0
    assert resolve_checkpoint_every_s(30) == 30.0
    assert resolve_checkpoint_every_s(0) is None  # at evaluations only
    monkeypatch.setenv(CHECKPOINT_EVERY_ENV, "45")
    assert resolve_checkpoint_every_s() == 45.0
    # A study's jobs carry the runner's setting to every worker.
    assert RunJob(_tiny_spec(0), "x").checkpoint_every_s == 45.0
    monkeypatch.setenv(CHECKPOINT_EVERY_ENV, "0")
    assert RunJob(_tiny_spec(0), "x").checkpoint_every_s is None
    monkeypatch.setenv(CHECKPOINT_EVERY_ENV, "soon")
    with pytest.raises(ValueError, match="RAILBENCH_CHECKPOINT_EVERY_S='soon'"):
        resolve_checkpoint_every_s()
    with pytest.raises(ValueError, match=">= 0 seconds"):
        resolve_checkpoint_every_s(-1.0)


def test_time_checkpoints_are_no_part_of_a_runs_identity(tmp_path: Path) -> None:
    """The same run trained with and without checkpoints by time is one run, with one
    record (and the committed runs keep theirs: `railbench study status`)."""
    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=300,
                        config_overrides=TINY, eval_every_env_steps=300, eval_episodes=1)
    often = train_run(spec, tmp_path / "often", progress=False, checkpoint_every_s=1e-9)
    never = train_run(spec, tmp_path / "never", progress=False, checkpoint_every_s=0)
    recorded = [json.loads((tmp_path / name / "run.json").read_text())
                for name in ("often", "never")]
    assert recorded[0]["run_id"] == recorded[1]["run_id"] == spec.run_id
    assert recorded[0]["method_config"] == recorded[1]["method_config"]
    assert [r.to_dict() | {"wall_s": 0} for r in often.records] == \
        [r.to_dict() | {"wall_s": 0} for r in never.records]
