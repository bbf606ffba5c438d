"""The superseded single-fidelity tuning protocol: one file
(``ablations/tuning-equal-2026.toml``, formerly ``ablations/tuning.toml``) that tuned every
compared method on equal terms, the workers that run its studies, and its price. Its
successor, the multi-fidelity protocol of ``ablations/tuning.toml``, is
:mod:`benchmark.tune.halving`.

The file names the methods, the task, the tuning runs of a trial (demonstration levels x
seeds, each seed >= ``TUNING_SEED_MIN``), the trial count, the sampler and the pruner, the
objective, and the trial budget as one fraction of each method's budget in a grid study
(``grid``, e.g. ``reduced``): every method gets the same share of the budget it is judged
at. :func:`load_protocol` reads and validates it (errors name the file and the field);
:func:`tune_configs` turns it into one :class:`benchmark.tune.search.TuneConfig` per
method.

``railbench tune work --protocol P --storage URL --out DIR --worker K`` (benchmark.cli.tune)
is one worker: it works the methods in the order given, per method running trials until the
study holds its trial count (finished or running, so workers sharing the storage stop exactly
there), then moves on; after the last method it goes round once more, for trials that
failed meanwhile (a dead worker's, retried). Rerunning it continues. :func:`price` computes
the price line from measured speeds; ``railbench tune spaces`` writes the search-space table.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from benchmark.common.seeding import TUNING_SEED_MIN
from benchmark.study.tuned_params import DEFAULT_TUNED_ROOT
from benchmark.tune.search import OBJECTIVES, TuneConfig, search_space_for

PROTOCOL_SCHEMA_VERSION = 1
DEFAULT_PROTOCOL = Path("ablations/tuning-equal-2026.toml")
"""The superseded single-fidelity protocol, the committed tuned files' (issue 42 replaced it
with ``ablations/tuning.toml``, :mod:`benchmark.tune.halving`)."""


class ProtocolError(ValueError):
    """A tuning protocol file that cannot be used; the message names the file and field."""


@dataclasses.dataclass(frozen=True)
class MethodBudget:
    """One method's trial budget and evaluation, derived from its grid cell."""

    grid_budget_env_steps: int
    budget_env_steps: int
    eval_every_env_steps: int
    eval_episodes: int


@dataclasses.dataclass(frozen=True)
class TuningProtocol:
    """A validated tuning protocol file."""

    path: Path
    digest: str
    """sha256 of the file's settings (canonical JSON of the parsed TOML, so comments do not
    count; first 12 hex digits), recorded in every output."""
    methods: tuple[str, ...]
    task: str
    demo_levels: tuple[str, ...]
    seeds: tuple[int, ...]
    trials: int
    objective: str
    budget_fraction: float
    grid: str
    budgets: Mapping[str, MethodBudget]
    demo_episodes: int
    demo_seed: int
    sampler_seed: int
    sampler_startup_trials: int
    sampler_multivariate: bool
    sampler_constant_liar: bool
    pruner_startup_trials: int
    pruner_warmup_fraction: float
    transfer_to: Mapping[str, tuple[str, ...]]
    """Method -> tasks its tuned parameters are also used on (``tuning report`` writes their
    files, marked as tuned on ``task``)."""
    base_overrides: Mapping[str, Mapping[str, Any]]
    """Method -> fixed config overrides under the sampled ones (tests: cheaper networks)."""

    def record(self) -> dict[str, Any]:
        """What the tuned files record of the protocol (JSON-plain)."""
        return {"file": str(self.path), "sha256_12": self.digest, "trials": self.trials,
                "objective": self.objective, "budget_fraction": self.budget_fraction,
                "grid": self.grid, "demo_levels": list(self.demo_levels),
                "seeds": list(self.seeds), "sampler_seed": self.sampler_seed,
                "sampler_startup_trials": self.sampler_startup_trials,
                "sampler_multivariate": self.sampler_multivariate,
                "sampler_constant_liar": self.sampler_constant_liar,
                "pruner": "median", "pruner_startup_trials": self.pruner_startup_trials,
                "pruner_warmup_fraction": self.pruner_warmup_fraction}


def protocol_field(table: Mapping[str, Any], key: str, kind: type | tuple[type, ...],
                   where: str, default: Any = ...) -> Any:
    """``table[key]`` of a protocol file, checked to be ``kind`` (a bool is no number);
    ``default`` where it is missing, else a :class:`ProtocolError` naming ``where.key``."""
    if key not in table:
        if default is ...:
            raise ProtocolError(f"{where}.{key}: missing (required)")
        return default
    value = table[key]
    if (isinstance(value, bool) and kind is not bool) or not isinstance(value, kind):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ProtocolError(f"{where}.{key}: expected {names}; got {value!r}")
    return value



def grid_budget(grid: str, method: str, task: str, source: str) -> tuple[int, int, int]:
    """(budget, eval every, eval episodes) of ``method`` on ``task`` in the grid spec;
    errors (:class:`ProtocolError`) name ``source``, the protocol file."""
    from benchmark.study.spec import load_study_spec, resolve_spec_path

    spec = load_study_spec(resolve_spec_path(grid))
    entry = spec.methods.get(method)
    if entry is None:
        raise ProtocolError(f"{source}: methods.{method}: not a method of grid {grid!r}")
    if (entry.tasks is not None and task not in entry.tasks) or task not in spec.tasks:
        raise ProtocolError(f"{source}: methods.{method}: grid {grid!r} does not run it on "
                            f"{task}")
    budget = entry.budget_env_steps if entry.budget_env_steps is not None \
        else spec.budget_env_steps[task]
    evaluation = entry.evaluation or spec.evaluation
    return budget, evaluation.every_env_steps, evaluation.episodes


def read_protocol_toml(path: Path) -> dict[str, Any]:
    """A tuning protocol file's TOML; a :class:`ProtocolError` naming the file where it is
    missing or not TOML."""
    if not path.exists():
        raise ProtocolError(f"{path}: no such tuning protocol file")
    try:
        return tomllib.loads(path.read_bytes().decode())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ProtocolError(f"{path}: not valid TOML ({error})") from error


def load_protocol(path: Path | str = DEFAULT_PROTOCOL) -> TuningProtocol:
    """Read and validate a protocol file (module docstring)."""
    path = Path(path)
    data = read_protocol_toml(path)
    where = str(path)
    if data.get("schema_version") != PROTOCOL_SCHEMA_VERSION:
        raise ProtocolError(f"{where}: schema_version: expected {PROTOCOL_SCHEMA_VERSION}; "
                            f"got {data.get('schema_version')!r}")
    task = protocol_field(data, "task", str, where)
    levels = tuple(protocol_field(data, "demo_levels", list, where))
    seeds = tuple(protocol_field(data, "seeds", list, where))
    if not seeds or any(not isinstance(s, int) or isinstance(s, bool) or s < TUNING_SEED_MIN
                        for s in seeds):
        raise ProtocolError(f"{where}.seeds: expected integers >= {TUNING_SEED_MIN} (never "
                            f"an evaluation seed); got {list(seeds)}")
    trials = protocol_field(data, "trials", int, where)
    if trials < 1:
        raise ProtocolError(f"{where}.trials: must be >= 1; got {trials}")
    objective = protocol_field(data, "objective", str, where)
    if objective not in OBJECTIVES:
        raise ProtocolError(f"{where}.objective: expected one of {list(OBJECTIVES)}; got "
                            f"{objective!r}")
    fraction = float(protocol_field(data, "budget_fraction", (int, float), where))
    if not 0.0 < fraction <= 1.0:
        raise ProtocolError(f"{where}.budget_fraction: must be in (0, 1]; got {fraction}")
    grid = protocol_field(data, "grid", str, where)
    sampler = protocol_field(data, "sampler", dict, where)
    if protocol_field(sampler, "kind", str, f"{where}.sampler") != "tpe":
        raise ProtocolError(f"{where}.sampler.kind: only 'tpe' is supported")
    pruner = protocol_field(data, "pruner", dict, where)
    if protocol_field(pruner, "kind", str, f"{where}.pruner") != "median":
        raise ProtocolError(f"{where}.pruner.kind: only 'median' is supported")
    warmup = float(protocol_field(pruner, "warmup_fraction", (int, float), f"{where}.pruner"))
    if not 0.0 <= warmup <= 1.0:
        raise ProtocolError(f"{where}.pruner.warmup_fraction: must be in [0, 1]; got {warmup}")
    evaluation = protocol_field(data, "evaluation", dict, where, {})
    methods_table = protocol_field(data, "methods", dict, where)
    if not methods_table:
        raise ProtocolError(f"{where}.methods: expected a table of method names")
    budgets: dict[str, MethodBudget] = {}
    transfer: dict[str, tuple[str, ...]] = {}
    base: dict[str, dict[str, Any]] = {}
    for method, entry in methods_table.items():
        at = f"{where}.methods.{method}"
        if not isinstance(entry, Mapping):
            raise ProtocolError(f"{at}: expected a table")
        try:
            search_space_for(method)
        except ValueError as error:
            raise ProtocolError(f"{at}: {error}") from error
        grid_budget_steps, every, episodes = grid_budget(grid, method, task, where)
        budget = round(fraction * grid_budget_steps / every) * every  # whole evaluation periods
        episodes = protocol_field(entry, "eval_episodes", int, at, protocol_field(
            evaluation, "episodes", int, f"{where}.evaluation", episodes))
        budgets[method] = MethodBudget(grid_budget_steps, budget, every, episodes)
        transfer[method] = tuple(protocol_field(entry, "transfer_to", list, at, []))
        base[method] = dict(protocol_field(entry, "base_overrides", dict, at, {}))
    protocol = TuningProtocol(
        path=path, digest=hashlib.sha256(json.dumps(data, sort_keys=True).encode())
        .hexdigest()[:12], methods=tuple(methods_table),
        task=task, demo_levels=levels, seeds=seeds, trials=trials, objective=objective,
        budget_fraction=fraction, grid=grid, budgets=budgets,
        demo_episodes=protocol_field(data, "demo_episodes", int, where, 100),
        demo_seed=protocol_field(data, "demo_seed", int, where, 0),
        sampler_seed=protocol_field(sampler, "seed", int, f"{where}.sampler"),
        sampler_startup_trials=protocol_field(sampler, "n_startup_trials", int, f"{where}.sampler"),
        sampler_multivariate=protocol_field(sampler, "multivariate", bool, f"{where}.sampler"),
        sampler_constant_liar=protocol_field(sampler, "constant_liar", bool, f"{where}.sampler"),
        pruner_startup_trials=protocol_field(pruner, "n_startup_trials", int, f"{where}.pruner"),
        pruner_warmup_fraction=warmup, transfer_to=transfer, base_overrides=base)
    try:
        for method in protocol.methods:
            tune_config(protocol, method)
    except ValueError as error:
        raise ProtocolError(f"{where}: {error}") from error
    return protocol


def tune_config(protocol: TuningProtocol, method: str, *, storage: str | None = None,
                out_dir: Path | str = "runs/tuning", tuned_root: Path | str = DEFAULT_TUNED_ROOT,
                worker: int = 0, heartbeat_interval_s: int = 60,
                heartbeat_grace_s: int = 300) -> TuneConfig:
    """The study of one method under the protocol; ``worker`` offsets the sampler seed (each
    worker of a shared study samples its own points)."""
    from benchmark.methods.registry import get_method
    from benchmark.tune.search import evaluations_per_run

    budget = protocol.budgets[method]
    levels = protocol.demo_levels if get_method(method).uses_demos else ()
    runs = max(len(levels), 1) * len(protocol.seeds)
    evaluations = runs * evaluations_per_run(budget.budget_env_steps,
                                             budget.eval_every_env_steps)
    return TuneConfig(
        method=method, task=protocol.task, demo_levels=levels, trials=protocol.trials,
        budget_env_steps=budget.budget_env_steps,
        eval_every_env_steps=budget.eval_every_env_steps, eval_episodes=budget.eval_episodes,
        seeds=protocol.seeds, demo_episodes=protocol.demo_episodes,
        demo_seed=protocol.demo_seed, base_overrides=protocol.base_overrides.get(method, {}),
        objective=protocol.objective, storage=storage,
        study_name=f"{method}-{protocol.task}", out_dir=Path(out_dir),
        tuned_root=Path(tuned_root), sampler_seed=protocol.sampler_seed + worker,
        sampler_startup_trials=protocol.sampler_startup_trials,
        sampler_multivariate=protocol.sampler_multivariate,
        sampler_constant_liar=protocol.sampler_constant_liar,
        pruner_startup_trials=protocol.pruner_startup_trials,
        pruner_warmup_evaluations=int(protocol.pruner_warmup_fraction * evaluations),
        enqueue_reference=True, heartbeat_interval_s=heartbeat_interval_s,
        heartbeat_grace_s=heartbeat_grace_s)


# ----- workers -------------------------------------------------------------------------------
def trial_price_s(study: Any) -> float | None:
    """Seconds a trial of ``study`` takes: the mean wall time of its completed trials (a
    pruned one stops early, so this is what a trial may need); None before any completed."""
    from optuna.trial import TrialState

    seconds = [(t.datetime_complete - t.datetime_start).total_seconds()
               for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
               if t.datetime_start and t.datetime_complete and not t.user_attrs.get("surplus")]
    return sum(seconds) / len(seconds) if seconds else None


def work(protocol: TuningProtocol, *, storage: str, out_dir: Path | str, worker: int = 0,
         methods: Sequence[str] | None = None, log: Any = print,
         heartbeat_interval_s: int = 60, heartbeat_grace_s: int = 300,
         deadline: float | None = None) -> None:
    """One worker (module docstring): the methods in order, each until its study holds the
    trial count, then one more round for trials failed meanwhile.

    ``deadline`` (a ``time.time()``): start a trial only if its price
    (:func:`trial_price_s`; unpriced before the study's first completed trial) fits in the
    time left, else go on to the next method; a running trial runs to its end, so the
    worker ends with no trial half-run (``tune snapshot`` keeps finished runs only: a trial
    cut short would train its unfinished run again on the next machine)."""
    import optuna

    from benchmark.tune.search import make_objective
    from benchmark.tune.study import open_study, run_one_trial

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    order = list(methods or protocol.methods)
    unknown = sorted(set(order) - set(protocol.methods))
    if unknown:
        raise ProtocolError(f"{protocol.path}: methods {unknown} are not in the protocol "
                            f"(it has {list(protocol.methods)})")
    for round_number in (1, 2):
        for method in order:
            config = tune_config(protocol, method, storage=storage, out_dir=out_dir,
                                 worker=worker, heartbeat_interval_s=heartbeat_interval_s,
                                 heartbeat_grace_s=heartbeat_grace_s)
            study = open_study(config)
            objective = make_objective(config, search_space_for(method),
                                     _LogBar(log, f"worker {worker}: {method}"), None)
            log(f"worker {worker}: {method} (round {round_number})")
            while not _out_of_time(study, config.trials, deadline, log,
                                   f"worker {worker}: {method}") and (
                    trial := run_one_trial(study, config, objective)) is not None:
                log(f"worker {worker}: {method}: trial {trial.number} "
                    f"{trial.state.name.lower()}, value {trial.value}")
    log(f"worker {worker}: nothing left to run")


def _out_of_time(study: Any, trials: int, deadline: float | None, log: Any,
                 prefix: str) -> bool:
    """Whether a trial of ``study`` is left to start but would not finish before
    ``deadline`` (said in the log)."""
    if deadline is None:
        return False
    import time

    from optuna.trial import TrialState

    from benchmark.tune.study import count_trials

    if count_trials(study, TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING) >= trials:
        return False  # nothing to start (run_one_trial says so)

    left_s = deadline - time.time()
    price_s = trial_price_s(study)
    if left_s <= 0 or (price_s is not None and price_s > left_s):
        priced = "unpriced" if price_s is None else f"priced {price_s / 3600:.2f} h"
        log(f"{prefix}: no trial started: {priced}, {max(0.0, left_s) / 3600:.2f} h left "
            "(--max-hours)")
        return True
    return False


class _LogBar:
    """The trial reporter's progress bar as log lines (one per evaluation)."""

    def __init__(self, log: Any, prefix: str) -> None:
        self.log, self.prefix = log, prefix

    def set_postfix_str(self, text: str) -> None:
        self.log(f"{self.prefix}: {text}")


# ----- price and search spaces --------------------------------------------------------------
def price(protocol: TuningProtocol, speeds: Mapping[str, float],
          bc_run_s: float) -> dict[str, float]:
    """Core-hours per method of the whole tuning (trials x runs x trial budget / speed,
    pruning ignored); ``speeds``: env steps per second per method, ``bc_run_s``: seconds of
    one offline run."""
    hours = {}
    for method in protocol.methods:
        config = tune_config(protocol, method)
        runs = protocol.trials * len(config.runs)
        if config.budget_env_steps == 0:
            hours[method] = runs * bc_run_s / 3600
        else:
            hours[method] = runs * config.budget_env_steps / speeds[method] / 3600
    return hours


def search_space_table(protocol: TuningProtocol) -> str:
    """Markdown: each method's searched parameters, their ranges and reference values."""
    import optuna

    from benchmark.tune.search import reference_params

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    lines = [f"# Search spaces of the tuning protocol (`{protocol.path}`)", "",
             f"> Generated by `railbench tune spaces --protocol {protocol.path}`; do not edit.",
             "> Ranges are closed; `log` ranges are sampled uniformly in log scale. The "
             "reference value (the method's default, trial 0 of every study) lies in each "
             "range.", "",
             "| method | parameter | range | scale | reference |", "|---|---|---|---|---|"]
    for method in protocol.methods:
        space = search_space_for(method)
        probe = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0)).ask()
        space(probe)
        reference = reference_params(method, space)
        for name, distribution in probe.distributions.items():
            if isinstance(distribution, optuna.distributions.CategoricalDistribution):
                span = "{" + ", ".join(str(c).lower() if isinstance(c, bool) else str(c)
                                       for c in distribution.choices) + "}"
                scale = "choice"
            else:
                span = f"[{distribution.low:g}, {distribution.high:g}]"
                scale = "log" if getattr(distribution, "log", False) else "linear"
            value = reference[name]
            shown = str(value).lower() if isinstance(value, bool) else f"{value:g}" \
                if isinstance(value, float) else str(value)
            lines.append(f"| {method} | `{name}` | {span} | {scale} | {shown} |")
        lines.append(f"| {method} | *{len(probe.distributions)} parameters* | | | |")
    return "\n".join(lines) + "\n"
