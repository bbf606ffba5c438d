"""One Optuna study of a tuning (:class:`~benchmark.tune.search.TuneConfig`): its storage
(a journal file, or an RDB shared by workers, with heartbeats), opening it under its
protocol, running its trials until it holds enough (:func:`tune`, :func:`run_one_trial`),
and writing its best trial out (:func:`write_tuned`)."""

from __future__ import annotations

import dataclasses
import os
import platform
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm.auto import tqdm

from benchmark.common.fileio import atomic_write_bytes, atomic_write_text
from benchmark.study.tuned_params import TUNED_SCHEMA_VERSION, tuned_params_path
from benchmark.tune.output import (
    importance_plot_path,
    importance_png,
    parameter_importances,
    same_but_provenance,
    toml_dumps,
)
from benchmark.tune.search import TuneConfig, make_objective, reference_params, search_space_for

if TYPE_CHECKING:
    import optuna

class StudyMismatchError(ValueError):
    """The stored study was run under another protocol than the one asked for."""


# ----- storage -------------------------------------------------------------------------------
POSTGRESQL_SCHEMES = ("postgresql", "postgresql+psycopg")
"""URL schemes served by the ``cluster`` extra's driver, psycopg (3): a bare
``postgresql://`` is given to it, not to SQLAlchemy's default driver (psycopg2)."""


def _is_url(storage: str) -> bool:
    return "://" in storage


def rdb_url(storage: str) -> str:
    """The SQLAlchemy URL of an RDB storage URL: ``postgresql://`` becomes
    ``postgresql+psycopg://``, and either needs psycopg (:class:`MissingExtraError` naming
    the ``cluster`` extra, one line, when it is not installed); others are kept as given."""
    scheme, _, rest = storage.partition("://")
    if scheme not in POSTGRESQL_SCHEMES:
        return storage
    from benchmark.common.extras import require_extra

    require_extra("psycopg")
    return f"postgresql+psycopg://{rest}"


SCHEMA_RACE_SQLSTATES = frozenset({"42P07", "42710", "23505"})
"""PostgreSQL's duplicate_table, duplicate_object and unique_violation: what a worker sees
when another created the same new database's tables (or their types) a moment before it."""


SQLITE_RACE_SIGNS = ("locked", "already exists", "unique constraint failed")
"""What SQLite's messages say in the same race (its driver has no SQLSTATE)."""


def lost_schema_race(error: Exception) -> bool:
    """Whether opening a storage failed only because another worker was creating the same
    new database's tables at that moment (retrying then finds them): on PostgreSQL one of
    :data:`SCHEMA_RACE_SQLSTATES`; on SQLite (whose driver gives no SQLSTATE) a lock held
    past the timeout, a table another worker created after this one looked ("table studies
    already exists") or a row it inserted first (optuna's version row: "UNIQUE constraint
    failed"). Any other error (a wrong password, a missing database, no permission) is not
    retried."""
    import sqlalchemy.exc

    driver_error = getattr(error, "orig", None)
    if getattr(driver_error, "sqlstate", None) in SCHEMA_RACE_SQLSTATES:
        return True
    if isinstance(error, sqlalchemy.exc.OperationalError | sqlalchemy.exc.IntegrityError) \
            and type(driver_error).__module__.startswith("sqlite3"):
        text = str(driver_error).lower()
        return any(sign in text for sign in SQLITE_RACE_SIGNS)
    return False


def open_storage(storage: str | Path, heartbeat_interval_s: int = 60,
                 heartbeat_grace_s: int = 300) -> optuna.storages.BaseStorage:
    """An RDB storage for a URL (with heartbeats: a dead worker's running trial is failed
    after ``heartbeat_grace_s`` and its parameters retried once), else a journal file
    storage at that path (there :func:`fail_dead_workers_trials` does the same for workers
    on this host). SQLite waits up to 60 s for a lock held by another worker; a server's
    connections are checked before each use (one dropped by the network or a server restart
    is replaced, not failed). PostgreSQL (``postgresql://``) is :func:`rdb_url`'s."""
    import optuna

    storage = str(storage)
    if _is_url(storage):
        url = rdb_url(storage)
        engine_kwargs: dict[str, Any] = {"connect_args": {"timeout": 60}} \
            if storage.startswith("sqlite") else {"pool_pre_ping": True}
        import sqlalchemy.exc

        for attempt in range(10):
            try:
                with warnings.catch_warnings():  # heartbeats are "experimental" (optuna 2.8)
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    return optuna.storages.RDBStorage(
                        url, engine_kwargs=engine_kwargs,
                        heartbeat_interval=heartbeat_interval_s, grace_period=heartbeat_grace_s,
                        heartbeat_stale_trial_callback=optuna.storages
                        .RetryHeartbeatStaleTrialCallback(max_retry=1))
            except sqlalchemy.exc.DBAPIError as error:
                if not lost_schema_race(error) or attempt == 9:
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
    text = header + toml_dumps({"schema_version": TUNED_SCHEMA_VERSION, "params": params,
                                 "tuning": tuning})
    rewritten = not plot_path.exists() or not same_but_provenance(path, text)
    if rewritten:  # a rerun of an unchanged study rewrites nothing
        atomic_write_bytes(plot_path, importance_png(
            importances, note, f"{config.method} on {config.task}{levels}: "
            f"{len(complete)} complete, {len(pruned)} pruned trials"))
        atomic_write_text(path, text)
    return TuneResult(best_value=float(best.value), best_params=dict(params),
                      best_trial=best.number, tuned_file=path, importance_plot=plot_path,
                      importances=importances, rewritten=rewritten, **summary)
