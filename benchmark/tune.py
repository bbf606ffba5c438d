"""Optuna tuning of a method's hyper-parameters (docs/design.md section 5).

``python -m benchmark.tune --method rail --task Push --demos expert`` (or ``nox -s tune --
...``) runs one Optuna study per (method, task, demo level):

- *Search space.* Declared next to each method: a ``search_space(trial)`` on the registered
  method object (``benchmark/methods/<method>.py``) returning config overrides, i.e. fields
  of the method's config dataclass, as ``RunSpec.config_overrides`` takes them.
- *Trials.* A trial trains one run per tuning seed (:attr:`TuneConfig.seeds`, all >=
  :data:`TUNING_SEED_MIN`, so never a seed of the evaluation studies) with
  ``benchmark.runs.train_run``, into ``<out>/<study>/trial-<k>/seed<s>``. Its value is the
  mean success rate of the last 3 evaluations of each run, averaged over the seeds
  (:func:`objective_value`). Every method gets the same number of trials and env steps
  (:data:`DEFAULT_TRIALS`, :data:`DEFAULT_BUDGET_ENV_STEPS`).
- *Pruning.* Each evaluation's success rate is reported to the trial; the intermediate step
  is the evaluation's index within the trial, counted over its seeds in order (the protocol
  is fixed per study, so step k is the same seed and env step in every trial). Optuna's
  ``MedianPruner`` stops a trial whose best success so far is below the median of the
  finished trials at that step; the run stops after that evaluation and the trial is PRUNED.
- *Sampling.* TPE, seeded per trial from ``(sampler_seed, trials so far)``, so a study that
  was interrupted and resumed proposes what an uninterrupted one would (given the same
  history). Workers sharing one study should use different ``sampler_seed``s.
- *Storage.* By default an Optuna journal file ``<out>/<study>/journal.log``; an RDB URL
  (``sqlite:///...``, ``postgresql://...``) lets several machines work on one study
  (with heartbeats: the trials of a dead worker are failed and retried once). The study is
  loaded if it exists: rerunning continues it, and finished trials (complete or pruned)
  count toward :attr:`TuneConfig.trials`. A study is tied to its protocol (budget,
  evaluation, seeds, demonstrations): reopening it under another is refused.
- *Output.* ``ablations/tuned/<task>/<method>[-<level>].toml``: ``[params]`` (the best
  trial's config overrides, what studies pass on as ``config_overrides``) and ``[tuning]``
  (value, trial counts, protocol, storage, parameter importances, provenance); beside it,
  ``...-importance.png`` (Optuna's PED-ANOVA importances). :func:`load_tuned_params` reads
  and validates the file, and needs no optuna.

A trial whose losses become non-finite (``NonFiniteLossError``) scores 0: a configuration
that diverges on a tuning seed is not one to pick, and TPE learns to avoid the region.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
import os
import platform
import re
import sys
import textwrap
import time
import tomllib
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm.auto import tqdm

from ablations import TUNED_DIR
from benchmark.common.fileio import atomic_write_bytes, atomic_write_text
from benchmark.common.seeding import TUNING_SEED_MIN
from benchmark.core.config import require
from benchmark.evaluation import DEFAULT_EVAL_EVERY_ENV_STEPS, EvaluationRecord
from benchmark.methods.registry import get_method
from benchmark.runs import NonFiniteLossError, RunSpec, train_run

if TYPE_CHECKING:
    import optuna

DEFAULT_TRIALS = 20
"""Trials per study, the same for every method (finished ones: complete or pruned)."""
DEFAULT_BUDGET_ENV_STEPS = 50_000
"""Training env steps of each tuning run, the same for every method."""
TUNING_EVAL_EPISODES = 10
"""Test episodes per evaluation of a tuning run: fewer than the protocol's
(``benchmark.evaluation.DEFAULT_EVAL_EPISODES``), as a trial ranks configurations and is not
a result; evaluations come as often as in the protocol (``DEFAULT_EVAL_EVERY_ENV_STEPS``)."""
DEFAULT_SEEDS: tuple[int, ...] = (10_000, 10_001)
"""Run seeds of every trial."""
DEFAULT_OUT_DIR = Path("runs/tuning")
"""Where the studies' journals and trial run directories go (not committed)."""
DEFAULT_TUNED_ROOT = TUNED_DIR
"""The committed tuned parameters and importance plots, which study specs and the paper read:
the project's ``ablations/tuned``, wherever the command runs from."""
DEFAULT_TUNED_OUT = Path("runs/tuned")
"""Where a tuning writes its best parameters unless told (``--tuned-dir ablations/tuned``:
the committed files the specs read, which maintainers write on purpose)."""
TUNED_SCHEMA_VERSION = 1
"""Schema version of the tuned-parameter TOML files."""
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


class StudyMismatchError(ValueError):
    """The stored study was run under another protocol than the one asked for."""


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
        # The evaluation due at or after env_steps: exact multiples of the period, and the
        # budget's (last) one; an evaluation a method ran a little late keeps its slot.
        position = -(-env_steps // self.config.eval_every_env_steps)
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

    from benchmark.runs import read_curve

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


# ----- storage -------------------------------------------------------------------------------
def _is_url(storage: str) -> bool:
    return "://" in storage


def open_storage(storage: str | Path, heartbeat_interval_s: int = 60,
                 heartbeat_grace_s: int = 300) -> optuna.storages.BaseStorage:
    """An RDB storage for a URL (with heartbeats: a dead worker's running trial is failed
    after ``heartbeat_grace_s`` and its parameters retried once), else a journal file
    storage at that path (there :func:`fail_dead_workers_trials` does the same for workers
    on this host). SQLite waits up to 60 s for a lock held by another worker."""
    import optuna

    storage = str(storage)
    if _is_url(storage):
        engine_kwargs = {"connect_args": {"timeout": 60}} if storage.startswith("sqlite") \
            else {}
        import sqlalchemy.exc

        for attempt in range(10):
            try:
                with warnings.catch_warnings():  # heartbeats are "experimental" (optuna 2.8)
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    return optuna.storages.RDBStorage(
                        storage, engine_kwargs=engine_kwargs,
                        heartbeat_interval=heartbeat_interval_s, grace_period=heartbeat_grace_s,
                        heartbeat_stale_trial_callback=optuna.storages
                        .RetryHeartbeatStaleTrialCallback(max_retry=1))
            except (sqlalchemy.exc.OperationalError, sqlalchemy.exc.IntegrityError):
                # Two workers creating a new database's tables at once: the loser retries
                # (and finds them).
                if attempt == 9:
                    raise
                time.sleep(0.5 + attempt)
    from optuna.storages.journal import JournalFileBackend

    Path(storage).parent.mkdir(parents=True, exist_ok=True)
    return optuna.storages.JournalStorage(JournalFileBackend(storage))


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def fail_dead_workers_trials(study: optuna.Study) -> list[int]:
    """Fail the running trials of dead workers and retry each once (as a waiting trial with
    its parameters, continued in its own directory): through the storage's heartbeats for an
    RDB, else for the trials of this host whose worker process is gone (a journal shared
    between hosts cannot tell; give it an RDB URL). Returns the failed trials' numbers."""
    import optuna
    from optuna.storages._heartbeat import BaseHeartbeat, is_heartbeat_enabled
    from optuna.trial import TrialState

    storage = study._storage
    if isinstance(storage, BaseHeartbeat) and is_heartbeat_enabled(storage):
        before = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,))}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
        return sorted({t.number for t in study.get_trials(deepcopy=False,
                                                          states=(TrialState.FAIL,))} - before)
    host = platform.node()
    failed = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1)
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        worker = trial.user_attrs.get("worker") or {}
        if worker.get("host") != host or _process_alive(int(worker.get("pid", -1))):
            continue
        try:
            if not storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL):
                continue
        except optuna.exceptions.UpdateFinishedTrialError:
            continue  # another worker failed it first
        failed.append(trial.number)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            retry(study, storage.get_trial(trial._trial_id))
    return failed


def describe_storage(storage: str | Path) -> str:
    """The storage as it may be recorded: a URL's password is masked."""
    storage = str(storage)
    if not _is_url(storage):
        return storage
    from sqlalchemy.engine import make_url

    return make_url(storage).render_as_string(hide_password=True)


# ----- the study -----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TuneResult:
    """What a study holds after :func:`tune` and what it wrote."""

    study_name: str
    storage: str
    """The storage (URL with its password masked, or journal path)."""
    best_value: float | None
    """Objective of the best complete trial (None: no trial completed)."""
    best_params: dict[str, Any] | None
    """The best trial's config overrides (what ``[params]`` holds)."""
    best_trial: int | None
    trials_complete: int
    trials_pruned: int
    trials_diverged: int
    """Complete trials that scored 0 because their losses became non-finite."""
    tuned_file: Path | None
    """The tuned-parameter TOML (None: nothing written, no trial completed)."""
    importance_plot: Path | None
    importances: dict[str, float]
    """Optuna parameter name -> importance (empty with fewer than 2 complete trials)."""
    rewritten: bool = False
    """Whether the files were written this time (False: the tuned file already said the
    same, apart from its writer's provenance, and was left as it was)."""


def _sampler(config: TuneConfig, trials_so_far: int) -> optuna.samplers.BaseSampler:
    import optuna

    seed = np.random.SeedSequence([config.sampler_seed, trials_so_far]).generate_state(1)[0]
    with warnings.catch_warnings():  # multivariate and constant_liar are "experimental"
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.samplers.TPESampler(seed=int(seed),
                                          n_startup_trials=config.sampler_startup_trials,
                                          multivariate=config.sampler_multivariate,
                                          constant_liar=config.sampler_constant_liar)


def count_trials(study: optuna.Study, *states: Any) -> int:
    """How many of ``study``'s trials are in one of ``states`` (shared by the trial loop and
    the worker's deadline check, so both count live trials the same way)."""
    return len(study.get_trials(deepcopy=False, states=states))


def _finished(study: optuna.Study) -> int:
    from optuna.trial import TrialState

    return count_trials(study, TrialState.COMPLETE, TrialState.PRUNED)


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


def open_study(config: TuneConfig, pruner: optuna.pruners.BasePruner | None = None,
               ) -> optuna.Study:
    """Create or load the study of ``config`` (refused if stored under another protocol);
    a new study gets the reference parameters as its first trial if the config asks."""
    import optuna

    if pruner is None:
        pruner = optuna.pruners.MedianPruner(n_startup_trials=config.pruner_startup_trials,
                                             n_warmup_steps=config.pruner_warmup_evaluations)
    storage = open_storage(config.resolved_storage, config.heartbeat_interval_s,
                           config.heartbeat_grace_s)
    try:
        study = optuna.create_study(study_name=config.resolved_study_name, storage=storage,
                                    sampler=_sampler(config, 0), pruner=pruner,
                                    direction="maximize")
        created = True
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(study_name=config.resolved_study_name, storage=storage,
                                  sampler=_sampler(config, 0), pruner=pruner)
        created = False
    protocol = config.protocol()
    recorded = study.user_attrs.get("protocol")
    if recorded is None:
        study.set_user_attr("protocol", protocol)
    elif recorded != protocol:
        differing = sorted(k for k in set(recorded) | set(protocol)
                           if recorded.get(k) != protocol.get(k))
        stored = ", ".join(f"{k}={recorded.get(k)!r}" for k in differing)
        raise StudyMismatchError(
            f"study {config.resolved_study_name!r} in {describe_storage(config.resolved_storage)}"
            f" was run under another protocol ({stored}); use another study name or storage")
    if config.enqueue_reference:
        _enqueue_reference(study, config, created)
    return study


def _enqueue_reference(study: optuna.Study, config: TuneConfig, created: bool,
                       wait_s: float = 120.0) -> None:
    """The reference parameters as the study's first trial, enqueued once: by the worker
    that created the study; another waits until it has (or, if the creator died before,
    after ``wait_s`` enqueues them itself), so no worker samples trial 0."""
    import optuna

    if not created:
        deadline = time.monotonic() + wait_s
        while not study.user_attrs.get("reference_enqueued") and time.monotonic() < deadline:
            time.sleep(0.5)
        if study.user_attrs.get("reference_enqueued") or any(
                t.user_attrs.get("reference") for t in study.get_trials(deepcopy=False)):
            return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.enqueue_trial(reference_params(config.method), user_attrs={"reference": True},
                            skip_if_exists=True)
    study.set_user_attr("reference_enqueued", True)


def tune(config: TuneConfig, progress: bool = True, *,
         pruner: optuna.pruners.BasePruner | None = None,
         command: Sequence[str] | None = None, write: bool = True) -> TuneResult | None:
    """Run (or continue) the study of ``config`` until it holds ``config.trials`` finished
    trials, then write the best parameters and the importance plot (if a trial completed).

    Several workers may share the study (one storage): each starts a trial only while the
    finished, running and waiting ones are fewer than ``config.trials``, and first fails
    (and retries once) dead workers' trials, :func:`fail_dead_workers_trials`. ``pruner``
    replaces the default median pruner; ``command`` is recorded as provenance (default: this
    process's command line); ``write=False`` writes nothing and returns None."""
    space = search_space_for(config.method)
    study = open_study(config, pruner)
    bar = tqdm(total=config.trials, initial=min(_finished(study), config.trials),
               disable=not progress, unit="trial",
               desc=f"tune {config.resolved_study_name}")
    objective = make_objective(config, space, bar, command)
    try:
        while run_one_trial(study, config, objective) is not None:
            bar.n = min(_finished(study), config.trials)
            bar.refresh()
        bar.n = min(_finished(study), config.trials)
        bar.refresh()
    finally:
        bar.close()
    return write_tuned(study, config, command) if write else None


def _requeue(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    """Add a waiting copy of ``trial`` (its parameters and attributes; not the mark of a
    surplus trial, which the copy, to be run, is not)."""
    import optuna

    user_attrs = {k: v for k, v in trial.user_attrs.items() if k != "surplus"}
    study.add_trial(optuna.trial.create_trial(
        state=optuna.trial.TrialState.WAITING, params=trial.params,
        distributions=trial.distributions, user_attrs=user_attrs,
        system_attrs=trial.system_attrs))


def run_one_trial(study: optuna.Study, config: TuneConfig,
                  objective: Callable[[optuna.Trial], float],
                  ) -> optuna.trial.FrozenTrial | None:
    """Start and finish one trial of a study that workers may share (the finished trial);
    None (nothing run) once its finished and running trials reach ``config.trials``.

    A waiting trial (the reference, a dead worker's retry) is taken first. Trial numbers
    order the workers: a trial with ``config.trials`` finished or running ones before it
    (another worker took the last slot in the meantime) is given back unrun, its record
    failed with the user attribute ``surplus`` (and a waiting copy if it was one)."""
    import optuna
    from optuna.storages._heartbeat import get_heartbeat_thread
    from optuna.trial import TrialState

    live = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING)
    fail_dead_workers_trials(study)
    if count_trials(study, *live) >= config.trials:
        return None
    # A fresh seeded sampler per trial: a resumed study samples as an unbroken one.
    study.sampler = _sampler(config, len(study.trials))
    with warnings.catch_warnings():  # the heartbeat thread is started here, below
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed")
        trial = study.ask()
    ahead = sum(t.number < trial.number for t in study.get_trials(deepcopy=False, states=live))
    if ahead >= config.trials:
        trial.set_user_attr("surplus", True)
        frozen = study._storage.get_trial(trial._trial_id)
        study.tell(trial, state=TrialState.FAIL)
        if frozen.system_attrs.get("fixed_params") is not None or \
                "failed_trial" in frozen.system_attrs:
            _requeue(study, frozen)
        return None
    with get_heartbeat_thread(trial._trial_id, study._storage):
        try:
            value = objective(trial)
        except optuna.TrialPruned:
            return study.tell(trial, state=TrialState.PRUNED)
        except KeyboardInterrupt:
            # Interrupted by hand: failed, and retried once like a dead worker's trial.
            study.tell(trial, state=TrialState.FAIL)
            frozen = study._storage.get_trial(trial._trial_id)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1)(study, frozen)
            raise
        except BaseException:
            study.tell(trial, state=TrialState.FAIL)
            raise
    return study.tell(trial, value)


# ----- outputs -------------------------------------------------------------------------------
def tuned_params_path(task: str, method: str, demo_level: str | None = None,
                      root: Path | str = DEFAULT_TUNED_ROOT) -> Path:
    """``<root>/<task>/<method>[-<demo_level>].toml``."""
    return Path(root) / task / (method + (f"-{demo_level}" if demo_level else "") + ".toml")


def importance_plot_path(task: str, method: str, demo_level: str | None = None,
                         root: Path | str = DEFAULT_TUNED_ROOT) -> Path:
    """``<root>/<task>/<method>[-<demo_level>]-importance.png``."""
    path = tuned_params_path(task, method, demo_level, root)
    return path.with_name(path.stem + "-importance.png")


def parameter_importances(study: optuna.Study) -> tuple[dict[str, float], str | None]:
    """Optuna's PED-ANOVA importances of the complete trials, and a note where they carry
    no information (too few trials, a single parameter, indistinguishable trials)."""
    import optuna
    from optuna.trial import TrialState

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(complete) < 2:
        return {}, (f"importances need at least 2 complete trials; the study has "
                    f"{len(complete)}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        importances = optuna.importance.get_param_importances(
            study, evaluator=optuna.importance.PedAnovaImportanceEvaluator())
    importances = {name: float(value) for name, value in importances.items()}
    if len(importances) == 1:
        return importances, "a single searched parameter: its importance is 1 by definition"
    # PED-ANOVA warns (and returns equal importances) when its top quantile of trials is
    # all of them: too few trials, or trials it cannot tell apart.
    notes = [str(w.message) for w in caught if "importance" in str(w.message).lower()]
    return importances, (f"importances undetermined ({' '.join(notes)})" if notes else None)


def _importance_png(importances: Mapping[str, float], note: str | None, title: str) -> bytes:
    from matplotlib.figure import Figure

    names = sorted(importances, key=lambda name: importances[name])
    figure = Figure(figsize=(6.4, 0.9 + 0.45 * max(len(names), 2)), layout="constrained")
    axes = figure.add_subplot()
    if names:
        axes.barh(names, [importances[name] for name in names], color="tab:blue")
        axes.set_xlim(0, max(1.0, *importances.values()))
        axes.set_xlabel("importance (PED-ANOVA, normalised to sum 1)")
    else:
        axes.set_axis_off()
    if note and not names:
        axes.text(0.5, 0.5, textwrap.fill(note, 60), transform=axes.transAxes, ha="center",
                  va="center", fontsize=10, color="tab:red")
    elif note:
        title += "\n" + textwrap.fill(note, 70)
    axes.set_title(title, fontsize=9)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120)
    return buffer.getvalue()


def reference_trial(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    """The finished (complete or pruned) trial of the reference parameters, if any: the
    enqueued one, or its retry."""
    from optuna.trial import TrialState

    for trial in study.get_trials(deepcopy=False,
                                  states=(TrialState.COMPLETE, TrialState.PRUNED)):
        if trial.user_attrs.get("reference"):
            return trial
    return None


def write_tuned(study: optuna.Study, config: TuneConfig,
                command: Sequence[str] | None = None,
                protocol_record: Mapping[str, Any] | None = None,
                provenance_facts: Mapping[str, Any] | None = None) -> TuneResult:
    """Write ``[params]``/``[tuning]`` and the importance plot of the study's best trial
    (nothing when no trial completed); the summary either way. ``protocol_record`` (e.g.
    the tuning protocol file's name, hash and settings) is recorded as ``[tuning.protocol]``.
    ``provenance_facts`` (default: collected now) lets a caller writing several files record
    the tree as it was before the first, not as dirtied by the files already written."""
    from optuna.trial import TrialState

    from benchmark.common import provenance

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    pruned = study.get_trials(deepcopy=False, states=(TrialState.PRUNED,))
    failed = [t for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,))
              if not t.user_attrs.get("surplus")]
    diverged = sum("diverged" in trial.user_attrs for trial in complete)
    storage = describe_storage(config.resolved_storage)
    summary = {"study_name": config.resolved_study_name, "storage": storage,
               "trials_complete": len(complete), "trials_pruned": len(pruned),
               "trials_diverged": diverged}
    if not complete:
        return TuneResult(best_value=None, best_params=None, best_trial=None, tuned_file=None,
                          importance_plot=None, importances={}, **summary)
    best = study.best_trial
    params = best.user_attrs["config_overrides"]
    importances, note = parameter_importances(study)
    level = config.file_level
    levels = f" ({', '.join(config.demo_levels)} demos)" if config.demo_levels else ""
    plot_path = importance_plot_path(config.task, config.method, level, config.tuned_root)
    reference = reference_trial(study)
    tuning: dict[str, Any] = {
        "method": config.method, "task": config.task, "demo_levels": list(config.demo_levels),
        "study_name": config.resolved_study_name, "storage": storage,
        "objective": config.objective_description(),
        "best_value": float(best.value), "best_trial": best.number,
        "reference_value": (float(reference.value) if reference is not None
                            and reference.value is not None else None),
        "reference_state": reference.state.name.lower() if reference is not None else None,
        "trials_target": config.trials, "trials_complete": len(complete),
        "trials_pruned": len(pruned), "trials_failed": len(failed),
        "trials_diverged": diverged,
        "budget_env_steps": config.budget_env_steps,
        "eval_every_env_steps": config.eval_every_env_steps,
        "eval_episodes": config.eval_episodes, "seeds": list(config.seeds),
        "demo_episodes": config.demo_episodes, "demo_seed": config.demo_seed,
        "sampler": f"TPESampler (seed {config.sampler_seed} + worker, per-trial reseeding, "
                   f"{config.sampler_startup_trials} startup trials, multivariate "
                   f"{str(config.sampler_multivariate).lower()}, constant_liar "
                   f"{str(config.sampler_constant_liar).lower()})",
        "pruner": f"{type(study.pruner).__name__} ({config.pruner_startup_trials} startup "
                  f"trials, {config.pruner_warmup_evaluations} warm-up evaluations)",
        "importance_plot": plot_path.name, "importance_note": note,
        "optuna_params": dict(best.params), "base_overrides": dict(config.base_overrides),
        "importance": importances,
        "protocol": dict(protocol_record) if protocol_record else None,
        "provenance": (dict(provenance_facts) if provenance_facts is not None
                       else provenance.collect(command)),
    }
    path = tuned_params_path(config.task, config.method, level, config.tuned_root)
    header = (f"# Tuned hyper-parameters of {config.method} on {config.task}{levels}, written "
              "by benchmark.tune.\n# [params]: config overrides of the best trial (what "
              "studies pass as config_overrides); [tuning]: how they were found.\n")
    text = header + _toml_dumps({"schema_version": TUNED_SCHEMA_VERSION, "params": params,
                                 "tuning": tuning})
    rewritten = not plot_path.exists() or not _same_but_provenance(path, text)
    if rewritten:  # a rerun of an unchanged study rewrites nothing
        atomic_write_bytes(plot_path, _importance_png(
            importances, note, f"{config.method} on {config.task}{levels}: "
            f"{len(complete)} complete, {len(pruned)} pruned trials"))
        atomic_write_text(path, text)
    return TuneResult(best_value=float(best.value), best_params=dict(params),
                      best_trial=best.number, tuned_file=path, importance_plot=plot_path,
                      importances=importances, rewritten=rewritten, **summary)


def _same_but_provenance(path: Path, text: str) -> bool:
    """Whether the tuned file at ``path`` says what ``text`` says, apart from the provenance
    of the command that wrote it (an unreadable or missing file is not the same)."""
    try:
        old = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False
    new = tomllib.loads(text)
    for document in (old, new):
        document.get("tuning", {}).pop("provenance", None)
    return old == new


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
                                "`railbench tune report`, ablations/tuning.toml)")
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


# ----- TOML (tomllib reads, nothing in the standard library writes) ---------------------------
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+\Z")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else _toml_string(key)


def _toml_string(text: str) -> str:
    # JSON string escapes are TOML basic-string escapes; TOML also forbids a raw DEL.
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        value = float(value)
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def _toml_table(table: Mapping[str, Any], path: tuple[str, ...]) -> list[str]:
    scalars = [(k, v) for k, v in table.items() if v is not None and not isinstance(v, Mapping)]
    tables = [(k, v) for k, v in table.items() if isinstance(v, Mapping)]
    lines = []
    if path and (scalars or not tables):
        lines.append("[" + ".".join(_toml_key(part) for part in path) + "]")
    lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in scalars)
    for key, value in tables:
        lines.extend(["", *_toml_table(value, (*path, key))])
    return lines


def toml_dumps(document: Mapping[str, Any]) -> str:
    """TOML of nested tables of scalars and lists; None values are left out (TOML has no
    null)."""
    return "\n".join(_toml_table(document, ())).lstrip("\n") + "\n"


_toml_dumps = toml_dumps


# ----- command line --------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of a tuning study (``railbench tune``, ``python -m benchmark.tune``)."""
    parser.add_argument("--method", required=True, metavar="M", help="registered method name")
    parser.add_argument("--task", required=True, metavar="T",
                        help="task name (Push, PickAndPlace, Reach)")
    parser.add_argument("--demos", dest="demo_levels", nargs="+", default=[], metavar="L",
                        help="demonstration quality level(s) of every trial (methods with "
                             "demonstrations; one run per level and seed)")
    parser.add_argument("--objective", choices=OBJECTIVES, default="last_evaluations",
                        help="trial objective (default last_evaluations: mean success of "
                             "the last 3 evaluations; auc: area under the success curve)")
    parser.add_argument("--trials", type=int, default=DEFAULT_TRIALS, metavar="N",
                        help=f"finished trials the study should hold (default {DEFAULT_TRIALS})")
    parser.add_argument("--steps", dest="budget_env_steps", type=int,
                        default=DEFAULT_BUDGET_ENV_STEPS, metavar="S",
                        help=f"env steps per run (default {DEFAULT_BUDGET_ENV_STEPS})")
    parser.add_argument("--eval-every", dest="eval_every_env_steps", type=int,
                        default=DEFAULT_EVAL_EVERY_ENV_STEPS, metavar="S",
                        help="env steps between evaluations "
                             f"(default {DEFAULT_EVAL_EVERY_ENV_STEPS})")
    parser.add_argument("--eval-episodes", type=int, default=TUNING_EVAL_EPISODES, metavar="N",
                        help=f"test episodes per evaluation (default {TUNING_EVAL_EPISODES})")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS),
                        metavar="SEED",
                        help=f"tuning run seeds, each >= {TUNING_SEED_MIN} (default "
                             f"{' '.join(map(str, DEFAULT_SEEDS))})")
    parser.add_argument("--storage", default=None, metavar="URL",
                        help="RDB URL (sqlite:///x.db, postgresql://...) or journal file "
                             "(default <out>/<study>/journal.log)")
    parser.add_argument("--study-name", default=None, metavar="NAME",
                        help="study name (default <method>-<task>[-<demos>])")
    parser.add_argument("--out", dest="out_dir", type=Path, default=DEFAULT_OUT_DIR,
                        metavar="DIR",
                        help=f"journal and trial run directories (default {DEFAULT_OUT_DIR})")
    parser.add_argument("--tuned-dir", dest="tuned_root", type=Path,
                        default=DEFAULT_TUNED_OUT, metavar="DIR",
                        help=f"where the best parameters go (default {DEFAULT_TUNED_OUT}; "
                             "the committed ones the specs read: the project's ablations/tuned)")
    parser.add_argument("--sampler-seed", type=int, default=0, metavar="N",
                        help="TPE root seed (one per worker of a shared study; default 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Tune as ``args`` (:func:`add_arguments`) say; ``args.command_line`` is the command
    recorded in the study's provenance. Bad settings print an error and return 2."""
    fields = {field.name for field in dataclasses.fields(TuneConfig)}
    try:
        config = TuneConfig(**{name: value for name, value in vars(args).items()
                               if name in fields})
        search_space_for(config.method)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        result = tune(config, progress=not args.quiet, command=args.command_line)
    except StudyMismatchError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"study {result.study_name} ({result.storage}): {result.trials_complete} complete, "
          f"{result.trials_pruned} pruned, {result.trials_diverged} diverged")
    if result.tuned_file is None:
        print("no trial completed: nothing written", file=sys.stderr)
        return 1
    print(f"best value {result.best_value:.3f} (trial {result.best_trial}): "
          f"{json.dumps(result.best_params, sort_keys=True)}")
    print(f"wrote {result.tuned_file} and {result.importance_plot}")
    return 0


PROG = "python -m benchmark.tune"
"""The module's own command line (``railbench tune`` is the same parser)."""


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The tuning command's parser, under the name it is called by."""
    parser = argparse.ArgumentParser(prog=prog,
                                     description="Tune a method's hyper-parameters with Optuna.")
    add_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = PROG,
         parser: argparse.ArgumentParser | None = None) -> int:
    """``python -m benchmark.tune --method M --task T [--demos L] ...`` (or ``railbench
    tune ...``: ``prog``, recorded as the command with ``argv``; ``parser``: the caller's,
    built on :func:`build_parser`, for its help text)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = (parser or build_parser(prog)).parse_args(argv)
    args.command_line = [*prog.split(), *argv]
    return run(args)

if __name__ == "__main__":
    sys.exit(main())
