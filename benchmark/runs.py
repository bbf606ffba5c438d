"""A run directory: one training run's spec, provenance, curve, checkpoint and status.

Layout (every file written atomically: temp file in the same folder, then rename)::

    DIR/run.json         spec, resolved method config, provenance (schema_version 2)
    DIR/curve.jsonl      one evaluation record per line (rewritten at each evaluation)
    DIR/checkpoint.pt    resumable state (data only, with the run's identity), replaced after
                         each evaluation and every checkpoint_every_s of training between them
    DIR/status.json      {"state": running|done|failed, "env_steps", "wall_s", "reason"}

Running the same spec into the same directory again continues from the last
checkpoint (or reports that the run is done); a different spec is refused.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import hashlib
import json
import math
import os
import pickle
import re
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

import tasks
from benchmark.common.fileio import atomic_output, atomic_write_bytes
from benchmark.core.config import config_from_mapping, config_to_dict
from benchmark.core.policy import ExportablePolicy, save_policy
from benchmark.evaluation import (
    DEFAULT_EVAL_EPISODES,
    DEFAULT_EVAL_EVERY_ENV_STEPS,
    DEFAULT_KEEP_POLICIES_AT,
    EvaluationConfig,
    EvaluationRecord,
)
from benchmark.methods.registry import get_method

RUN_SCHEMA_VERSION = 3
"""3: evaluation records keep their test-episode count (in 2 a diagnostic named
``episodes`` overwrote it in curve.jsonl); 2: ``run_id`` hashes the spec and the resolved
method config (1: the spec alone)."""


OPTIONAL_SPEC_FIELDS = ("eval_final_episodes",)
"""RunSpec fields recorded only when set (None is their default and is not recorded)."""


IDENTITY_NEUTRAL_FIELDS: dict[str, Any] = {"discriminator_agent_actions": "all"}
"""Method config fields added after runs were recorded, each with the value that computes
what those runs computed. At that value a field is left out of a run's identity, so adding
an option does not orphan every finished run; any other value is part of it."""


def identity_config(method_config: Mapping[str, Any]) -> dict[str, Any]:
    """The method config as a run's identity sees it (:data:`IDENTITY_NEUTRAL_FIELDS`
    at their neutral value left out)."""
    return {name: value for name, value in method_config.items()
            if name not in IDENTITY_NEUTRAL_FIELDS or value != IDENTITY_NEUTRAL_FIELDS[name]}


def run_id_of(spec: Mapping[str, Any], method_config: Mapping[str, Any]) -> str:
    """Short hash of a run's spec (``RunSpec.to_dict()``) and its method config (as
    recorded in run.json, :func:`identity_config`): what :attr:`RunSpec.run_id` is, and
    what a recorded run is."""
    canonical = json.dumps({"spec": spec, "method_config": identity_config(method_config)},
                           sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]


def recorded_run_id(run_record: Mapping[str, Any]) -> str:
    """The identity of a run.json's run, recomputed from its recorded spec and config
    (records of schema 1 stored a hash of the spec alone)."""
    return run_id_of(run_record["spec"], run_record["method_config"])


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that decides a run's numbers (and nothing that does not)."""

    method: str
    """Registered method name (``railbench methods``)."""
    task: str
    """Task name (Push, PickAndPlace, Reach)."""
    seed: int
    """Root seed of the run (training, evaluation and network seeds derive from it)."""
    budget_env_steps: int
    """Training env steps (rounded up to whole cycles by the method; 0 for ``bc``)."""
    demo_level: str | None = None
    """Quality level of the demonstrations (None for methods that use none)."""
    demo_episodes: int = 100
    """Demonstration episodes."""
    demo_seed: int = 0
    """Root seed of the demonstration dataset (shared by all training seeds)."""
    config_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Method config fields that differ from the method's defaults."""
    eval_every_env_steps: int = DEFAULT_EVAL_EVERY_ENV_STEPS
    """Env steps between evaluations."""
    eval_episodes: int = DEFAULT_EVAL_EPISODES
    """Deterministic test episodes per evaluation."""
    eval_final_episodes: int | None = None
    """Test episodes of the evaluation at the end of the budget (None: ``eval_episodes``)."""

    def __post_init__(self) -> None:
        tasks.get_spec(self.task)
        if self.budget_env_steps < 0:
            raise ValueError(f"budget_env_steps must be >= 0; got {self.budget_env_steps}")
        method = get_method(self.method)
        if method.uses_demos and self.demo_level is None:
            raise ValueError(f"method {self.method!r} needs demonstrations: give a demo level")
        if not method.uses_demos and self.demo_level is not None:
            raise ValueError(f"method {self.method!r} uses no demonstrations; "
                             f"got demo level {self.demo_level!r}")
        from benchmark.demos.quality import LEVELS

        if self.demo_level is not None and self.demo_level not in LEVELS:
            raise ValueError(f"unknown demo level {self.demo_level!r}; known: {list(LEVELS)}")

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["config_overrides"] = dict(self.config_overrides)
        # Fields added after run.json schema 2 enter the record (and the run id) only when
        # set, so the runs recorded before they existed keep their identity.
        for name in OPTIONAL_SPEC_FIELDS:
            if data[name] is None:
                del data[name]
        return data

    @property
    def run_id(self) -> str:
        """The run's identity: a hash of the spec and the resolved method config, so a
        change of a method's defaults is a new run, not a done one."""
        return run_id_of(self.to_dict(), config_to_dict(self.method_config()))

    def method_config(self) -> Any:
        """The method's config: its defaults with ``config_overrides`` applied (validated)."""
        method = get_method(self.method)
        defaults = (method.default_config() if hasattr(method, "default_config")
                    else method.config_type())
        return config_from_mapping(method.config_type,
                                   merge_tables(config_to_dict(defaults), self.config_overrides))


def merge_tables(base: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``changes`` applied; nested tables merge field by field (an override
    ``discriminator = {lr = 3e-4}`` keeps the method's other discriminator defaults)."""
    merged = dict(base)
    for key, value in changes.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge_tables(merged[key], value)
        else:
            merged[key] = value
    return merged


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_bytes(path, (json.dumps(data, indent=2, sort_keys=True) + "\n").encode())


CHECKPOINT_SCHEMA_VERSION = 2
"""Version of the checkpoint file (``checkpoint.pt``). 2: data only, loaded with
``torch.load(weights_only=True)``: the state's numpy arrays and scalars stored as tensors
(tagged, restored to the same dtype and type), beside the run's identity (run id and config
digest). 1 (earlier versions): a full pickle, which is refused unread."""

CHECKPOINT_FORMAT = "railbench-checkpoint"
"""The ``format`` field of a checkpoint file."""

DEFAULT_CHECKPOINT_EVERY_S = 120.0
"""Wall seconds of training after which a run also checkpoints between evaluations (at the
next clean point: the end of a cycle or rollout), so an interruption loses at most about
that much training."""

CHECKPOINT_EVERY_ENV = "RAILBENCH_CHECKPOINT_EVERY_S"
"""Environment variable overriding :data:`DEFAULT_CHECKPOINT_EVERY_S` (0: checkpoint at
evaluations only). Not part of any run's identity: it does not change a run's numbers."""

_NUMPY_ARRAY = "__numpy_array__"
_NUMPY_SCALAR = "__numpy_scalar__"
_OLD_FORMAT_MODULES = ("numpy.",)
"""Where the globals a schema-1 checkpoint's pickle names live (numpy arrays and scalars)."""


class CheckpointError(ValueError):
    """A checkpoint that is not loaded: unreadable, unsafe, of another run or version."""


def resolve_checkpoint_every_s(value: float | None = None) -> float | None:
    """The time between checkpoints: ``value``, else :data:`CHECKPOINT_EVERY_ENV`, else
    :data:`DEFAULT_CHECKPOINT_EVERY_S`; None (evaluations only) for 0."""
    if value is None:
        text = os.environ.get(CHECKPOINT_EVERY_ENV, "").strip()
        try:
            value = float(text) if text else DEFAULT_CHECKPOINT_EVERY_S
        except ValueError:
            raise ValueError(f"{CHECKPOINT_EVERY_ENV}={text!r}: expected seconds (a number; "
                             "0 checkpoints at evaluations only)") from None
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"checkpoint_every_s must be >= 0 seconds; got {value}")
    return float(value) if value > 0 else None


def config_digest(method_config: Mapping[str, Any]) -> str:
    """Short hash of a resolved method config as a run's identity sees it
    (:func:`identity_config`): what a checkpoint records beside its run id."""
    canonical = json.dumps(identity_config(method_config), sort_keys=True,
                           separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]


def _same_mapping(original: Mapping[Any, Any], items: dict[Any, Any]) -> dict[Any, Any]:
    """``items`` as ``original`` was: an OrderedDict (a module's state_dict) stays one, with
    its ``_metadata`` (format versions ``load_state_dict`` reads); anything else is a dict."""
    if not isinstance(original, collections.OrderedDict):
        return items
    ordered = collections.OrderedDict(items)
    if hasattr(original, "_metadata"):
        ordered._metadata = original._metadata  # type: ignore[attr-defined]
    return ordered


def to_plain(value: Any, where: str = "state") -> Any:
    """``value`` with every numpy array and scalar replaced by a tagged tensor, so that
    ``torch.load(weights_only=True)`` reads it (dicts, lists, tuples, str, int, float,
    bool, None and tensors pass through). Anything else is a ``TypeError`` naming where."""
    if isinstance(value, np.generic):  # before float: numpy's float64 is a Python float too
        return {_NUMPY_SCALAR: to_plain(np.asarray(value), where)[_NUMPY_ARRAY]}
    if isinstance(value, torch.Tensor) or value is None or isinstance(value, str | int | float):
        return value
    if isinstance(value, np.ndarray):
        array = value if value.flags.c_contiguous and value.flags.writeable \
            else np.array(value, order="C")
        try:
            return {_NUMPY_ARRAY: torch.from_numpy(array)}
        except TypeError as error:
            raise TypeError(f"{where}: a numpy array of dtype {value.dtype} cannot be "
                            "checkpointed as a tensor") from error
    if isinstance(value, Mapping):
        return _same_mapping(value, {key: to_plain(item, f"{where}[{key!r}]")
                                     for key, item in value.items()})
    if isinstance(value, list | tuple):
        return type(value)(to_plain(item, f"{where}[{i}]") for i, item in enumerate(value))
    raise TypeError(f"{where}: a {type(value).__name__} cannot be checkpointed (data only: "
                    "tensors, numpy arrays and scalars, dicts, lists, str, numbers, None)")


def from_plain(value: Any) -> Any:
    """Inverse of :func:`to_plain`: the numpy arrays and scalars back, dtype and type as
    they were (so a resumed run computes exactly what the saved one would)."""
    if isinstance(value, dict):
        if len(value) == 1 and _NUMPY_ARRAY in value:
            return value[_NUMPY_ARRAY].numpy()
        if len(value) == 1 and _NUMPY_SCALAR in value:
            return value[_NUMPY_SCALAR].numpy()[()]
        return _same_mapping(value, {key: from_plain(item) for key, item in value.items()})
    if isinstance(value, list | tuple):
        return type(value)(from_plain(item) for item in value)
    return value


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return text[0] if text else type(error).__name__


class FileCheckpointer:
    """Keeps a run's state in one file, replaced atomically (see ``OffPolicyRun``).

    The file is data only (:data:`CHECKPOINT_SCHEMA_VERSION`): loading it runs no code,
    whoever wrote it. It records the run it belongs to (``run_id``, ``config_digest``) and
    is refused for any other. ``every_s`` (None: never) makes :meth:`due` say when a run
    should also checkpoint between evaluations, by ``clock`` (seconds, injectable)."""

    def __init__(self, path: Path | str, run_id: str | None = None,
                 config_digest: str | None = None, every_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = Path(path)
        self.run_id = run_id
        self.config_digest = config_digest
        self.every_s = every_s
        self.clock = clock
        self._last_save = clock()

    def _restart_hint(self) -> str:
        return (f"delete {self.path} and rerun the same command to restart this run from "
                "env step 0")

    def _refuse_unsafe(self, error: BaseException) -> CheckpointError:
        """The error for a file the weights-only reader refused: a schema-1 checkpoint (its
        pickle names numpy's globals only) or a pickle that names anything else."""
        try:
            names = sorted(torch.serialization.get_unsafe_globals_in_checkpoint(self.path))
        except Exception:
            names = []
        if names and all(name.startswith(_OLD_FORMAT_MODULES) for name in names):
            return CheckpointError(
                f"{self.path}: a checkpoint of the format before schema "
                f"{CHECKPOINT_SCHEMA_VERSION} (a full pickle), not loaded since loading it "
                f"could run code; {self._restart_hint()}")
        if names:
            shown = "it names " + ", ".join(names[:4]) + (" ..." if len(names) > 4 else "")
        else:
            reasons = re.findall(r"WeightsUnpickler error:\s*(\S[^\n]*)", str(error))
            shown = reasons[0] if reasons else _first_line(error)
        return CheckpointError(
            f"{self.path}: refused unread, not a data-only railbench checkpoint ({shown}; "
            f"loading it could run code); {self._restart_hint()}")

    def _read(self, mmap: bool) -> dict[str, Any] | None:
        """The file's envelope, checked to be this run's; None if there is no file."""
        if not self.path.exists():
            return None
        if not zipfile.is_zipfile(self.path):
            raise CheckpointError(f"{self.path}: unreadable checkpoint (not a file torch.save "
                                  f"wrote); {self._restart_hint()}")
        try:
            envelope = torch.load(self.path, weights_only=True, mmap=mmap, map_location="cpu")
        except pickle.UnpicklingError as error:
            raise self._refuse_unsafe(error) from error
        except Exception as error:
            raise CheckpointError(f"{self.path}: unreadable checkpoint ({_first_line(error)}); "
                                  f"{self._restart_hint()}") from error
        if not isinstance(envelope, dict) or envelope.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{self.path}: unreadable checkpoint (not a railbench "
                                  f"checkpoint file); {self._restart_hint()}")
        if envelope.get("schema_version") != CHECKPOINT_SCHEMA_VERSION:
            raise CheckpointError(
                f"{self.path}: checkpoint schema_version {envelope.get('schema_version')!r}; "
                f"this railbench reads {CHECKPOINT_SCHEMA_VERSION}; {self._restart_hint()}")
        theirs = (envelope.get("run_id"), envelope.get("config_digest"))
        if theirs != (self.run_id, self.config_digest):
            raise CheckpointError(
                f"{self.path}: checkpoint of run {theirs[0]} (config {theirs[1]}), not of this "
                f"run {self.run_id} (config {self.config_digest}); {self._restart_hint()}")
        return envelope

    def check(self) -> bool:
        """Whether there is a checkpoint, refusing (:class:`CheckpointError`) one that would
        not load; cheap (the tensors are mapped, not read)."""
        return self._read(mmap=True) is not None

    def load(self) -> dict[str, Any] | None:
        """The saved state, or None if there is none (:class:`CheckpointError` for a file
        that is unreadable, unsafe, of another version or of another run)."""
        envelope = self._read(mmap=False)
        if envelope is None:
            return None
        self._last_save = self.clock()
        return from_plain(envelope["state"])

    def save(self, state: dict[str, Any]) -> None:
        """Replace the saved state (atomically), with this run's identity."""
        envelope = {"format": CHECKPOINT_FORMAT, "schema_version": CHECKPOINT_SCHEMA_VERSION,
                    "run_id": self.run_id, "config_digest": self.config_digest,
                    "state": to_plain(state)}
        with atomic_output(self.path) as temp:
            torch.save(envelope, temp)
        self._last_save = self.clock()

    def due(self) -> bool:
        """Whether ``every_s`` has passed since the last save or load (or since this
        checkpointer was made): the run should checkpoint at its next clean point."""
        return self.every_s is not None and self.clock() - self._last_save >= self.every_s

    @classmethod
    def of_run(cls, directory: Path | str, every_s: float | None = None,
               clock: Callable[[], float] = time.monotonic) -> FileCheckpointer:
        """The checkpointer of a run directory, with the identity its run.json records."""
        record = read_run_record(directory)
        return cls(Path(directory) / "checkpoint.pt", recorded_run_id(record),
                   config_digest(record["method_config"]), every_s, clock)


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


def find_run_directories(root: Path | str) -> list[Path]:
    """Every run directory (a folder holding run.json) under ``root``, itself included,
    sorted by path: the one way the package finds runs."""
    return [run_file.parent for run_file in sorted(Path(root).rglob("run.json"))]


def read_run_record(directory: Path | str) -> dict[str, Any]:
    """A run directory's run.json, checked to be a run record (a spec, a method config and
    provenance); a clear error naming the file otherwise."""
    run_file = Path(directory) / "run.json"
    try:
        record = json.loads(run_file.read_text())
        for field in ("spec", "method_config", "provenance"):
            if not isinstance(record[field], dict):
                raise KeyError(field)
        for field in ("method", "task", "seed", "budget_env_steps"):
            record["spec"][field]
    except FileNotFoundError:
        raise FileNotFoundError(f"{run_file}: no run record here") from None
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise ValueError(f"{run_file}: not a run record (missing or bad {error})") from error
    return record


def uncommitted_segments(record: Mapping[str, Any]) -> int:
    """How many of a run record's segments (its start and each resume) ran code that no
    commit holds: a dirty tree, or no commit recorded. Such a run is not evidence."""
    segments = record.get("segments") or [{"provenance": record["provenance"]}]
    return sum(1 for segment in segments
               if segment["provenance"].get("git", {}).get("dirty") is not False
               or not segment["provenance"].get("git", {}).get("commit"))


def read_curve(directory: Path) -> list[EvaluationRecord]:
    """The evaluation records of a run directory."""
    path = Path(directory) / "curve.jsonl"
    if not path.exists():
        return []
    records = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        try:
            records.append(EvaluationRecord.from_dict(json.loads(line)))
        except (ValueError, TypeError) as error:
            raise ValueError(f"{path}:{number}: bad evaluation record ({error})") from error
    return records


def remove_stale_temp_files(directory: Path) -> list[Path]:
    """Delete the temp files of atomic writes a killed process left (``.<name>.<random>``
    beside ``<name>``); only the process that claims a run calls this. The removed paths."""
    removed = []
    for path in directory.glob(".*.*"):
        name = path.name[1:].rsplit(".", 1)[0]
        if path.is_file() and (name in RUN_FILES or (directory / name).exists()):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


RUN_FILES = ("run.json", "curve.jsonl", "status.json", "checkpoint.pt")
"""The files of a run directory."""


def read_status(directory: Path) -> dict[str, Any]:
    """The run's status, or ``{"state": "pending"}`` if it never started."""
    path = Path(directory) / "status.json"
    return json.loads(path.read_text()) if path.exists() else {"state": "pending"}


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
    This one's start is the last recorded evaluation until the run says where it resumed
    (``resumed_from_env_steps``: None while it has not, i.e. a start from env step 0)."""
    previous: list[dict[str, Any]] = []
    run_file = directory / "run.json"
    if (records or checkpointed) and run_file.exists():
        recorded = json.loads(run_file.read_text())
        previous = recorded.get("segments") or [
            {"provenance": recorded["provenance"], "from_env_steps": 0, "from_wall_s": 0.0}]
    return [*previous, {"provenance": provenance_now,
                        "from_env_steps": records[-1].env_steps if records else 0,
                        "from_wall_s": records[-1].wall_s if records else 0.0,
                        "resumed_from_env_steps": None}]


PROGRESS_FILE = "progress.json"
"""The env steps a training run has reached, rewritten every :data:`PROGRESS_EVERY_S`
between evaluations (status.json changes only at evaluations)."""
PROGRESS_EVERY_S = 5.0


def read_progress(directory: Path) -> int:
    """The env steps a run has reached: its progress file's, or its status's if later."""
    steps = int(read_status(directory).get("env_steps", 0))
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        steps = max(steps, int(json.loads((directory / PROGRESS_FILE).read_text())["env_steps"]))
    return steps


def _age_text(seconds: float) -> str:
    return (f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min"
            if seconds < 5400 else f"{seconds / 3600:.1f} h")


def resume_message(name: str, segment: int, env_steps: int, age_s: float | None) -> str:
    """The line a resumed run prints: which run, its segment, where it resumes, and how
    long ago that checkpoint was written."""
    age = f", checkpoint written {_age_text(age_s)} ago" if age_s is not None else ""
    return f"resuming {name}: segment {segment}, from env step {env_steps}{age}"


POLICIES_DIR = "policies"
"""Where a run keeps its policy files (:mod:`benchmark.core.policy`), listed with their
checksums under ``policies`` in run.json."""


def policy_label(env_steps: int) -> str:
    """A kept policy's name: ``50k`` (or the raw env steps off the thousands)."""
    return f"{env_steps // 1000}k" if env_steps % 1000 == 0 else str(env_steps)


def _previous_policies(directory: Path, resuming: bool) -> list[dict[str, Any]]:
    """The policies run.json lists, when the run continues (else none: a fresh start)."""
    run_file = directory / "run.json"
    if not resuming or not run_file.exists():
        return []
    return list(json.loads(run_file.read_text()).get("policies", []))


def train_run(spec: RunSpec, directory: Path | str, progress: bool = True,
              command: Sequence[str] | None = None,
              on_record: Callable[[EvaluationRecord], bool] | None = None,
              allow_dirty: bool | None = None,
              checkpoint_every_s: float | None = None,
              keep_policies_at: Sequence[int] = DEFAULT_KEEP_POLICIES_AT,
              announce: bool = True) -> RunResult:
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
    (for a study's progress bars)."""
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
                                    resolve_checkpoint_every_s(checkpoint_every_s)) \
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
               desc=f"{spec.method} {spec.task} {spec.demo_level or ''} s{spec.seed}".strip())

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


def default_run_directory(spec: RunSpec, root: Path | str = "runs") -> Path:
    """``runs/<task>/<method>[-<level>]/seed<k>-<budget>``."""
    name = spec.method + (f"-{spec.demo_level}" if spec.demo_level else "")
    return Path(root) / spec.task / name / f"seed{spec.seed}-{spec.budget_env_steps}"

