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
import re
import sys
import textwrap
import tomllib
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm.auto import tqdm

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
DEFAULT_TUNED_ROOT = Path("ablations/tuned")
"""Where the best parameters and importance plots go (committed; read by study specs)."""
TUNED_SCHEMA_VERSION = 1
"""Schema version of the tuned-parameter TOML files."""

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


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """One tuning study: what is tuned, under which protocol, and where it is kept."""

    method: str
    """Registered method name."""
    task: str
    """Task name (Push, PickAndPlace, Reach)."""
    demo_level: str | None = None
    """Demonstration quality level (None for methods without demonstrations)."""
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
    objective_last_evaluations: int = 3
    """A run's score: mean success rate over its last this-many evaluations."""
    storage: str | None = None
    """Optuna storage: an RDB URL (``sqlite:///x.db``, ``postgresql://...``) or a journal
    file path; None: ``<out_dir>/<study_name>/journal.log``."""
    study_name: str | None = None
    """Optuna study name; None: ``<method>-<task>[-<demo_level>]``."""
    out_dir: Path = DEFAULT_OUT_DIR
    """Folder of the default journal and of the trials' run directories."""
    tuned_root: Path = DEFAULT_TUNED_ROOT
    """Folder of the tuned-parameter files and importance plots."""
    sampler_seed: int = 0
    """Root seed of the TPE sampler (give each worker of a shared study its own)."""
    sampler_startup_trials: int = 10
    """Trials sampled at random before TPE models the results."""
    pruner_startup_trials: int = 5
    """Finished trials before the median pruner prunes anything."""
    pruner_warmup_evaluations: int = 2
    """Evaluations of a trial (over its seeds, in order) before it may be pruned."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "seeds", tuple(self.seeds))
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        object.__setattr__(self, "tuned_root", Path(self.tuned_root))
        object.__setattr__(self, "base_overrides", dict(self.base_overrides))
        require(self.trials >= 1, "trials", f"must be >= 1; got {self.trials}")
        require(self.budget_env_steps >= 0, "budget_env_steps",
                 f"must be >= 0; got {self.budget_env_steps}")
        for name in ("eval_every_env_steps", "eval_episodes", "demo_episodes",
                     "objective_last_evaluations"):
            require(getattr(self, name) >= 1, name, f"must be >= 1; got {getattr(self, name)}")
        for name in ("sampler_startup_trials", "pruner_startup_trials",
                     "pruner_warmup_evaluations"):
            require(getattr(self, name) >= 0, name, f"must be >= 0; got {getattr(self, name)}")
        require(len(self.seeds) > 0, "seeds", "need at least one tuning seed")
        require(all(isinstance(s, int) and not isinstance(s, bool) for s in self.seeds),
                 "seeds", f"need integers; got {list(self.seeds)}")
        require(len(set(self.seeds)) == len(self.seeds), "seeds",
                 f"need distinct seeds; got {list(self.seeds)}")
        low = sorted(s for s in self.seeds if s < TUNING_SEED_MIN)
        require(not low, "seeds", f"tuning seeds must be >= {TUNING_SEED_MIN}, disjoint from "
                 f"the evaluation studies' seeds (0, 1, ...); got {low}")
        require(self.study_name is None or bool(_STUDY_NAME.match(self.study_name)),
                 "study_name", f"need letters, digits, '_', '.', '-' (it names a folder); "
                 f"got {self.study_name!r}")
        # Method, task, demo level and the fixed overrides, before a study is created.
        self.run_spec(self.seeds[0], {}).method_config()
        if self.demo_level is not None:
            from benchmark.demos import quality

            quality.get_level(self.task, self.demo_level)

    @property
    def resolved_study_name(self) -> str:
        """The study's name in its storage."""
        if self.study_name is not None:
            return self.study_name
        return f"{self.method}-{self.task}" + (f"-{self.demo_level}" if self.demo_level else "")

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
        """Run directories of one trial (one ``seed<s>`` folder per seed)."""
        return self.study_dir / f"trial-{trial_number:04d}"

    def run_spec(self, seed: int, overrides: Mapping[str, Any]) -> RunSpec:
        """The run of one trial and seed: sampled ``overrides`` over the fixed ones."""
        clash = sorted(set(overrides) & set(self.base_overrides))
        if clash:
            raise ValueError(f"sampled field(s) {clash} are also fixed by base_overrides")
        return RunSpec(method=self.method, task=self.task, seed=seed,
                       budget_env_steps=self.budget_env_steps, demo_level=self.demo_level,
                       demo_episodes=self.demo_episodes, demo_seed=self.demo_seed,
                       config_overrides={**self.base_overrides, **overrides},
                       eval_every_env_steps=self.eval_every_env_steps,
                       eval_episodes=self.eval_episodes)

    def protocol(self) -> dict[str, Any]:
        """What decides a trial's value besides its sampled parameters (JSON-plain)."""
        return json.loads(json.dumps({
            "method": self.method, "task": self.task, "demo_level": self.demo_level,
            "budget_env_steps": self.budget_env_steps,
            "eval_every_env_steps": self.eval_every_env_steps,
            "eval_episodes": self.eval_episodes, "seeds": list(self.seeds),
            "demo_episodes": self.demo_episodes, "demo_seed": self.demo_seed,
            "base_overrides": dict(self.base_overrides),
            "objective_last_evaluations": self.objective_last_evaluations,
        }, sort_keys=True))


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


class _TrialReporter:
    """``train_run``'s ``on_record`` for one trial: reports, asks the pruner, shows progress.

    Steps count the trial's evaluations over its seeds in order."""

    def __init__(self, trial: optuna.Trial, bar: Any) -> None:
        self.trial = trial
        self.bar = bar
        self.step = 0
        self.seed: int | None = None
        self.pruned = False

    def __call__(self, record: EvaluationRecord) -> bool:
        self.trial.report(record.success_rate, self.step)
        self.step += 1
        self.bar.set_postfix_str(f"trial {self.trial.number} seed {self.seed}: "
                                 f"{record.env_steps} steps, success {record.success_rate:.2f}")
        self.pruned = self.trial.should_prune()
        return self.pruned


def _objective(config: TuneConfig, space: SearchSpace, bar: Any,
               command: Sequence[str] | None) -> Callable[[optuna.Trial], float]:
    import optuna

    def objective(trial: optuna.Trial) -> float:
        overrides = space(trial)
        trial.set_user_attr("config_overrides", overrides)
        directory = config.trial_directory(trial.number)
        if directory.exists() and any(directory.iterdir()):
            # Trial numbers are never reused within a storage: these are another storage's.
            raise ValueError(f"{directory} already holds runs that the study's storage "
                             f"({config.resolved_storage}) does not know; delete it or use "
                             "another --out or --study-name")
        reporter = _TrialReporter(trial, bar)
        curves = []
        for seed in config.seeds:
            reporter.seed = seed
            try:
                result = train_run(config.run_spec(seed, overrides), directory / f"seed{seed}",
                                   progress=False, command=command, on_record=reporter)
            except NonFiniteLossError as error:
                trial.set_user_attr("diverged", f"seed {seed}: {error}")
                return 0.0
            if reporter.pruned:
                last = result.records[-1]
                raise optuna.TrialPruned(f"success {last.success_rate:.2f} at env step "
                                         f"{last.env_steps} of seed {seed}")
            curves.append([record.success_rate for record in result.records])
        trial.set_user_attr("value_by_seed", {
            str(seed): objective_value([curve], config.objective_last_evaluations)
            for seed, curve in zip(config.seeds, curves, strict=True)})
        return objective_value(curves, config.objective_last_evaluations)

    return objective


# ----- storage -------------------------------------------------------------------------------
def _is_url(storage: str) -> bool:
    return "://" in storage


def open_storage(storage: str | Path) -> optuna.storages.BaseStorage:
    """An RDB storage for a URL (with heartbeats, dead workers' trials retried once), else
    a journal file storage at that path."""
    import optuna

    storage = str(storage)
    if _is_url(storage):
        with warnings.catch_warnings():  # heartbeats are "experimental" (since optuna 2.8)
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.storages.RDBStorage(
                storage, heartbeat_interval=60, grace_period=300,
                heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(
                    max_retry=1))
    from optuna.storages.journal import JournalFileBackend

    Path(storage).parent.mkdir(parents=True, exist_ok=True)
    return optuna.storages.JournalStorage(JournalFileBackend(storage))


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


def _sampler(config: TuneConfig, trials_so_far: int) -> optuna.samplers.BaseSampler:
    import optuna

    seed = np.random.SeedSequence([config.sampler_seed, trials_so_far]).generate_state(1)[0]
    return optuna.samplers.TPESampler(seed=int(seed),
                                      n_startup_trials=config.sampler_startup_trials)


def _finished(study: optuna.Study) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False,
                                states=(TrialState.COMPLETE, TrialState.PRUNED)))


def open_study(config: TuneConfig, pruner: optuna.pruners.BasePruner | None = None,
               ) -> optuna.Study:
    """Create or load the study of ``config`` (refused if stored under another protocol)."""
    import optuna

    if pruner is None:
        pruner = optuna.pruners.MedianPruner(n_startup_trials=config.pruner_startup_trials,
                                             n_warmup_steps=config.pruner_warmup_evaluations)
    study = optuna.create_study(
        study_name=config.resolved_study_name, storage=open_storage(config.resolved_storage),
        sampler=_sampler(config, 0), pruner=pruner, direction="maximize",
        load_if_exists=True)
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
    return study


def tune(config: TuneConfig, progress: bool = True, *,
         pruner: optuna.pruners.BasePruner | None = None,
         command: Sequence[str] | None = None) -> TuneResult:
    """Run (or continue) the study of ``config`` until it holds ``config.trials`` finished
    trials, then write the best parameters and the importance plot (if a trial completed).

    ``pruner`` replaces the default median pruner; ``command`` is recorded as provenance
    (default: this process's command line)."""
    space = search_space_for(config.method)
    study = open_study(config, pruner)
    bar = tqdm(total=config.trials, initial=min(_finished(study), config.trials),
               disable=not progress, unit="trial",
               desc=f"tune {config.resolved_study_name}")
    objective = _objective(config, space, bar, command)
    try:
        while (finished := _finished(study)) < config.trials:
            bar.n = finished
            bar.refresh()
            # A fresh seeded sampler per trial: a resumed study samples as an unbroken one.
            study.sampler = _sampler(config, len(study.trials))
            study.optimize(objective, n_trials=1, catch=())
        bar.n = min(_finished(study), config.trials)
        bar.refresh()
    finally:
        bar.close()
    return write_tuned(study, config, command)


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


def write_tuned(study: optuna.Study, config: TuneConfig,
                command: Sequence[str] | None = None) -> TuneResult:
    """Write ``[params]``/``[tuning]`` and the importance plot of the study's best trial
    (nothing when no trial completed); the summary either way."""
    from optuna.trial import TrialState

    from benchmark.common import provenance

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    pruned = study.get_trials(deepcopy=False, states=(TrialState.PRUNED,))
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
    level = f" ({config.demo_level} demos)" if config.demo_level else ""
    plot_path = importance_plot_path(config.task, config.method, config.demo_level,
                                     config.tuned_root)
    atomic_write_bytes(plot_path, _importance_png(
        importances, note, f"{config.method} on {config.task}{level}: "
        f"{len(complete)} complete, {len(pruned)} pruned trials"))
    tuning: dict[str, Any] = {
        "method": config.method, "task": config.task, "demo_level": config.demo_level,
        "study_name": config.resolved_study_name, "storage": storage,
        "objective": f"mean success_rate over the last {config.objective_last_evaluations} "
                     "evaluations of each run, averaged over the seeds",
        "best_value": float(best.value), "best_trial": best.number,
        "trials_target": config.trials, "trials_complete": len(complete),
        "trials_pruned": len(pruned), "trials_diverged": diverged,
        "budget_env_steps": config.budget_env_steps,
        "eval_every_env_steps": config.eval_every_env_steps,
        "eval_episodes": config.eval_episodes, "seeds": list(config.seeds),
        "demo_episodes": config.demo_episodes, "demo_seed": config.demo_seed,
        "sampler": f"TPESampler (seed {config.sampler_seed}, per-trial reseeding, "
                   f"{config.sampler_startup_trials} random startup trials)",
        "pruner": type(study.pruner).__name__,
        "importance_plot": plot_path.name, "importance_note": note,
        "optuna_params": dict(best.params), "base_overrides": dict(config.base_overrides),
        "importance": importances, "provenance": provenance.collect(command),
    }
    path = tuned_params_path(config.task, config.method, config.demo_level, config.tuned_root)
    header = (f"# Tuned hyper-parameters of {config.method} on {config.task}{level}, written "
              "by benchmark.tune.\n# [params]: config overrides of the best trial (what "
              "studies pass as config_overrides); [tuning]: how they were found.\n")
    atomic_write_text(path, header + _toml_dumps({
        "schema_version": TUNED_SCHEMA_VERSION, "params": params, "tuning": tuning}))
    return TuneResult(best_value=float(best.value), best_params=dict(params),
                      best_trial=best.number, tuned_file=path, importance_plot=plot_path,
                      importances=importances, **summary)


def load_tuned_params(task: str, method: str, demo_level: str | None = None,
                      root: Path | str = DEFAULT_TUNED_ROOT) -> dict[str, Any]:
    """The ``[params]`` of a tuned-parameter file, validated against the method's config
    (errors name the file and the field). Needs no optuna."""
    path = tuned_params_path(task, method, demo_level, root)
    if not path.exists():
        demos = f" --demos {demo_level}" if demo_level else ""
        raise FileNotFoundError(f"{path}: no tuned parameters for {method} on {task}; make "
                                f"them with `nox -s tune -- --method {method} --task {task}"
                                f"{demos}`")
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
    for name, expected in (("method", method), ("task", task), ("demo_level", demo_level)):
        if tuning.get(name) != expected:
            raise ValueError(f"{path}: field 'tuning.{name}': the file is for "
                             f"{tuning.get(name)!r}, asked for {expected!r}")
    try:
        RunSpec(method=method, task=task, seed=TUNING_SEED_MIN, budget_env_steps=0,
                demo_level=demo_level, config_overrides=params).method_config()
    except ValueError as error:
        raise ValueError(f"{path}: [params]: {error}") from error
    return params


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


def _toml_dumps(document: Mapping[str, Any]) -> str:
    """TOML of nested tables of scalars and lists; None values are left out (TOML has no
    null)."""
    return "\n".join(_toml_table(document, ())).lstrip("\n") + "\n"


# ----- command line --------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of a tuning study (``railbench tune``, ``python -m benchmark.tune``)."""
    parser.add_argument("--method", required=True, metavar="M", help="registered method name")
    parser.add_argument("--task", required=True, metavar="T",
                        help="task name (Push, PickAndPlace, Reach)")
    parser.add_argument("--demos", dest="demo_level", default=None, metavar="L",
                        help="demonstration quality level (methods with demonstrations)")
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
                        default=DEFAULT_TUNED_ROOT, metavar="DIR",
                        help=f"where the best parameters go (default {DEFAULT_TUNED_ROOT})")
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


def main(argv: Sequence[str] | None = None, prog: str = PROG) -> int:
    """``python -m benchmark.tune --method M --task T [--demos L] ...`` (or ``railbench
    tune ...``: ``prog``, recorded as the command with ``argv``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(prog).parse_args(argv)
    args.command_line = [*prog.split(), *argv]
    return run(args)

if __name__ == "__main__":
    sys.exit(main())
