"""Where the commands write by default: under ``runs/`` (not tracked by git), never into
the committed record (``results/``, ``paper/``) unless ``--out`` names it."""

from __future__ import annotations

from pathlib import Path

COMMITTED_RECORD = Path("results")
"""The committed run records (relative to the working directory, the checkout's root)."""
RECORD_DIRS = (COMMITTED_RECORD, Path("paper"))
"""The tracked outputs: no command writes into them unless its ``--out`` says so."""
SCRATCH = Path("runs")
"""Where every command's default output goes (not tracked by git)."""


def outside_record(path: Path | str) -> Path:
    """``path``, or where a default output that would land in the committed record
    (:data:`RECORD_DIRS`, relative to the working directory) goes instead: the same path
    under ``runs/`` (``results/runs/summary.md`` -> ``runs/results/runs/summary.md``).
    Maintainers rewrite the record by passing ``--out`` explicitly."""
    path = Path(path)
    absolute = path.resolve()
    for record in RECORD_DIRS:
        root = record.resolve()
        if absolute == root or root in absolute.parents:
            return SCRATCH / absolute.relative_to(Path.cwd().resolve())
    return path
