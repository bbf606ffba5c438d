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

import contextlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from benchmark.common.fileio import atomic_write_bytes, temp_prefix
from benchmark.core.evaluation import EvaluationRecord

if TYPE_CHECKING:
    from benchmark.run.spec import RunSpec

RUN_SCHEMA_VERSION = 3
"""3: evaluation records keep their test-episode count (in 2 a diagnostic named
``episodes`` overwrote it in curve.jsonl); 2: ``run_id`` hashes the spec and the resolved
method config (1: the spec alone)."""


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_bytes(path, (json.dumps(data, indent=2, sort_keys=True) + "\n").encode())


def find_run_directories(root: Path | str) -> list[Path]:
    """Every run directory (a folder holding run.json) under ``root``, itself included,
    sorted by path: the one way the package finds runs. Nothing in a folder whose name
    starts with a dot below ``root``: those are hidden, or a whole run directory that a
    killed writer staged beside the real one (``.<name>.<random>``,
    :mod:`benchmark.run.snapshot`), which is no second run."""
    root = Path(root)
    return [run_file.parent for run_file in sorted(root.rglob("run.json"))
            if not any(part.startswith(".") for part in run_file.parent.relative_to(root).parts)]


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
    """Delete the temp files of atomic writes a killed process left beside ``<name>``:
    ``.<name>.<random><suffix>`` as :func:`benchmark.common.fileio.atomic_output` names them
    (``.<name>.<random>`` from older writers), where ``<name>`` is a run file (present or
    not) or a file present; only the process that claims a run calls this. The removed
    paths (none where ``directory`` does not exist yet)."""
    if not directory.is_dir():
        return []
    names = {*RUN_FILES, *(p.name for p in directory.iterdir())}
    removed = []
    for path in directory.glob(".*.*"):
        if path.is_file() and any(path.name.startswith(temp_prefix(name)) for name in names):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


RUN_FILES = ("run.json", "curve.jsonl", "status.json", "checkpoint.pt")
"""The files of a run directory."""


def read_status(directory: Path) -> dict[str, Any]:
    """The run's status, or ``{"state": "pending"}`` if it never started."""
    path = Path(directory) / "status.json"
    return json.loads(path.read_text()) if path.exists() else {"state": "pending"}


PROGRESS_FILE = "progress.json"
"""The env steps a training run has reached, rewritten every few seconds between
evaluations (``benchmark.run.train.PROGRESS_EVERY_S``; status.json changes only at
evaluations)."""


def read_progress(directory: Path) -> int:
    """The env steps a run has reached: its progress file's, or its status's if later."""
    steps = int(read_status(directory).get("env_steps", 0))
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        steps = max(steps, int(json.loads((directory / PROGRESS_FILE).read_text())["env_steps"]))
    return steps


POLICIES_DIR = "policies"
"""Where a run keeps its policy files (:mod:`benchmark.core.policy`), listed with their
checksums under ``policies`` in run.json."""


def policy_label(env_steps: int) -> str:
    """A kept policy's name: ``50k`` (or the raw env steps off the thousands)."""
    return f"{env_steps // 1000}k" if env_steps % 1000 == 0 else str(env_steps)


def default_run_directory(spec: RunSpec, root: Path | str = "runs") -> Path:
    """``runs/<task>/<method>[-<level>]/seed<k>-<budget>``."""
    name = spec.method + (f"-{spec.demo_level}" if spec.demo_level else "")
    return Path(root) / spec.task / name / f"seed{spec.seed}-{spec.budget_env_steps}"

