"""The tuned-parameter files a study's tuned cells read: ``ablations/tuned/<task>/<method>
[-<level>].toml`` (``[params]``: config overrides; ``[tuning]``: how they were found),
written by :mod:`benchmark.tune`. Reading them needs no optuna."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from ablations import TUNED_DIR
from benchmark.common.seeding import TUNING_SEED_MIN
from benchmark.run.spec import RunSpec

DEFAULT_TUNED_ROOT = TUNED_DIR
"""The committed tuned parameters and importance plots, which study specs and the paper read:
the project's ``ablations/tuned``, wherever the command runs from."""
TUNED_SCHEMA_VERSION = 1
"""Schema version of the tuned-parameter TOML files."""

def tuned_params_path(task: str, method: str, demo_level: str | None = None,
                      root: Path | str = DEFAULT_TUNED_ROOT) -> Path:
    """``<root>/<task>/<method>[-<demo_level>].toml``."""
    return Path(root) / task / (method + (f"-{demo_level}" if demo_level else "") + ".toml")


def load_tuned_params(task: str, method: str, demo_level: str | None = None,
                      root: Path | str = DEFAULT_TUNED_ROOT) -> dict[str, Any]:
    """The ``[params]`` of the tuned-parameter file of a method on a task at a level,
    validated against the method's config (errors name the file and the field). Needs no
    optuna.

    The level's own file ``<method>-<level>.toml`` if there is one, else the method's file
    ``<method>.toml`` (tuned over several levels, for every level). A file may carry
    parameters tuned on another task: ``tuning.task`` is where they were tuned,
    ``tuning.applied_to_task`` the task the file is for (written by the tuning report)."""
    tried = [tuned_params_path(task, method, demo_level, root)]
    level_file = demo_level is not None and tried[0].exists()
    if demo_level is not None and not level_file:
        tried.append(tuned_params_path(task, method, None, root))
    path = tried[-1]
    if not path.exists():
        demos = f" --demos {demo_level}" if demo_level else ""
        looked = " or ".join(map(str, tried))
        raise FileNotFoundError(f"no tuned parameters for {method} on {task} (no file {looked}); "
                                f"make them with `nox -s tune -- --method "
                                f"{method} --task {task}{demos}` (or the tuning protocol: "
                                "`railbench tune halving`, ablations/tuning.toml)")
    params, tuning = _read_tuned_file(path, task, method)
    # Files of one level name it: tuning.demo_levels = [level] (tuning.demo_level before).
    levels = tuning.get("demo_levels", [tuning["demo_level"]] if "demo_level" in tuning
                        else [])
    if level_file and levels != [demo_level]:
        raise ValueError(f"{path}: field 'tuning.demo_levels': the file is for {levels!r}, "
                         f"asked for {[demo_level]!r}")
    try:
        RunSpec(method=method, task=task, seed=TUNING_SEED_MIN, budget_env_steps=0,
                demo_level=demo_level, config_overrides=params).method_config()
    except ValueError as error:
        raise ValueError(f"{path}: [params]: {error}") from error
    return params


def load_tuning_record(task: str, method: str,
                       root: Path | str = DEFAULT_TUNED_ROOT) -> dict[str, Any]:
    """The ``[tuning]`` table of a method's tuned file on a task (``<root>/<task>/<method>.toml``):
    how its parameters were found (objective, trial budget, the reference's and the best
    trial's values), checked as :func:`load_tuned_params` checks the file. Needs no optuna.
    Raises ``FileNotFoundError`` when the method has no tuned file there."""
    path = tuned_params_path(task, method, None, root)
    if not path.exists():
        raise FileNotFoundError(f"no tuned parameters for {method} on {task} (no file {path})")
    return _read_tuned_file(path, task, method)[1]


def _read_tuned_file(path: Path, task: str, method: str) -> tuple[dict[str, Any],
                                                                   dict[str, Any]]:
    """``[params]`` and ``[tuning]`` of a tuned file for ``method`` on ``task``; errors name
    the file and the field."""
    try:
        document = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path}: not valid TOML ({error})") from error
    if document.get("schema_version") != TUNED_SCHEMA_VERSION:
        raise ValueError(f"{path}: field 'schema_version': expected {TUNED_SCHEMA_VERSION}; "
                         f"got {document.get('schema_version')!r}")
    params = document.get("params")
    if not isinstance(params, dict):
        raise ValueError(f"{path}: field 'params': missing or not a table")
    tuning = document.get("tuning")
    if not isinstance(tuning, dict):
        raise ValueError(f"{path}: field 'tuning': missing or not a table")
    if tuning.get("method") != method:
        raise ValueError(f"{path}: field 'tuning.method': the file is for "
                         f"{tuning.get('method')!r}, asked for {method!r}")
    for_task = tuning.get("applied_to_task", tuning.get("task"))
    if for_task != task:
        name = "tuning.applied_to_task" if "applied_to_task" in tuning else "tuning.task"
        raise ValueError(f"{path}: field {name!r}: the file is for {for_task!r}, asked for "
                         f"{task!r}")
    return params, tuning
