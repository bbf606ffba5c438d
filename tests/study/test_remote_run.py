"""Runs trained away from the study directory, without Ray (seconds): the driver's atomic,
deduplicated write of a shipped run; a worker that dies after shipping a checkpoint is
resumed from it by the next attempt, and the run equals an uninterrupted one."""

from __future__ import annotations

import dataclasses
import json
import os
import textwrap
from pathlib import Path

import pytest

from benchmark.run.directory import read_curve, read_status
from benchmark.run.snapshot import RunSnapshot, read_snapshot, write_snapshot
from benchmark.study.jobs import CLAIM_FILE, RunJob, claim_run, execute_run, is_claimed
from benchmark.study.remote_run import CheckpointInbox, StudyWriter, train_remotely
from benchmark.study.spec import expand_runs, load_study_spec
from tests.study.test_study import fake_spec


def jobs_of(spec_path: Path, out: Path) -> list[RunJob]:
    spec = load_study_spec(spec_path)
    return [RunJob(p.spec, str(out / "runs" / p.directory_name), plugins=spec.plugins,
                   checkpoint_every_s=None)
            for p in expand_runs(spec)]


def curve_of(directory: Path) -> list[dict]:
    return [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in read_curve(directory)]


class NodeLost(BaseException):
    """The worker's node vanishes (not an error of the run: nothing is recorded)."""


class DyingChannel:
    """The inbox, reached by a worker whose node dies right after its ``ships``-th ship."""

    def __init__(self, inbox: CheckpointInbox, ships: int) -> None:
        self.inbox, self.ships = inbox, ships

    def begin(self, run_id: str):
        return self.inbox.begin(run_id)

    def ship(self, run_id: str, attempt: int, snapshot: RunSnapshot) -> bool:
        accepted = self.inbox.ship(run_id, attempt, snapshot)
        self.ships -= 1
        if self.ships == 0:
            raise NodeLost
        return accepted


def snapshot_of(run_id: str, state: str = "running", **files: bytes) -> RunSnapshot:
    return RunSnapshot({"run.json": json.dumps({"run_id": run_id}).encode(),
                        "status.json": json.dumps({"state": state}).encode(), **files})


# ----- the driver's write ----------------------------------------------------------------------
def test_a_snapshot_replaces_the_directory_and_keeps_the_drivers_claim(tmp_path: Path) -> None:
    directory = tmp_path / "runs" / "r"
    with claim_run(directory) as claimed:
        assert claimed
        assert write_snapshot(snapshot_of("a", **{"curve.jsonl": b"1\n"}), directory,
                              keep=(CLAIM_FILE,))
        assert write_snapshot(snapshot_of("a", **{"checkpoint.pt": b"x"}), directory,
                              keep=(CLAIM_FILE,))
        # The second snapshot is the whole directory: the first's curve is gone, not mixed.
        assert sorted(p.name for p in directory.iterdir()) == sorted(
            [CLAIM_FILE, "checkpoint.pt", "run.json", "status.json"])
        assert is_claimed(directory)  # the lock held on the old directory's file still holds
    assert [p.name for p in directory.parent.iterdir()] == ["r"]  # no staging left


def test_a_finished_run_is_written_once(tmp_path: Path) -> None:
    directory = tmp_path / "r"
    assert write_snapshot(snapshot_of("a", "done", **{"curve.jsonl": b"first\n"}), directory)
    before = os.stat(directory / "curve.jsonl")
    # A retried task whose first attempt finished returns the run again: not written.
    assert not write_snapshot(snapshot_of("a", "done", **{"curve.jsonl": b"again\n"}), directory)
    assert not write_snapshot(snapshot_of("a", "running"), directory)  # nor a late checkpoint
    assert (directory / "curve.jsonl").read_bytes() == b"first\n"
    assert os.stat(directory / "curve.jsonl").st_ino == before.st_ino


def test_bad_snapshots_are_refused_with_a_reason(tmp_path: Path) -> None:
    write_snapshot(snapshot_of("a"), tmp_path / "r")
    with pytest.raises(ValueError, match="holds run a, not run b"):
        write_snapshot(snapshot_of("b"), tmp_path / "r")
    with pytest.raises(ValueError, match=r"'\.\./evil' is not a run file"):
        snapshot_of("a", **{"../evil": b""})
    with pytest.raises(ValueError, match="is not a run file"):
        RunSnapshot({"run.json": b'{"run_id": "a"}', "policies/../x.pt": b""})
    with pytest.raises(ValueError, match=r"without run\.json"):
        RunSnapshot({"status.json": b"{}"})
    with pytest.raises(ValueError, match="not a run record"):
        RunSnapshot({"run.json": b"[1]"})


def test_the_inbox_refuses_a_superseded_attempt() -> None:
    inbox = CheckpointInbox()
    with pytest.raises(ValueError, match="not opened by the driver"):
        inbox.begin("a")
    inbox.open("a", None)
    first, _ = inbox.begin("a")
    second, _ = inbox.begin("a")  # Ray retried the task: the first attempt is a zombie
    assert not inbox.ship("a", first, snapshot_of("a"))
    assert inbox.ship("a", second, snapshot_of("a"))
    assert [s.run_id for s in inbox.take()] == ["a"] and inbox.take() == []
    inbox.close("a")
    assert not inbox.ship("a", second, snapshot_of("a"))  # back already: nothing more


# ----- a worker's node dies --------------------------------------------------------------------
def lost_and_resumed(job: RunJob, ships_before_loss: int, scratch: Path) -> tuple[StudyWriter,
                                                                                  object]:
    """Send ``job`` out, lose its worker after some ships, resubmit it; the final result."""
    writer = StudyWriter(CheckpointInbox())
    assert writer.open(job) is None
    with pytest.raises(NodeLost):
        train_remotely(job, DyingChannel(writer.inbox, ships_before_loss), scratch)
    writer.write_shipped()
    return writer, train_remotely(job, writer.inbox, scratch)


def test_a_lost_worker_resumes_from_its_last_shipped_checkpoint(tmp_path: Path) -> None:
    spec = fake_spec(tmp_path, seeds=(0,), budget=300)
    [job] = jobs_of(spec, tmp_path / "driver")
    [local] = jobs_of(spec, tmp_path / "local")
    assert execute_run(local).state == "done"
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    writer, result = lost_and_resumed(job, 3, scratch)  # checkpoints at 0, 50, 100 shipped
    directory = Path(job.directory)
    assert read_status(directory)["env_steps"] == 100  # the driver wrote what was shipped
    assert writer.finish(job.spec.run_id, result).state == "done"
    assert not is_claimed(directory)
    assert curve_of(directory) == curve_of(Path(local.directory))
    segments = json.loads((directory / "run.json").read_text())["segments"]
    assert [s["resumed_from_env_steps"] for s in segments] == [None, 100]
    assert list(scratch.iterdir()) == []  # the worker's scratch directories are gone
    # The result arrives again (a task re-executed after its return was lost): no write.
    assert not write_snapshot(result.snapshot, directory)


def test_a_lost_worker_of_a_real_method_resumes_to_the_same_curve(tmp_path: Path) -> None:
    """ddpg-her on Reach: the shipped checkpoint carries the replay buffer, normalisers,
    networks, optimisers and generators, and the resumed run computes the same numbers."""
    spec = tmp_path / "real.toml"
    spec.write_text(textwrap.dedent("""\
        schema_version = 1
        name = "real"
        tasks = ["Reach"]
        seeds = [0]
        budget_env_steps = 300
        [evaluation]
        every_env_steps = 100
        episodes = 2
        [methods.ddpg-her]
        overrides = {hidden_sizes = [16, 16], updates_per_cycle = 2}
        """))
    [job] = jobs_of(spec, tmp_path / "driver")
    [local] = jobs_of(spec, tmp_path / "local")
    assert execute_run(local).state == "done"
    writer, result = lost_and_resumed(job, 2, tmp_path)
    assert writer.finish(job.spec.run_id, result).state == "done"
    directory = Path(job.directory)
    assert curve_of(directory) == curve_of(Path(local.directory))
    segments = json.loads((directory / "run.json").read_text())["segments"]
    assert segments[-1]["resumed_from_env_steps"] == 100
    assert read_snapshot(directory).files.keys() == read_snapshot(local.directory).files.keys()


def test_the_driver_settles_finished_runs_without_a_task(tmp_path: Path) -> None:
    spec = fake_spec(tmp_path, seeds=(0,), budget=100)
    [job] = jobs_of(spec, tmp_path / "out")
    assert execute_run(job).state == "done"
    writer = StudyWriter(CheckpointInbox())
    assert writer.open(job).state == "done"
    with claim_run(Path(job.directory)):
        assert StudyWriter(CheckpointInbox()).open(
            dataclasses.replace(job, retry_failed=True)).state == "locked"
