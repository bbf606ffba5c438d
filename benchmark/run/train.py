"""Training one run into its run directory (:func:`train_run`): resumed from its checkpoint,
refused for code no commit holds, its evaluation records, status, progress and kept
policies written as it trains (the files: :mod:`benchmark.run.directory`)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

import tasks
from benchmark.common.fileio import atomic_write_bytes
from benchmark.core.config import config_to_dict
from benchmark.core.evaluation import (
    DEFAULT_KEEP_POLICIES_AT,
    EvaluationConfig,
    EvaluationRecord,
)
from benchmark.core.policy import ExportablePolicy, save_policy
from benchmark.methods.registry import get_method
from benchmark.run.checkpoint import FileCheckpointer, resolve_checkpoint_every_s
from benchmark.run.directory import (
    POLICIES_DIR,
    PROGRESS_FILE,
    RUN_SCHEMA_VERSION,
    atomic_write_json,
    policy_label,
    read_curve,
    read_run_record,
    read_status,
    remove_stale_temp_files,
)
from benchmark.run.spec import RunSpec, config_digest, recorded_run_id


@dataclasses.dataclass(frozen=True)
class RunResult:
    """What a finished (or already finished) run left in its directory."""

    directory: Path
    records: list[EvaluationRecord]
    resumed_from_env_steps: int | None
    """Env steps of the checkpoint this invocation resumed from, as the run said
    (:func:`benchmark.core.training.announce_resume`; None: it started from env step 0)."""
    already_done: bool
    stopped_early: bool = False
    """True when ``on_record`` asked to stop before the budget was spent."""


class NonFiniteLossError(RuntimeError):
    """A training loss became NaN or infinite: the run cannot recover and is failed."""


def check_finite_losses(record: EvaluationRecord) -> None:
    """Raise :class:`NonFiniteLossError` if a ``*loss*`` diagnostic of ``record`` is not
    finite (the mean since the last evaluation, so one NaN update is enough)."""
    bad = sorted(name for name, value in record.diagnostics.items()
                 if "loss" in name and not math.isfinite(value))
    if bad:
        raise NonFiniteLossError(f"non-finite {', '.join(bad)} at env step {record.env_steps}")


def _check_directory(directory: Path, spec: RunSpec) -> None:
    if not (directory / "run.json").exists():
        return
    recorded = read_run_record(directory)
    if recorded_run_id(recorded) != spec.run_id:
        differing = sorted(k for k, v in spec.to_dict().items()
                           if recorded.get("spec", {}).get(k) != v)
        raise ValueError(f"{directory} holds another run (differs in {', '.join(differing)}); "
                         "use another --out")


def load_demos(spec: RunSpec, progress: bool = False) -> tuple[Any, dict[str, Any]]:
    """The run's demonstration dataset (cached) and its measured quality."""
    if spec.demo_level is None:
        return None, {}
    from benchmark.demos.datasets import get_or_generate

    result = get_or_generate(spec.task, spec.demo_level, spec.demo_episodes, spec.demo_seed,
                             progress=progress)
    quality = dict(result.dataset.quality)
    quality["path"] = str(result.path)
    quality["checksum_sha256"] = result.dataset.checksum
    return result.dataset, quality


ALLOW_DIRTY_ENV = "RAILBENCH_ALLOW_DIRTY"
"""Set to 1 to record runs from code that differs from a commit (``--allow-dirty``)."""


class UncommittedCodeError(RuntimeError):
    """A run would be recorded from code that no commit holds."""


def check_code_committed(allow_dirty: bool | None = None) -> None:
    """Refuse (``UncommittedCodeError``) when the code that decides a run's numbers differs
    from the checkout's commit, unless allowed (``allow_dirty``, or the environment's
    :data:`ALLOW_DIRTY_ENV` when None). Outside a git checkout nothing is refused: the run
    still records its code identity."""
    from benchmark.common import provenance

    if allow_dirty is None:
        allow_dirty = os.environ.get(ALLOW_DIRTY_ENV, "") not in ("", "0")
    if allow_dirty:
        return
    changed = provenance.uncommitted_code()
    if changed:
        shown = ", ".join(changed[:5]) + (f" and {len(changed) - 5} more" if len(changed) > 5
                                          else "")
        raise UncommittedCodeError(
            f"the code that decides a run's numbers differs from the commit ({shown}); "
            "commit it first so the run can be reproduced, or pass --allow-dirty (or set "
            f"{ALLOW_DIRTY_ENV}=1; the run "
            "then records the diff's hash and the tables mark it)")


def _segments(directory: Path, provenance_now: dict[str, Any],
              records: Sequence[EvaluationRecord], checkpointed: bool) -> list[dict[str, Any]]:
    """The run's segments so far plus this one: each (re)start's provenance, the env step
    and the run's wall time it started from (a resumed run keeps every segment's code).
    With a checkpoint, this one's start is the last recorded evaluation until the run says
    where it resumed (``resumed_from_env_steps``: None while it has not); without one (a
    method that cannot checkpoint, or a run carried to another machine without its
    checkpoint) it starts again from env step 0, and says so."""
    previous: list[dict[str, Any]] = []
    run_file = directory / "run.json"
    if (records or checkpointed) and run_file.exists():
        recorded = json.loads(run_file.read_text())
        previous = recorded.get("segments") or [
            {"provenance": recorded["provenance"], "from_env_steps": 0, "from_wall_s": 0.0}]
    resumes = checkpointed and bool(records)
    return [*previous, {"provenance": provenance_now,
                        "from_env_steps": records[-1].env_steps if resumes else 0,
                        "from_wall_s": records[-1].wall_s if resumes else 0.0,
                        "resumed_from_env_steps": None}]


PROGRESS_EVERY_S = 5.0
"""Wall seconds between two writes of a training run's progress file
(:data:`benchmark.run.directory.PROGRESS_FILE`)."""


def _age_text(seconds: float) -> str:
    return (f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min"
            if seconds < 5400 else f"{seconds / 3600:.1f} h")


def resume_message(name: str, segment: int, env_steps: int, age_s: float | None) -> str:
    """The line a resumed run prints: which run, its segment, where it resumes, and how
    long ago that checkpoint was written."""
    age = f", checkpoint written {_age_text(age_s)} ago" if age_s is not None else ""
    return f"resuming {name}: segment {segment}, from env step {env_steps}{age}"


def _previous_policies(directory: Path, resuming: bool) -> list[dict[str, Any]]:
    """The policies run.json lists, when the run continues (else none: a fresh start),
    whose files are there: a run copied without its policies (a carried halving search's)
    keeps them again as it gets there."""
    run_file = directory / "run.json"
    if not resuming or not run_file.exists():
        return []
    return [entry for entry in json.loads(run_file.read_text()).get("policies", [])
            if (directory / entry["file"]).is_file()]


def train_run(spec: RunSpec, directory: Path | str, progress: bool = True,
              command: Sequence[str] | None = None,
              on_record: Callable[[EvaluationRecord], bool] | None = None,
              allow_dirty: bool | None = None,
              checkpoint_every_s: float | None = None,
              keep_policies_at: Sequence[int] = DEFAULT_KEEP_POLICIES_AT,
              announce: bool = True,
              on_checkpoint: Callable[[], None] | None = None) -> RunResult:
    """Train ``spec`` into ``directory``, resuming from its checkpoint if it has one.

    ``on_record`` sees each evaluation record once it is written; returning True stops the
    training after that evaluation (its checkpoint is saved: rerunning continues). A run
    stopped that way keeps the state "running" (it is not done). Code that differs from
    the commit is refused unless ``allow_dirty`` (:func:`check_code_committed`). The run
    checkpoints after each evaluation and, between them, every ``checkpoint_every_s`` of
    training (:func:`resolve_checkpoint_every_s`); a checkpoint that is not this run's, or not
    data only, is refused (:class:`CheckpointError`) before anything is recorded. The
    policy of the first evaluation at or past each of ``keep_policies_at`` and the final
    one are kept in ``policies/`` with their sha256 in run.json (what is kept decides no
    number, so it is not part of the run's identity). ``announce``: say in one line when the
    run resumes (which segment, from which env step, how old its checkpoint is). Between
    evaluations the env steps so far are written to ``progress.json`` every few seconds
    (for a study's progress bars). ``on_checkpoint`` is called after each checkpoint is
    saved, the directory then consistent (records, status and run.json written before it):
    how a Ray worker ships its run to the driver (:mod:`benchmark.study.remote_run`)."""
    from benchmark.common import provenance

    directory = Path(directory)
    _check_directory(directory, spec)
    remove_stale_temp_files(directory)
    status = read_status(directory)
    if status["state"] == "done":
        return RunResult(directory, read_curve(directory), None, already_done=True)
    check_code_committed(allow_dirty)
    method = get_method(spec.method)
    config = spec.method_config()
    resumable = method.supports_checkpointing
    checkpointer = FileCheckpointer(directory / "checkpoint.pt", spec.run_id,
                                    config_digest(config_to_dict(config)),
                                    resolve_checkpoint_every_s(checkpoint_every_s),
                                    on_save=on_checkpoint) \
        if resumable else None
    checkpointed = checkpointer is not None and checkpointer.check()
    checkpoint_age_s = (time.time() - (directory / "checkpoint.pt").stat().st_mtime
                        if checkpointed else None)
    (directory / PROGRESS_FILE).unlink(missing_ok=True)  # a killed segment's, past its checkpoint
    demos, demo_quality = load_demos(spec, progress=progress)
    previous_records = read_curve(directory)
    segments = _segments(directory, provenance.collect(command), previous_records,
                         checkpointed)
    policies = _previous_policies(directory, bool(previous_records) or checkpointed)
    run_record = {
        "schema_version": RUN_SCHEMA_VERSION, "run_id": spec.run_id, "spec": spec.to_dict(),
        "method_config": config_to_dict(config), "demonstrations": demo_quality,
        "provenance": segments[0]["provenance"], "segments": segments, "policies": policies,
    }
    atomic_write_json(directory / "run.json", run_record)
    evaluation = EvaluationConfig(every_env_steps=spec.eval_every_env_steps,
                                  episodes=spec.eval_episodes,
                                  final_episodes=spec.eval_final_episodes)
    records: list[EvaluationRecord] = read_curve(directory)
    bar = tqdm(total=spec.budget_env_steps, disable=not progress, unit="step",
               initial=min(records[-1].env_steps, spec.budget_env_steps) if records else 0,
               desc=" ".join(part for part in (spec.method, spec.task, spec.demo_level,
                                                 f"s{spec.seed}") if part))

    stopped: list[bool] = []
    resumed_at: list[int] = []

    class RunRecorder:
        """Writes each evaluation record and the status; moves the bar between them;
        records in run.json where the run says it resumed."""

        def __call__(self, evaluation_record: EvaluationRecord) -> bool:
            check_finite_losses(evaluation_record)
            # Records of a resumed run replace those after its checkpoint.
            del records[sum(r.env_steps < evaluation_record.env_steps for r in records):]
            records.append(evaluation_record)
            atomic_write_bytes(directory / "curve.jsonl", "".join(
                json.dumps(r.to_dict(), sort_keys=True) + "\n" for r in records).encode())
            atomic_write_json(directory / "status.json", {
                "state": "running", "env_steps": evaluation_record.env_steps,
                "wall_s": evaluation_record.wall_s,
                "success_rate": evaluation_record.success_rate})
            bar.n = min(evaluation_record.env_steps, spec.budget_env_steps)
            bar.set_postfix(success=f"{evaluation_record.success_rate:.2f}")
            bar.refresh()
            stop = bool(on_record(evaluation_record)) if on_record is not None else False
            stopped.append(stop)
            return stop

        last_progress_write = time.monotonic()

        def progress(self, env_steps: int) -> None:
            bar.update(min(env_steps, spec.budget_env_steps) - bar.n)  # tqdm throttles redraws
            now = time.monotonic()
            if now - self.last_progress_write >= PROGRESS_EVERY_S:
                self.last_progress_write = now
                atomic_write_json(directory / PROGRESS_FILE, {"env_steps": env_steps})

        def keep_policy(self, env_steps: int, policy: Any, final: bool) -> None:
            kept = {entry["at"] for entry in policies}
            due: list[tuple[int | None, str]] = [
                (at, policy_label(env_steps)) for at in sorted(set(keep_policies_at))
                if at <= env_steps and at not in kept]
            if final:
                due.append((None, "final"))
            if not due:
                return
            if not isinstance(policy, ExportablePolicy):
                run_record["policies_unavailable"] = (
                    f"the test policy of method {spec.method!r} has no export() "
                    f"(benchmark.core.policy.ExportablePolicy): nothing to keep")
                atomic_write_json(directory / "run.json", run_record)
                return
            payload = policy.export()
            for at, label in due:
                name = f"{POLICIES_DIR}/{label}.pt"
                sha256 = save_policy(directory / name, payload, task=spec.task,
                                     method=spec.method, demo_level=spec.demo_level,
                                     seed=spec.seed, run_id=spec.run_id,
                                     env_steps=env_steps, label=label)
                policies[:] = [entry for entry in policies if entry["label"] != label]
                policies.append({"label": label, "at": at, "env_steps": env_steps,
                                 "file": name, "sha256": sha256,
                                 "bytes": (directory / name).stat().st_size})
            atomic_write_json(directory / "run.json", run_record)

        def resumed(self, env_steps: int, wall_s: float) -> None:
            # What was kept after the checkpoint is kept again as the run gets there.
            policies[:] = [entry for entry in policies if entry["env_steps"] <= env_steps]
            resumed_at.append(env_steps)
            if announce:
                tqdm.write(resume_message(directory.name, len(segments), env_steps,
                                          checkpoint_age_s))
            segments[-1].update(from_env_steps=env_steps, from_wall_s=wall_s,
                                resumed_from_env_steps=env_steps)
            atomic_write_json(directory / "run.json", run_record)
            bar.n = min(env_steps, spec.budget_env_steps)
            bar.refresh()

    record = RunRecorder()

    kwargs: dict[str, Any] = {"evaluation": evaluation, "recorder": record}
    if checkpointer is not None:
        kwargs["checkpointer"] = checkpointer
    torch.set_num_threads(1)
    try:  # the env of the task's registration (tasks.registry), picklable for worker pools
        final = method.train(tasks.EnvFactory(spec.task), demos, spec.budget_env_steps,
                             spec.seed, config, **kwargs)
    except Exception as error:
        atomic_write_json(directory / "status.json", {
            "state": "failed", "reason": f"{type(error).__name__}: {error}",
            "env_steps": records[-1].env_steps if records else 0})
        raise
    except BaseException:
        # Ctrl-C or exit: not the run's fault; it stays resumable from its checkpoint.
        atomic_write_json(directory / "status.json", {
            "state": "interrupted", "env_steps": records[-1].env_steps if records else 0})
        raise
    finally:
        bar.close()
    resumed_from = resumed_at[-1] if resumed_at else None
    if stopped and stopped[-1] and final and final[-1].env_steps < spec.budget_env_steps:
        # Stopped early on request: the run stays resumable, not done.
        return RunResult(directory, read_curve(directory), resumed_from, already_done=False,
                         stopped_early=True)
    atomic_write_json(directory / "status.json", {
        "state": "done", "env_steps": final[-1].env_steps if final else 0,
        "wall_s": final[-1].wall_s if final else 0.0,
        "success_rate": final[-1].success_rate if final else None, "resumable": resumable})
    return RunResult(directory, read_curve(directory), resumed_from, already_done=False)

