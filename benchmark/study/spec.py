"""Study specs: a TOML file in ``ablations/`` -> typed, validated data -> the grid of runs.

A study is tasks x methods x demonstration levels x seeds. A spec names them, the
env-step budget and the evaluation protocol, and per method its config overrides
(and whether to use the tuned hyper-parameters of ``ablations/tuned/``)::

    schema_version = 1
    name = "smoke"
    tasks = ["Push"]
    demo_levels = ["expert", "poor"]
    seeds = [0]
    budget_env_steps = 1000          # or a table per task: {Push = 200000}; a task left
                                     # out gets its registered default (tasks.registry)
    [evaluation]
    every_env_steps = 500
    episodes = 5
    [methods.rail]
    overrides = {updates_per_cycle = 10}
    [methods.bc]
    budget_env_steps = 0             # per-method settings replace the study's
    [methods.rail-no-vr]
    demo_levels_per_task = {PickAndPlace = ["poor"]}   # levels on one task
    [methods.gail]
    tasks = ["Push"]                 # only some of the study's tasks

Methods that use no demonstrations get one run per task and seed (no level). Every
error names the file and the field, e.g. ``ablations/x.toml: methods.rail.overrides:
unknown config field(s) ['lr']``.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import ablations
import tasks
from benchmark.common.extras import require_task_extra
from benchmark.common.seeding import TUNING_SEED_MIN
from benchmark.core.config import config_from_mapping
from benchmark.core.evaluation import (
    DEFAULT_EVAL_EPISODES,
    DEFAULT_EVAL_EVERY_ENV_STEPS,
    DEFAULT_KEEP_POLICIES_AT,
)
from benchmark.methods.registry import get_method
from benchmark.run.spec import RunSpec, merge_tables

STUDY_SCHEMA_VERSION = 1
ABLATIONS_DIR = ablations.ABLATIONS_DIR
"""Where profiles (``<profile>.toml``) live."""
TUNED_DIR = ablations.TUNED_DIR
"""Tuned hyper-parameters (``<task>/<method>[-<level>].toml``, written by benchmark.tune)."""


@dataclasses.dataclass(frozen=True)
class EvaluationSpec:
    """The evaluation protocol of every run of the study (docs/design.md section 5)."""

    every_env_steps: int = DEFAULT_EVAL_EVERY_ENV_STEPS
    """Env steps between evaluations."""
    episodes: int = DEFAULT_EVAL_EPISODES
    """Deterministic test episodes per evaluation (seeds disjoint from training)."""
    final_episodes: int | None = None
    """Test episodes of the last evaluation, at the end of the budget (None: ``episodes``)."""
    keep_policies_at: tuple[int, ...] = DEFAULT_KEEP_POLICIES_AT
    """Env steps whose policy each run keeps as a file (the first evaluation at or past
    each; the final policy is always kept). Not part of a run's identity: it decides no
    number."""


@dataclasses.dataclass(frozen=True)
class MethodEntry:
    """One method of the study; unset fields take the study-wide value."""

    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Method config fields that differ from the method's defaults."""
    tuned: bool = False
    """Apply ``ablations/tuned/<task>/<method>[-<level>].toml`` (explicit overrides win)."""
    demo_levels: tuple[str, ...] | None = None
    """Demonstration levels for this method (default: the study's)."""
    demo_levels_per_task: Mapping[str, tuple[str, ...]] = dataclasses.field(
        default_factory=dict)
    """Levels on particular tasks, replacing ``demo_levels`` there (e.g.
    ``{PickAndPlace = ["poor"]}``: an ablation run at one level only on the costlier task)."""
    tasks: tuple[str, ...] | None = None
    """The study's tasks this method runs on (default: all of them)."""
    budget_env_steps: int | None = None
    """Env-step budget for this method (default: the study's; 0 for ``bc``)."""
    evaluation: EvaluationSpec | None = None
    """Evaluation protocol for this method (default: the study's)."""
    seeds_per_cell: Mapping[str, tuple[int, ...]] = dataclasses.field(default_factory=dict)
    """Only these cells, each at its own seeds: ``{"Push/expert" = [3, 4, 5]}`` (``Push``
    for a method without demonstrations), replacing the levels and the study's seeds (a
    power plan's extra seeds, ``ablations/power.toml``)."""

    def levels_on(self, task: str, study_levels: tuple[str, ...]) -> tuple[str, ...]:
        """The demonstration levels this method runs at on ``task``."""
        if self.seeds_per_cell:
            return tuple(dict.fromkeys(cell.split("/", 1)[1] for cell in self.seeds_per_cell
                                       if cell.split("/", 1)[0] == task and "/" in cell))
        default = self.demo_levels if self.demo_levels is not None else study_levels
        return self.demo_levels_per_task.get(task, default)

    def seeds_on(self, task: str, level: str | None,
                 study_seeds: tuple[int, ...]) -> tuple[int, ...]:
        """The seeds of this method's cell ``task``/``level`` (the study's, or its own)."""
        if not self.seeds_per_cell:
            return study_seeds
        return tuple(self.seeds_per_cell.get(f"{task}/{level}" if level else task, ()))


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """A whole study: what to run, how long, and how to evaluate."""

    name: str
    """Study name (the ``study`` column of the results table)."""
    tasks: tuple[str, ...]
    """Registered task names (``tasks.task_names()``: Push, PickAndPlace, Reach,
    FetchPush-v4, FetchPickAndPlace-v4, and any a plugin registers)."""
    methods: Mapping[str, MethodEntry]
    """Registered method names (``railbench methods``) and their settings."""
    seeds: tuple[int, ...]
    """Root seeds of the runs (each method, task and level is run once per seed)."""
    budget_env_steps: Mapping[str, int]
    """Env-step budget per task (in the file: an integer for all, or a table; a task it
    leaves out gets its registration's ``default_budget_env_steps``)."""
    demo_levels: tuple[str, ...] = ()
    """Demonstration quality levels (for methods that use demonstrations)."""
    demo_episodes: int = 100
    """Episodes per demonstration dataset."""
    demo_seed: int = 0
    """Root seed of every demonstration dataset (shared by all training seeds)."""
    evaluation: EvaluationSpec = EvaluationSpec()
    """Evaluation protocol."""
    plugins: tuple[str, ...] = ()
    """Modules imported before methods are looked up (third-party methods registering
    themselves on import; entry points need no listing here)."""
    description: str = ""
    """What the study is for (free text)."""
    schema_version: int = STUDY_SCHEMA_VERSION
    """Version of this file format."""


@dataclasses.dataclass(frozen=True)
class PlannedRun:
    """One cell of the grid: the run's spec and its directory name in the study."""

    spec: RunSpec
    directory_name: str
    keep_policies_at: tuple[int, ...] = DEFAULT_KEEP_POLICIES_AT
    """The evaluation section's ``keep_policies_at`` (what the run keeps, not who it is)."""

    @property
    def run_id(self) -> str:
        return self.spec.run_id


class StudySpecError(ValueError):
    """A study spec that cannot be run; the message names the file and field."""


def _fail(source: str, field: str, message: str) -> StudySpecError:
    return StudySpecError(f"{source}: {field}: {message}")


def import_plugins(modules: tuple[str, ...]) -> None:
    """Import the spec's plugin modules (each registers its methods)."""
    import importlib

    for module in modules:
        importlib.import_module(module)


def parse_study_spec(data: Mapping[str, Any], source: str = "<spec>") -> StudySpec:
    """A validated :class:`StudySpec` from a TOML mapping (errors name ``source``)."""
    data = dict(data)
    version = data.get("schema_version", STUDY_SCHEMA_VERSION)
    if version != STUDY_SCHEMA_VERSION:
        raise _fail(source, "schema_version", f"expected {STUDY_SCHEMA_VERSION}; got {version!r}")
    known = {field.name for field in dataclasses.fields(StudySpec)}
    for required in ("name", "tasks", "methods", "seeds"):
        if required not in data:
            unknown = sorted(set(data) - known)
            close = difflib.get_close_matches(required, unknown, n=1)
            hint = (f"; the spec has an unknown key {close[0]!r}: a misspelling?" if close
                    else f"; unknown key(s): {unknown}" if unknown else "")
            raise _fail(source, required, f"missing (required){hint}")
    try:
        import_plugins(tuple(data.get("plugins", ())))
    except ImportError as error:
        raise _fail(source, "plugins", str(error)) from error
    methods_table = data.pop("methods")
    if not isinstance(methods_table, Mapping) or not methods_table:
        raise _fail(source, "methods", "expected a non-empty table of method names")
    budget = data.pop("budget_env_steps", {})
    task_names = data.get("tasks")
    known_tasks = list(tasks.task_names())
    if not isinstance(task_names, list) or not task_names:
        raise _fail(source, "tasks", f"expected a non-empty list of {known_tasks}")
    for task in task_names:
        if task not in known_tasks:
            raise _fail(source, "tasks", f"unknown task {task!r}; known: {known_tasks}")
        require_task_extra(task)
    if isinstance(budget, int) and not isinstance(budget, bool):
        budget = {task: budget for task in task_names}
    if not isinstance(budget, Mapping) or not set(budget) <= set(task_names):
        raise _fail(source, "budget_env_steps",
                    f"expected an integer or a table of integers for some of the tasks "
                    f"{task_names}")
    # A task the table leaves out runs at its registration's default budget.
    budget = {task: budget[task] if task in budget
              else tasks.get_registration(task).default_budget_env_steps
              for task in task_names}
    for task, steps in budget.items():
        if steps is None:
            raise _fail(source, f"budget_env_steps.{task}",
                        f"missing, and task {task!r} has no default budget: give one")
    for task, steps in budget.items():
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
            raise _fail(source, f"budget_env_steps.{task}", f"expected an integer >= 0; "
                                                            f"got {steps!r}")
    try:
        spec = config_from_mapping(StudySpec, {**data, "methods": {},
                                               "budget_env_steps": {}})
    except (ValueError, TypeError) as error:
        raise _fail(source, "(top level)", str(error)) from error
    methods: dict[str, MethodEntry] = {}
    for name, entry in methods_table.items():
        try:
            method = get_method(name)
        except (KeyError, ValueError) as error:
            raise _fail(source, f"methods.{name}", str(error)) from error
        if not isinstance(entry, Mapping):
            raise _fail(source, f"methods.{name}", "expected a table")
        if not isinstance(entry.get("overrides", {}), Mapping):
            raise _fail(source, f"methods.{name}.overrides", "expected a table of config fields")
        try:
            methods[name] = config_from_mapping(MethodEntry, entry)
        except (ValueError, TypeError) as error:
            raise _fail(source, f"methods.{name}", str(error)) from error
        methods[name] = _check_method_tasks(methods[name], tuple(task_names),
                                            f"{source}: methods.{name}")
        for task in methods[name].tasks or task_names:
            if methods[name].seeds_per_cell:
                continue  # the cells are named one by one
            if method.uses_demos and not methods[name].levels_on(task, spec.demo_levels):
                raise _fail(source, f"methods.{name}.demo_levels",
                            f"the method uses demonstrations: give demo levels (on {task}) here "
                            "or for the study")
    spec = dataclasses.replace(spec, methods=methods, budget_env_steps=dict(budget))
    _check_values(spec, source)
    return spec


def _check_method_tasks(entry: MethodEntry, study_tasks: tuple[str, ...],
                        where: str) -> MethodEntry:
    """``entry`` with its per-task levels as tuples, its tasks checked against the study's."""
    if entry.tasks is not None:
        unknown = sorted(set(entry.tasks) - set(study_tasks))
        if unknown or not entry.tasks:
            raise StudySpecError(f"{where}.tasks: expected some of the study's tasks "
                                 f"{list(study_tasks)}; got {list(entry.tasks)}")
    per_task = entry.demo_levels_per_task
    if not isinstance(per_task, Mapping):
        raise StudySpecError(f"{where}.demo_levels_per_task: expected a table of task = "
                             "[levels]")
    levels: dict[str, tuple[str, ...]] = {}
    for task, task_levels in per_task.items():
        if task not in (entry.tasks or study_tasks):
            raise StudySpecError(f"{where}.demo_levels_per_task.{task}: not a task this "
                                 f"method runs on ({list(entry.tasks or study_tasks)})")
        if not isinstance(task_levels, list | tuple) or not all(
                isinstance(level, str) for level in task_levels):
            raise StudySpecError(f"{where}.demo_levels_per_task.{task}: expected a list of "
                                 f"levels; got {task_levels!r}")
        levels[task] = tuple(task_levels)
    seeds: dict[str, tuple[int, ...]] = {}
    for cell, cell_seeds in dict(entry.seeds_per_cell).items():
        task = cell.split("/", 1)[0]
        if task not in (entry.tasks or study_tasks):
            raise StudySpecError(f"{where}.seeds_per_cell.{cell}: expected 'task/level' (or "
                                 f"'task' without demonstrations) of a task this method runs "
                                 f"on ({list(entry.tasks or study_tasks)})")
        if not isinstance(cell_seeds, list | tuple) or not all(
                isinstance(seed, int) and not isinstance(seed, bool)
                and 0 <= seed < TUNING_SEED_MIN for seed in cell_seeds):
            raise StudySpecError(f"{where}.seeds_per_cell.{cell}: expected a list of seeds in "
                                 f"[0, {TUNING_SEED_MIN}); got {cell_seeds!r}")
        seeds[cell] = tuple(cell_seeds)
    return dataclasses.replace(entry, demo_levels_per_task=levels, seeds_per_cell=seeds)


def _check_values(spec: StudySpec, source: str) -> None:
    from benchmark.demos import quality

    if not spec.seeds:
        raise _fail(source, "seeds", "expected at least one seed")
    if len(set(spec.seeds)) != len(spec.seeds):
        raise _fail(source, "seeds", f"seeds repeat: {list(spec.seeds)}")
    for seed in spec.seeds:
        if not 0 <= seed < TUNING_SEED_MIN:
            raise _fail(source, "seeds", f"seed {seed} outside [0, {TUNING_SEED_MIN}) "
                        f"(seeds >= {TUNING_SEED_MIN} are reserved for tuning)")
    levels = [*spec.demo_levels, *(level for entry in spec.methods.values()
                                   for level in (entry.demo_levels or ())),
              *(level for entry in spec.methods.values()
                for task_levels in entry.demo_levels_per_task.values() for level in task_levels)]
    for level in levels:
        if level not in quality.LEVELS:
            raise _fail(source, "demo_levels", f"unknown level {level!r}; "
                                               f"known: {list(quality.LEVELS)}")
    evaluations = [("evaluation", spec.evaluation)] + [
        (f"methods.{name}.evaluation", entry.evaluation)
        for name, entry in spec.methods.items() if entry.evaluation is not None]
    for field, evaluation in evaluations:
        if evaluation.every_env_steps <= 0 or evaluation.episodes <= 0:
            raise _fail(source, field, "every_env_steps and episodes must be > 0")
        if evaluation.final_episodes is not None and evaluation.final_episodes <= 0:
            raise _fail(source, field, "final_episodes must be > 0")
        if any(not isinstance(at, int) or isinstance(at, bool) or at <= 0
               for at in evaluation.keep_policies_at):
            raise _fail(source, field, f"keep_policies_at must be env steps > 0; got "
                                       f"{list(evaluation.keep_policies_at)}")
    if spec.demo_episodes <= 0:
        raise _fail(source, "demo_episodes", f"expected > 0; got {spec.demo_episodes}")


def load_study_spec(path: Path | str) -> StudySpec:
    """Read and validate a spec file (errors name the file and field)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise
    except tomllib.TOMLDecodeError as error:
        raise StudySpecError(f"{path}: not valid TOML ({error})") from error
    return parse_study_spec(data, str(path))


def resolve_spec_path(spec: str | Path) -> Path:
    """A spec file path, or a profile name: any ``ablations/<name>.toml`` (``smoke``,
    ``reduced``, ``paper``, ``tuned``, ``fetch-crosscheck``, ...)."""
    path = Path(spec)
    if path.suffix == ".toml" or path.is_file():
        return path
    profile = ABLATIONS_DIR / f"{spec}.toml"
    if not profile.exists():
        known = sorted(p.stem for p in ABLATIONS_DIR.glob("*.toml") if p.stem != "demo_levels")
        raise FileNotFoundError(f"no spec file {spec!r} and no profile of that name; "
                                f"profiles: {known}")
    return profile


def _tuned_overrides(task: str, method: str, level: str | None) -> dict[str, Any]:
    from benchmark.study.tuned_params import load_tuned_params

    return dict(load_tuned_params(task, method, level, root=TUNED_DIR))


def expand_runs(spec: StudySpec) -> list[PlannedRun]:
    """The study's runs, one per grid cell, seed-major (all cells at the first seed, then at
    the next...): a study stopped early has every cell at some seeds."""
    planned: list[PlannedRun] = []
    for task in spec.tasks:
        for name, entry in spec.methods.items():
            if entry.tasks is not None and task not in entry.tasks:
                continue
            levels: tuple[str | None, ...] = (
                entry.levels_on(task, spec.demo_levels) if get_method(name).uses_demos
                else (None,))
            evaluation = entry.evaluation or spec.evaluation
            budget = (entry.budget_env_steps if entry.budget_env_steps is not None
                      else spec.budget_env_steps[task])
            for level in levels:
                overrides = merge_tables(
                    _tuned_overrides(task, name, level) if entry.tuned else {}, entry.overrides)
                for seed in entry.seeds_on(task, level, spec.seeds):
                    run = RunSpec(method=name, task=task, seed=seed, budget_env_steps=budget,
                                  demo_level=level, demo_episodes=spec.demo_episodes,
                                  demo_seed=spec.demo_seed, config_overrides=overrides,
                                  eval_every_env_steps=evaluation.every_env_steps,
                                  eval_episodes=evaluation.episodes,
                                  eval_final_episodes=evaluation.final_episodes)
                    try:
                        run.method_config()
                    except (ValueError, TypeError) as error:
                        raise StudySpecError(f"{spec.name}: methods.{name}.overrides: "
                                             f"{error}") from error
                    label = "-".join(filter(None, (task, name, level)))
                    planned.append(PlannedRun(run, f"{label}-s{seed}-{run.run_id}",
                                              tuple(evaluation.keep_policies_at)))
    order = sorted({p.spec.seed for p in planned}, key=lambda s: (s not in spec.seeds,
                                                                   spec.seeds.index(s)
                                                                   if s in spec.seeds else s))
    return sorted(planned, key=lambda p: order.index(p.spec.seed))  # stable


def spec_digest(spec: StudySpec) -> str:
    """Hash of the expanded grid (its run ids): two specs with equal digests run the same
    runs."""
    ids = sorted(run.run_id for run in expand_runs(spec))
    return hashlib.sha256(json.dumps([spec.name, ids]).encode()).hexdigest()[:12]


def toml_value(value: Any) -> str:
    """A TOML value (inline tables for mappings) of a plain Python value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string is a JSON string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(item) for item in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}"
                               for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {value!r}")


def study_spec_toml(spec: StudySpec, header: str = "") -> str:
    """A spec file that :func:`load_study_spec` reads back as ``spec`` (for studies made
    in code, e.g. a method joining the leaderboard under a profile's protocol)."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    top = {"schema_version": spec.schema_version, "name": spec.name,
           "description": spec.description, "tasks": spec.tasks,
           "demo_levels": spec.demo_levels, "seeds": spec.seeds,
           "budget_env_steps": dict(spec.budget_env_steps),
           "demo_episodes": spec.demo_episodes, "demo_seed": spec.demo_seed,
           "plugins": spec.plugins}
    lines += [f"{key} = {toml_value(value)}" for key, value in top.items()]
    evaluation = {k: v for k, v in dataclasses.asdict(spec.evaluation).items() if v is not None}
    lines += ["", "[evaluation]", *(f"{k} = {toml_value(v)}" for k, v in evaluation.items())]
    for name, entry in spec.methods.items():
        lines += ["", f"[methods.{json.dumps(name)}]"]
        for field in dataclasses.fields(MethodEntry):
            value = getattr(entry, field.name)
            if value is None or value == field.default or (
                    field.name in ("overrides", "demo_levels_per_task", "seeds_per_cell")
                    and not value):
                continue
            if field.name == "evaluation":
                value = {k: v for k, v in dataclasses.asdict(value).items() if v is not None}
            lines.append(f"{field.name} = {toml_value(value)}")
    return "\n".join(lines) + "\n"
