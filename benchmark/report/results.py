"""Run directories -> one tidy long table (a row per evaluation of each run), as Parquet.

The table is derived, never edited: :func:`build_results_table` finds every run
directory (a ``run.json``) under a root, joins each evaluation record of its curve
with the run's spec, demonstrations and provenance, and writes ``results.parquet``
atomically. Diagnostics become ``diag_<name>`` columns (missing where a method has
no such diagnostic).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import pandas as pd

from benchmark.common.fileio import atomic_write_bytes
from benchmark.run.directory import (
    find_run_directories,
    read_curve,
    read_run_record,
    read_status,
    uncommitted_segments,
)
from benchmark.run.spec import recorded_run_id

RESULTS_SCHEMA_VERSION = 1
KEY_COLUMNS = ["study", "task", "method", "demo_level", "seed", "env_steps"]
"""A row's identity: sorted by these, the table does not depend on the file system's order."""


def _study_names(root: Path) -> dict[Path, str]:
    """Run directory -> study name, from every ``study.json`` under ``root``."""
    names: dict[Path, str] = {}
    for index_path in sorted(root.rglob("study.json")):
        index = json.loads(index_path.read_text())
        for run in index.get("runs", []):
            names[(index_path.parent / run["directory"]).resolve()] = str(index.get("name"))
    return names


def run_rows(directory: Path, study: str, root: Path | None = None) -> list[dict[str, Any]]:
    """The rows of one run directory (an empty list for a run with no evaluation yet);
    ``run_directory`` is relative to ``root`` when given."""
    run = read_run_record(directory)
    spec = run["spec"]
    provenance = run["provenance"]
    demonstrations = run.get("demonstrations") or {}
    packages = provenance.get("packages", {})
    state = read_status(directory)["state"]
    base = {
        "study": study, "task": spec["task"], "method": spec["method"],
        "demo_level": spec.get("demo_level"),
        "demo_success_rate": demonstrations.get("success_rate"),
        "seed": spec["seed"], "budget_env_steps": spec["budget_env_steps"],
        "run_id": recorded_run_id(run), "run_state": state,
        "run_directory": str(directory.relative_to(root) if root else directory),
        "git_commit": provenance.get("git", {}).get("commit"),
        "git_dirty": provenance.get("git", {}).get("dirty"),
        "code_sha256": provenance.get("code_sha256"),
        "segments": len(run.get("segments") or [provenance]),
        "uncommitted_segments": uncommitted_segments(run),
        "packages": json.dumps(packages, sort_keys=True),
        "torch_version": packages.get("torch"), "mujoco_version": packages.get("mujoco"),
        "host": provenance.get("host", {}).get("hostname"),
        "cpu": provenance.get("host", {}).get("cpu"),
    }
    rows = []
    for record in read_curve(directory):
        row = {**base, "env_steps": record.env_steps, "success_rate": record.success_rate,
               "mean_return": record.mean_return,
               "mean_final_distance": record.mean_final_distance,
               "wall_s": record.wall_s, "eval_episodes": test_episodes(run, record)}
        row.update({f"diag_{name}": value for name, value in record.diagnostics.items()})
        rows.append(row)
    return rows


def test_episodes(run: dict[str, Any], record: Any) -> int:
    """Test episodes behind a record. Records before run.json schema 3 lost the count to a
    diagnostic named ``episodes`` (the training episodes so far); the spec still says it."""
    if run.get("schema_version", 1) >= 3:
        return int(record.episodes)
    spec = run["spec"]
    final = spec.get("eval_final_episodes")
    if final is not None and record.env_steps >= spec["budget_env_steps"]:
        return int(final)
    return int(spec["eval_episodes"])


def _run_directories(root: Path, study: str | None) -> list[tuple[Path, str]]:
    """(run directory, study name): a study directory's indexed runs, else every run
    directory under ``root`` (named by the ``study.json`` that lists it, if any)."""
    if (root / "study.json").exists():
        index = json.loads((root / "study.json").read_text())
        return [(root / run["directory"], str(index.get("name"))) for run in index["runs"]
                if (root / run["directory"] / "run.json").exists()]
    names = _study_names(root)
    fallback = study or root.resolve().name
    return [(directory, names.get(directory.resolve(), fallback))
            for directory in find_run_directories(root)]


def collect_results(root: Path | str, study: str | None = None) -> pd.DataFrame:
    """Every evaluation of every run under ``root`` as one DataFrame, sorted by
    :data:`KEY_COLUMNS`. For a study directory: the runs of its index. ``study`` names
    runs that no ``study.json`` lists (default: the root folder's name)."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such folder")
    rows: list[dict[str, Any]] = []
    for directory, name in _run_directories(root, study):
        rows.extend(run_rows(directory, name, root))
    if not rows:
        raise ValueError(f"{root}: no run directories with evaluation records")
    table = pd.DataFrame(rows)
    diag = sorted(c for c in table.columns if c.startswith("diag_"))
    table = table[[c for c in table.columns if not c.startswith("diag_")] + diag]
    table["demo_level"] = table["demo_level"].astype("string")
    return table.sort_values(KEY_COLUMNS, na_position="first", kind="stable",
                             ignore_index=True)


def build_results_table(root: Path | str, out: Path | str | None = None,
                        study: str | None = None) -> Path:
    """Write ``collect_results(root)`` to ``out`` (default ``ROOT/results.parquet``)."""
    table = collect_results(root, study)
    out = Path(out) if out is not None else Path(root) / "results.parquet"
    buffer = io.BytesIO()
    table.to_parquet(buffer, index=False)
    atomic_write_bytes(out, buffer.getvalue())
    return out


def read_results_table(path: Path | str) -> pd.DataFrame:
    """A table written by :func:`build_results_table`."""
    return pd.read_parquet(path)
