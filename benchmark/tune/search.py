"""The search of one tuning study (the tuning as a whole: :mod:`benchmark.tune`): what is
tuned under which protocol (:class:`TuneConfig`), each method's search space, the trial
objective, and a trial's runs trained and reported to the pruner (:func:`make_objective`);
:func:`reference_params`, the parameters that give back a method's defaults."""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import re
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from benchmark.common.seeding import TUNING_SEED_MIN
from benchmark.core.config import require
from benchmark.core.evaluation import DEFAULT_EVAL_EVERY_ENV_STEPS, EvaluationRecord
from benchmark.methods.registry import get_method
from benchmark.run.spec import RunSpec
from benchmark.run.train import NonFiniteLossError, train_run

if TYPE_CHECKING:
    import optuna

DEFAULT_TRIALS = 20
"""Trials per study, the same for every method (finished ones: complete or pruned)."""
DEFAULT_BUDGET_ENV_STEPS = 50_000
"""Training env steps of each tuning run, the same for every method."""
TUNING_EVAL_EPISODES = 10
"""Test episodes per evaluation of a tuning run: fewer than the protocol's
(``benchmark.core.evaluation.DEFAULT_EVAL_EPISODES``), as a trial ranks configurations and is not
a result; evaluations come as often as in the protocol (``DEFAULT_EVAL_EVERY_ENV_STEPS``)."""
DEFAULT_SEEDS: tuple[int, ...] = (10_000, 10_001)
"""Run seeds of every trial."""
DEFAULT_OUT_DIR = Path("runs/tuning")
"""Where the studies' journals and trial run directories go (not committed)."""
DEFAULT_TUNED_OUT = Path("runs/tuned")
"""Where a tuning writes its best parameters unless told (``--tuned-dir ablations/tuned``:
the committed files the specs read, which maintainers write on purpose)."""
ATTEMPT_WALL_ATTR = "attempt_wall_s"
"""Trial user attribute: wall-clock seconds its worker (one core) spent on this attempt,
updated at every evaluation; what ``railbench tune report`` counts as core time."""

SearchSpace = Callable[["optuna.Trial"], dict[str, object]]
"""Samples one trial's config overrides (fields of the method's config dataclass)."""


# ----- search spaces -------------------------------------------------------------------------
def search_space_for(method_name: str) -> SearchSpace:
    """The search space of a registered method: its ``search_space(trial)`` attribute."""
    method = get_method(method_name)
    space = getattr(method, "search_space", None)
    if space is None or not callable(space):
        raise ValueError(f"method {method_name!r} declares no search space: give it a "
                         "search_space(trial) -> dict of config overrides (as "
                         "benchmark/methods/ddpg_her.py does)")
    return space


# ----- config --------------------------------------------------------------------------------
_STUDY_NAME = re.compile(r"[A-Za-z0-9_.-]+\Z")


OBJECTIVES = ("auc", "last_evaluations")
"""Trial objectives: ``auc`` (benchmark.report.metrics: area under each run's success curve
over the trial budget, divided by it; for an offline method with budget 0, its single
evaluation's success) or ``last_evaluations`` (mean success of each run's last
``objective_last_evaluations`` evaluations). Either is averaged over the trial's runs."""


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """One tuning study: what is tuned, under which protocol, and where it is kept."""

    method: str
    """Registered method name."""
    task: str
    """Task name (Push, PickAndPlace, Reach)."""
    demo_levels: tuple[str, ...] = ()
    """Demonstration quality levels of every trial (one run per level and seed); empty for
    methods without demonstrations."""
    trials: int = DEFAULT_TRIALS
    """Finished trials (complete or pruned) the study should hold; a rerun adds the rest."""
    budget_env_steps: int = DEFAULT_BUDGET_ENV_STEPS
    """Training env steps of each run."""
    eval_every_env_steps: int = DEFAULT_EVAL_EVERY_ENV_STEPS
    """Env steps between evaluations (each one is reported to the pruner)."""
    eval_episodes: int = TUNING_EVAL_EPISODES
    """Deterministic test episodes per evaluation."""
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    """Run seeds of every trial (each >= TUNING_SEED_MIN: never an evaluation seed)."""
    demo_episodes: int = 100
    """Demonstration episodes of each run."""
    demo_seed: int = 0
    """Root seed of the demonstration dataset."""
    base_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Fixed config overrides under the sampled ones (e.g. a cheaper network for a test);
    recorded in the output, not part of ``[params]``."""
    objective: str = "last_evaluations"
    """The trial objective, one of :data:`OBJECTIVES`."""
    objective_last_evaluations: int = 3
    """With ``objective = "last_evaluations"``: a run's score is its mean success rate over
    its last this-many evaluations."""
    storage: str | None = None
    """Optuna storage: an RDB URL (``sqlite:///x.db``, ``postgresql://...``) or a journal
    file path; None: ``<out_dir>/<study_name>/journal.log``."""
    study_name: str | None = None
    """Optuna study name; None: ``<method>-<task>[-<demo_level>]`` (the level only when the
    study has exactly one)."""
    out_dir: Path = DEFAULT_OUT_DIR
    """Folder of the default journal and of the trials' run directories."""
    tuned_root: Path = DEFAULT_TUNED_OUT
    """Folder the tuned-parameter files and importance plots are written to."""
    sampler_seed: int = 0
    """Root seed of the TPE sampler (give each worker of a shared study its own)."""
    sampler_startup_trials: int = 10
    """Trials sampled at random before TPE models the results."""
    sampler_multivariate: bool = False
    """Multivariate TPE (one joint density over the parameters, not one per parameter)."""
    sampler_constant_liar: bool = False
    """TPE treats running trials as bad ones, so workers sharing a study do not propose the
    same point while the other's trial runs."""
    pruner_startup_trials: int = 5
    """Finished trials before the median pruner prunes anything."""
    pruner_warmup_evaluations: int = 2
    """Evaluations of a trial (over its runs, in order) before it may be pruned."""
    enqueue_reference: bool = False
    """Trial 0 of a new study is the method's reference parameters (its config defaults of
    the searched fields, :func:`reference_params`), so default and tuned are scored alike."""
    heartbeat_interval_s: int = 60
    """RDB storages: seconds between a running trial's heartbeats."""
    heartbeat_grace_s: int = 300
    """RDB storages: a running trial without a heartbeat for this long belongs to a dead
    worker: it is failed, and its parameters are retried once (in its own directory, so its
    finished runs are kept)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "seeds", tuple(self.seeds))
        object.__setattr__(self, "demo_levels", tuple(self.demo_levels))
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        object.__setattr__(self, "tuned_root", Path(self.tuned_root))
        object.__setattr__(self, "base_overrides", dict(self.base_overrides))
        require(self.trials >= 1, "trials", f"must be >= 1; got {self.trials}")
        require(self.budget_env_steps >= 0, "budget_env_steps",
                 f"must be >= 0; got {self.budget_env_steps}")
        for name in ("eval_every_env_steps", "eval_episodes", "demo_episodes",
                     "objective_last_evaluations", "heartbeat_interval_s"):
            require(getattr(self, name) >= 1, name, f"must be >= 1; got {getattr(self, name)}")
        require(self.heartbeat_grace_s > self.heartbeat_interval_s, "heartbeat_grace_s",
                 f"must exceed heartbeat_interval_s ({self.heartbeat_interval_s}); got "
                 f"{self.heartbeat_grace_s}")
        for name in ("sampler_startup_trials", "pruner_startup_trials",
                     "pruner_warmup_evaluations"):
            require(getattr(self, name) >= 0, name, f"must be >= 0; got {getattr(self, name)}")
        require(self.objective in OBJECTIVES, "objective",
                 f"expected one of {list(OBJECTIVES)}; got {self.objective!r}")
        require(len(self.seeds) > 0, "seeds", "need at least one tuning seed")
        require(all(isinstance(s, int) and not isinstance(s, bool) for s in self.seeds),
                 "seeds", f"need integers; got {list(self.seeds)}")
        require(len(set(self.seeds)) == len(self.seeds), "seeds",
                 f"need distinct seeds; got {list(self.seeds)}")
        low = sorted(s for s in self.seeds if s < TUNING_SEED_MIN)
        require(not low, "seeds", f"tuning seeds must be >= {TUNING_SEED_MIN}, disjoint from "
                 f"the evaluation studies' seeds (0, 1, ...); got {low}")
        require(len(set(self.demo_levels)) == len(self.demo_levels), "demo_levels",
                 f"need distinct levels; got {list(self.demo_levels)}")
        require(self.study_name is None or bool(_STUDY_NAME.match(self.study_name)),
                 "study_name", f"need letters, digits, '_', '.', '-' (it names a folder); "
                 f"got {self.study_name!r}")
        # Method, task, demo levels and the fixed overrides, before a study is created.
        for level, seed in self.runs:
            self.run_spec(seed, {}, level).method_config()
        if self.demo_levels:
            from benchmark.demos import quality

            for level in self.demo_levels:
                quality.get_level(self.task, level)

    @property
    def runs(self) -> list[tuple[str | None, int]]:
        """``(demo level, seed)`` of each run of a trial, in the order they train (levels
        outer): the pruner's step k is the same run and env step in every trial."""
        return [(level, seed) for level in (self.demo_levels or (None,)) for seed in self.seeds]

    @property
    def file_level(self) -> str | None:
        """The level in the study's and the tuned file's names: the study's only level;
        None for several (the file then holds the method's parameters at every level)."""
        return self.demo_levels[0] if len(self.demo_levels) == 1 else None

    @property
    def resolved_study_name(self) -> str:
        """The study's name in its storage."""
        if self.study_name is not None:
            return self.study_name
        level = self.file_level
        return f"{self.method}-{self.task}" + (f"-{level}" if level else "")

    @property
    def study_dir(self) -> Path:
        """``<out_dir>/<study_name>``: the default journal and the trial directories."""
        return self.out_dir / self.resolved_study_name

    @property
    def resolved_storage(self) -> str:
        """The storage URL or journal path this study uses."""
        return self.storage if self.storage is not None \
            else str(self.study_dir / "journal.log")

    def trial_directory(self, trial_number: int) -> Path:
        """Run directories of one trial (one folder per run, :meth:`run_directory_name`)."""
        return self.study_dir / f"trial-{trial_number:04d}"

    @staticmethod
    def run_directory_name(level: str | None, seed: int) -> str:
        """``seed<s>``, or ``<level>-seed<s>`` for a run with demonstrations."""
        return f"{level}-seed{seed}" if level else f"seed{seed}"

    def run_spec(self, seed: int, overrides: Mapping[str, Any],
                 demo_level: str | None = None) -> RunSpec:
        """The run of one trial, level and seed: sampled ``overrides`` over the fixed ones."""
        clash = sorted(set(overrides) & set(self.base_overrides))
        if clash:
            raise ValueError(f"sampled field(s) {clash} are also fixed by base_overrides")
        return RunSpec(method=self.method, task=self.task, seed=seed,
                       budget_env_steps=self.budget_env_steps, demo_level=demo_level,
                       demo_episodes=self.demo_episodes, demo_seed=self.demo_seed,
                       config_overrides={**self.base_overrides, **overrides},
                       eval_every_env_steps=self.eval_every_env_steps,
                       eval_episodes=self.eval_episodes)

    def protocol(self) -> dict[str, Any]:
        """What decides a trial's value besides its sampled parameters (JSON-plain)."""
        return json.loads(json.dumps({
            "method": self.method, "task": self.task, "demo_levels": list(self.demo_levels),
            "budget_env_steps": self.budget_env_steps,
            "eval_every_env_steps": self.eval_every_env_steps,
            "eval_episodes": self.eval_episodes, "seeds": list(self.seeds),
            "demo_episodes": self.demo_episodes, "demo_seed": self.demo_seed,
            "base_overrides": dict(self.base_overrides), "objective": self.objective,
            "objective_last_evaluations": self.objective_last_evaluations,
        }, sort_keys=True))

    def objective_description(self) -> str:
        """The objective in words (recorded in the tuned file)."""
        if self.objective == "auc":
            return ("auc (benchmark.report.metrics: area under the success curve over "
                    f"[0, {self.budget_env_steps}] env steps / budget; with budget 0 the "
                    "single evaluation's success) of each run, averaged over the runs")
        return (f"mean success_rate over the last {self.objective_last_evaluations} "
                "evaluations of each run, averaged over the runs")


# ----- objective -----------------------------------------------------------------------------
def objective_value(success_curves: Sequence[Sequence[float]], last_evaluations: int = 3,
                    ) -> float:
    """Mean over runs of each run's mean success rate over its last ``last_evaluations``
    evaluations (all of them if it has fewer)."""
    if not success_curves or any(len(curve) == 0 for curve in success_curves):
        raise ValueError("need at least one evaluation per run")
    return float(np.mean([np.mean(curve[-last_evaluations:]) for curve in success_curves]))


def run_auc(env_steps: Sequence[int], success: Sequence[float], budget: int,
            upto: int | None = None) -> float:
    """A run's ``auc`` (benchmark.report.metrics) over its budget; with ``upto`` (the env
    steps evaluated so far) the area over [0, upto] only, still divided by the budget, so
    the value grows to the run's auc as it trains (what the pruner compares, step by
    step). With budget 0 (an offline method) it is the last evaluation's success."""
    from benchmark.report.metrics import auc, make_curve

    if budget == 0:
        return float(make_curve(env_steps, success, 0).success[-1])
    end = budget if upto is None else min(int(upto), budget)
    if end == 0:
        return 0.0
    return auc(make_curve(env_steps, success, end)) * end / budget


def evaluations_per_run(budget_env_steps: int, eval_every_env_steps: int) -> int:
    """Evaluations of one run: at 0, every ``eval_every`` env steps, and at the budget."""
    return budget_env_steps // eval_every_env_steps + 1 \
        + (1 if budget_env_steps % eval_every_env_steps else 0)


class _TrialReporter:
    """``train_run``'s ``on_record`` for one trial: reports, asks the pruner, shows progress.

    The intermediate step of an evaluation is fixed by its run's place in the trial and its
    env step (the same run and env step in every trial, whatever was resumed); the value
    reported is the objective so far (``auc``: the finished runs' aucs plus the current run's
    area so far, over the number of runs; else the evaluation's success rate)."""

    def __init__(self, trial: optuna.Trial, bar: Any, config: TuneConfig) -> None:
        self.trial = trial
        self.started = time.monotonic()
        self.bar = bar
        self.config = config
        self.per_run = evaluations_per_run(config.budget_env_steps, config.eval_every_env_steps)
        self.run_index = 0
        self.label = ""
        self.finished_values: list[float] = []
        self.steps: dict[int, float] = {}
        self.reported: set[int] = set()
        self.pruned = False

    def start_run(self, index: int, label: str, earlier: Sequence[EvaluationRecord]) -> None:
        """A new run of the trial; ``earlier``: its records from before a resume."""
        self.run_index, self.label, self.steps = index, label, {}
        for record in earlier:
            self._report(record)

    def finish_run(self, value: float) -> None:
        self.finished_values.append(value)

    def _step(self, env_steps: int) -> int:
        # The evaluation due at the last multiple of the period at or before env_steps (one a
        # method ran a little late, at the end of its cycle, keeps its slot), and the
        # budget's final one the run's last slot.
        position = self.per_run - 1 if env_steps >= self.config.budget_env_steps \
            else env_steps // self.config.eval_every_env_steps
        return self.run_index * self.per_run + min(position, self.per_run - 1)

    def _report(self, record: EvaluationRecord) -> None:
        self.steps[int(record.env_steps)] = float(record.success_rate)
        if self.config.objective == "auc":
            steps = sorted(self.steps)
            current = run_auc(steps, [self.steps[k] for k in steps],
                              self.config.budget_env_steps, upto=steps[-1])
            value = (sum(self.finished_values) + current) / len(self.config.runs)
        else:
            value = float(record.success_rate)
        step = self._step(int(record.env_steps))
        if step not in self.reported:  # a resumed run may repeat its last evaluation
            self.reported.add(step)
            self.trial.report(value, step)

    def record_wall(self) -> None:
        """This attempt's wall-clock seconds so far, kept in the trial (``ATTEMPT_WALL_ATTR``):
        the storage travels in a snapshot, the runs a machine loses with it do not."""
        self.trial.set_user_attr(ATTEMPT_WALL_ATTR, time.monotonic() - self.started)

    def __call__(self, record: EvaluationRecord) -> bool:
        self._report(record)
        self.record_wall()
        self.bar.set_postfix_str(f"trial {self.trial.number} {self.label}: "
                                 f"{record.env_steps} steps, success {record.success_rate:.2f}")
        self.pruned = self.trial.should_prune()
        return self.pruned


def _retried_from(trial: optuna.Trial) -> int | None:
    """The first trial of a retry chain (a dead worker's trial re-enqueued by the RDB
    heartbeat callback), whose run directories a retry continues."""
    frozen = trial.study._storage.get_trial(trial._trial_id)
    failed = frozen.system_attrs.get("failed_trial")
    return int(failed) if failed is not None else None


def make_objective(config: TuneConfig, space: SearchSpace, bar: Any,
                   command: Sequence[str] | None) -> Callable[[optuna.Trial], float]:
    """The study's objective: train the trial's runs (resuming a retried trial's), report
    each evaluation to the pruner, return the mean of the runs' scores. ``bar`` shows
    progress (anything with ``set_postfix_str``); each attempt's wall time is kept in the
    trial (``ATTEMPT_WALL_ATTR``)."""

    def objective(trial: optuna.Trial) -> float:
        overrides = space(trial)
        trial.set_user_attr("config_overrides", overrides)
        trial.set_user_attr("worker", {"host": platform.node(), "pid": os.getpid()})
        retried = _retried_from(trial)
        directory = config.trial_directory(trial.number if retried is None else retried)
        if retried is None and directory.exists() and any(directory.iterdir()):
            # Trial numbers are never reused within a storage: these are another storage's.
            raise ValueError(f"{directory} already holds runs that the study's storage "
                             f"({config.resolved_storage}) does not know; delete it or use "
                             "another --out or --study-name")
        trial.set_user_attr("directory", directory.name)
        reporter = _TrialReporter(trial, bar, config)
        reporter.record_wall()  # a retry's copied attributes carry its failed attempt's
        try:
            return _train_trial_runs(trial, config, overrides, directory, reporter, command)
        finally:
            try:  # the last evaluation recorded nearly all of it: never mask the outcome
                reporter.record_wall()
            except Exception as error:  # a locked storage, a trial failed as stale
                warnings.warn(f"trial {trial.number}: its attempt's wall time was not "
                              f"recorded at the end ({type(error).__name__}: {error})",
                              stacklevel=1)

    return objective


def _train_trial_runs(trial: optuna.Trial, config: TuneConfig, overrides: dict[str, Any],
                      directory: Path, reporter: _TrialReporter,
                      command: Sequence[str] | None) -> float:
    """Train (or resume) one trial's runs in order; the mean of their scores."""
    import optuna

    from benchmark.run.directory import read_curve

    values: dict[str, float] = {}
    curves: list[list[float]] = []
    for index, (level, seed) in enumerate(config.runs):
        name = config.run_directory_name(level, seed)
        reporter.start_run(index, name, read_curve(directory / name))
        try:
            result = train_run(config.run_spec(seed, overrides, level), directory / name,
                               progress=False, command=command, on_record=reporter)
        except NonFiniteLossError as error:
            trial.set_user_attr("diverged", f"{name}: {error}")
            return 0.0
        if reporter.pruned:
            last = result.records[-1]
            raise optuna.TrialPruned(f"success {last.success_rate:.2f} at env step "
                                     f"{last.env_steps} of {name}")
        records = read_curve(directory / name)
        curves.append([record.success_rate for record in records])
        if config.objective == "auc":
            values[name] = run_auc([r.env_steps for r in records],
                                   [r.success_rate for r in records],
                                   config.budget_env_steps)
        else:
            values[name] = objective_value([curves[-1]], config.objective_last_evaluations)
        reporter.finish_run(values[name])
    trial.set_user_attr("value_by_run", values)
    return float(np.mean(list(values.values())))


def reference_params(method: str, space: SearchSpace | None = None) -> dict[str, Any]:
    """The Optuna parameters that reproduce the method's reference config (its defaults) in
    the searched fields: each parameter's value is the default config's field of that name
    (dotted for a nested table, ``discriminator.lr``); a ``<x>_width`` parameter is the
    common width of ``<x>_sizes``. Raises ``ValueError`` when a default lies outside its
    range or the parameters do not give back the defaults."""
    import optuna

    from benchmark.core.config import config_to_dict

    space = space or search_space_for(method)
    method_object = get_method(method)
    defaults = config_to_dict(method_object.default_config()
                              if hasattr(method_object, "default_config")
                              else method_object.config_type())
    probe = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0)).ask()
    space(probe)
    params: dict[str, Any] = {}
    for name, distribution in probe.distributions.items():
        value: Any = defaults
        try:
            for part in name.split("."):
                value = value[part]
        except (KeyError, TypeError):
            sizes = defaults.get(name.removesuffix("_width") + "_sizes") \
                if name.endswith("_width") else None
            if not sizes or len(set(sizes)) != 1:
                raise ValueError(f"method {method!r}: searched parameter {name!r} names no "
                                 "field of its config") from None
            value = sizes[0]
        if not distribution._contains(distribution.to_internal_repr(value)):
            raise ValueError(f"method {method!r}: the reference value {value!r} of {name!r} "
                             f"lies outside its search range {distribution}")
        params[name] = value
    overrides = space(optuna.trial.FixedTrial(params))
    applied = RunSpec(method=method, task="Push", seed=TUNING_SEED_MIN, budget_env_steps=0,
                      demo_level="expert" if method_object.uses_demos else None,
                      config_overrides=overrides).method_config()
    if config_to_dict(applied) != defaults:
        raise ValueError(f"method {method!r}: the reference parameters {params} do not give "
                         "back its default config")
    return params
