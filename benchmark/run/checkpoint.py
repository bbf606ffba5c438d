"""A run's checkpoint file (``checkpoint.pt``): its resumable state as data only (numpy
arrays and scalars carried as tagged tensors, :func:`to_plain`), with the identity of the
run it belongs to, replaced atomically (:class:`FileCheckpointer`)."""

from __future__ import annotations

import collections
import math
import os
import pickle
import re
import time
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmark.common.fileio import atomic_output
from benchmark.run.directory import read_run_record
from benchmark.run.spec import config_digest, recorded_run_id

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
    should also checkpoint between evaluations, by ``clock`` (seconds, injectable).
    ``on_save`` is called after each save, once the file is in place (a Ray worker that
    trains away from the study directory ships its run to the driver then)."""

    def __init__(self, path: Path | str, run_id: str | None = None,
                 config_digest: str | None = None, every_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 on_save: Callable[[], None] | None = None) -> None:
        self.path = Path(path)
        self.run_id = run_id
        self.config_digest = config_digest
        self.every_s = every_s
        self.clock = clock
        self.on_save = on_save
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
        if self.on_save is not None:
            self.on_save()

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

