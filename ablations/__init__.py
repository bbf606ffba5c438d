"""Study specs, the demonstration quality ladder and tuned hyper-parameters, as data.

A package only so the files ship with the project: ``ABLATIONS_DIR`` is where they are,
in a checkout and in a non-editable install alike.
"""

from __future__ import annotations

from pathlib import Path

ABLATIONS_DIR = Path(__file__).resolve().parent
"""The folder of the ``*.toml`` specs, ``demo_levels.toml`` and ``tuned/``."""
TUNED_DIR = ABLATIONS_DIR / "tuned"
"""The committed tuned hyper-parameters (``<task>/<method>[-<level>].toml``), which study
specs and the paper read and ``benchmark.tune`` writes when told."""
