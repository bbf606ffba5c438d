"""Runs trained away from the study directory, without Ray (seconds): the driver's atomic,
deduplicated write of a shipped run; a worker that dies after shipping a checkpoint is
resumed from it by the next attempt, and the run equals an uninterrupted one."""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import stat
import textwrap
from pathlib import Path

import pytest

from benchmark.common.fileio import atomic_write_bytes
from benchmark.run.directory import read_curve, read_status
from benchmark.run.snapshot import RunSnapshot, read_snapshot, restore_snapshot, write_snapshot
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


class FailingChannel:
    """The inbox, reached by a worker whose ``ships``-th ship fails with an ordinary error
    (what ``ray.get`` raises when the object store is full, or a serialisation or RPC
    error): the run itself is fine."""

    def __init__(self, inbox: CheckpointInbox, ships: int) -> None:
        self.inbox, self.ships = inbox, ships

    def begin(self, run_id: str):
        return self.inbox.begin(run_id)

    def ship(self, run_id: str, attempt: int, snapshot: RunSnapshot) -> bool:
        self.ships -= 1
        if self.ships == 0:
            raise RuntimeError("ObjectStoreFullError: object store full")
        return self.inbox.ship(run_id, attempt, snapshot)


class DeadInbox(CheckpointInbox):
    """The inbox actor died (with its node, or killed): every call from the driver raises."""

    def take(self) -> list[RunSnapshot]:
        raise RuntimeError("RayActorError: the actor died unexpectedly")

    def close(self, run_id: str) -> None:
        raise RuntimeError("RayActorError: the actor died unexpectedly")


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


# ----- what a killed driver leaves beside a run directory ---------------------------------------
def test_a_written_run_has_the_modes_of_a_local_one(tmp_path: Path) -> None:
    """Staged with mkdtemp, a run directory would be 0700: other users of a shared study
    directory could not read it. It gets what ``mkdir`` and the atomic writes give."""
    for umask in (0o022, 0o027):
        previous = os.umask(umask)
        try:
            local = tmp_path / f"local-{umask:o}"
            local.mkdir()
            atomic_write_bytes(local / "run.json", b"{}")
            directory = tmp_path / f"shipped-{umask:o}"
            for state in ("running", "done"):  # the first write, then a swap
                write_snapshot(snapshot_of("a", state, **{"policies/final.pt": b"p"}), directory)
        finally:
            os.umask(previous)
        mode = stat.S_IMODE

        assert mode(directory.stat().st_mode) == mode(local.stat().st_mode) == 0o777 & ~umask
        assert mode((directory / "policies").stat().st_mode) == 0o777 & ~umask
        for name in ("run.json", "status.json", "policies/final.pt"):
            assert mode((directory / name).stat().st_mode) == \
                mode((local / "run.json").stat().st_mode) == 0o644, name


def killed_mid_write(directory: Path, *, moved_aside: bool) -> tuple[Path, Path]:
    """What ``write_snapshot`` leaves when the driver is killed in it: the next snapshot
    staged beside the run directory (``.<name>.<random>``) and, killed between the two
    renames of the swap without ``RENAME_EXCHANGE``, the old directory moved aside
    (``.<name>.old.<random>``) and none in its place."""
    write_snapshot(snapshot_of("a", **{"curve.jsonl": b"old\n"}), directory)
    with claim_run(directory):  # the driver's claim.lock, linked into each new directory
        pass
    staging = restore_snapshot(snapshot_of("a", **{"curve.jsonl": b"new\n"}),
                               directory.parent / f".{directory.name}.k2x9_q7b")
    os.link(directory / CLAIM_FILE, staging / CLAIM_FILE)
    aside = directory.parent / f".{directory.name}.old.p0m3zz1a"
    if moved_aside:
        directory.rename(aside)
    return staging, aside


def staged_and_other_folders(root: Path) -> tuple[Path, Path, Path, list[Path]]:
    """Run ``r``'s directory, its staging and an aside left by a swap killed after its
    second rename (before the clean-up); folders that are not r's beside them."""
    directory = root / "runs" / "r"
    staging, _ = killed_mid_write(directory, moved_aside=False)
    left_aside = restore_snapshot(snapshot_of("a"), root / "runs" / ".r.old.4hd8s0x_")
    others = [root / "runs" / name for name in (".r.x.abcd1234", ".rr.abcd1234", "r.abcd1234")]
    for other in others:  # another run's staging, another tool's folder, another run
        restore_snapshot(snapshot_of("b"), other)
    return directory, staging, left_aside, others


def test_a_killed_drivers_staging_is_no_run(tmp_path: Path) -> None:
    from benchmark.run.directory import find_run_directories

    root = tmp_path / "study"
    directory, *_ = staged_and_other_folders(root)
    assert find_run_directories(root) == [directory, root / "runs" / "r.abcd1234"]
    assert find_run_directories(directory) == [directory]


def test_a_killed_drivers_staging_goes_at_the_next_claim(tmp_path: Path) -> None:
    directory, staging, left_aside, others = staged_and_other_folders(tmp_path / "study")
    descriptor = os.open(directory / CLAIM_FILE, os.O_RDWR)  # another runner's claim
    fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        with claim_run(directory) as claimed:  # refused: it removes nothing
            assert not claimed
        assert staging.is_dir() and left_aside.is_dir()
    finally:
        os.close(descriptor)
    with claim_run(directory) as claimed:
        assert claimed
        assert not staging.exists() and not left_aside.exists()
        assert all(other.is_dir() for other in others)
        assert (directory / "curve.jsonl").read_bytes() == b"old\n"


def test_a_swap_killed_between_its_renames_is_undone_at_the_next_claim(tmp_path: Path) -> None:
    directory = tmp_path / "runs" / "r"
    staging, aside = killed_mid_write(directory, moved_aside=True)
    old = read_snapshot(aside)
    assert not directory.exists()  # as the driver left it: no run directory

    # The writer is alive, between its renames (it holds the claim on the aside's lock
    # file): nothing is moved, and the run is another process's.
    descriptor = os.open(aside / CLAIM_FILE, os.O_RDWR)
    fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        with claim_run(directory) as claimed:
            assert not claimed
        assert aside.is_dir() and staging.is_dir() and not directory.exists()
    finally:
        os.close(descriptor)

    # It was killed: the next claim puts the old directory back and removes the staging.
    with claim_run(directory) as claimed:
        assert claimed
        assert read_snapshot(directory) == old
        assert sorted(p.name for p in directory.parent.iterdir()) == ["r"]
    spec_dir = tmp_path / "spec"
    spec_dir.mkdir()
    [job] = jobs_of(fake_spec(spec_dir, seeds=(0,), budget=100), tmp_path / "driver")
    directory = Path(job.directory)
    assert execute_run(job).state == "done"
    done = read_snapshot(directory)
    aside = directory.parent / f".{directory.name}.old.0000aaaa"
    directory.rename(aside)
    # The study writer's claim restores it too: the run is done, not to be trained again.
    assert StudyWriter(CheckpointInbox()).open(job).state == "done"
    assert read_snapshot(directory) == done and not aside.exists()


# ----- a ship that fails -----------------------------------------------------------------------
def test_a_failed_ship_leaves_the_run_resumable_not_failed(tmp_path: Path) -> None:
    spec = fake_spec(tmp_path, seeds=(0,), budget=300)
    [job] = jobs_of(spec, tmp_path / "driver")
    [local] = jobs_of(spec, tmp_path / "local")
    assert execute_run(local).state == "done"
    writer = StudyWriter(CheckpointInbox())
    assert writer.open(job) is None
    try:  # checkpoints at 0, 50, 100 shipped; the ship of the one at 150 fails
        result, reason = train_remotely(job, FailingChannel(writer.inbox, 4), tmp_path), None
    except Exception as error:  # the task errors (Ray retries it; retries spent: this)
        result, reason = None, f"{type(error).__name__}: {error}"
    assert result is None, f"the task returned {result.outcome}"
    assert "object store full" in reason
    assert writer.finish(job.spec.run_id, result, reason).state == "failed"  # this attempt
    directory = Path(job.directory)
    status = read_status(directory)  # the last checkpoint that reached the driver
    assert (status["state"], status["env_steps"]) == ("running", 100)
    assert not is_claimed(directory)

    # The next invocation resumes it (a failed run would be skipped).
    writer = StudyWriter(CheckpointInbox())
    assert writer.open(job) is None
    assert writer.finish(job.spec.run_id, train_remotely(job, writer.inbox, tmp_path)).state \
        == "done"
    assert curve_of(directory) == curve_of(Path(local.directory))
    segments = json.loads((directory / "run.json").read_text())["segments"]
    assert [s["resumed_from_env_steps"] for s in segments] == [None, 100]


# ----- a task run again after it finished ------------------------------------------------------
def test_a_finished_task_run_again_settles_without_a_new_segment(tmp_path: Path) -> None:
    """Ray re-executes a finished task whose return object was lost with its node: the
    second attempt starts from the last ship, which must be the finished run."""
    [job] = jobs_of(fake_spec(tmp_path, seeds=(0,), budget=100), tmp_path / "driver")
    writer = StudyWriter(CheckpointInbox())
    assert writer.open(job) is None
    first = train_remotely(job, writer.inbox, tmp_path)
    assert first.outcome.state == "done" and first.outcome.trained
    again = train_remotely(job, writer.inbox, tmp_path)
    assert (again.outcome.state, again.outcome.trained) == ("done", False)
    assert again.snapshot == first.snapshot
    assert writer.finish(job.spec.run_id, again).state == "done"
    directory = Path(job.directory)
    assert read_snapshot(directory) == first.snapshot
    assert len(json.loads((directory / "run.json").read_text())["segments"]) == 1


# ----- the inbox actor dies ------------------------------------------------------------------
def test_a_dead_inbox_releases_every_claim_and_says_so_once(tmp_path: Path, capsys) -> None:
    jobs = jobs_of(fake_spec(tmp_path, seeds=(0, 1), budget=100), tmp_path / "driver")
    writer = StudyWriter(DeadInbox())
    for job in jobs:
        assert writer.open(job) is None
    writer.close()
    assert not any(is_claimed(Path(job.directory)) for job in jobs)
    assert capsys.readouterr().err.count("RayActorError") == 1


def test_the_ray_executor_shuts_ray_down_when_its_inbox_died(tmp_path: Path, capsys) -> None:
    from benchmark.study.executors import RayExecutor

    [job] = jobs_of(fake_spec(tmp_path, seeds=(0,), budget=100), tmp_path / "driver")
    calls: list[str] = []

    class DeadRay:
        """What the executor calls of Ray, its inbox actor gone."""

        def cancel(self, ref: object, force: bool) -> None:
            calls.append("cancel")

        def kill(self, actor: object) -> None:
            calls.append("kill")
            raise RuntimeError("RayActorError: the actor died unexpectedly")

        def shutdown(self) -> None:
            calls.append("shutdown")

    executor = RayExecutor.__new__(RayExecutor)  # no Ray here: its state as __init__ left it
    executor._ray, executor._started_here, executor._actor = DeadRay(), True, object()
    executor._writer = StudyWriter(DeadInbox())
    assert executor._writer.open(job) is None
    executor._refs, executor._settled = {"task": job}, []
    executor.close()
    assert calls == ["cancel", "kill", "shutdown"]
    assert not is_claimed(Path(job.directory))
