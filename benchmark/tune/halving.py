"""The multi-fidelity tuning protocol (``ablations/tuning.toml``): successive halving that
ends at the full budget, then a selection on two tuning seeds. This module holds the
protocol file (:func:`load_halving_protocol`), each method's sampled configurations
(:func:`sample_trials`), the rules (:func:`rung_env_steps`, :func:`promote`, :func:`adopt`),
the plan (:func:`plan`) and its price at measured speeds (:func:`price`). Running it is
:mod:`benchmark.tune.halving_search`; its report :mod:`benchmark.tune.halving_report`.

Per method, with N sampled configurations (the same N for every method):

- *Rungs.* Trial 0 is the reference parameters (the method's defaults in the searched
  fields), trials 1..N are sampled. Every trial trains one run per demonstration level on
  the first tuning seed; each run is the full-budget run, stopped at the rung's env steps
  (``rungs``: fractions of the method's budget in the grid study, the last 1.0) and
  continued from its checkpoint when the trial is promoted, so its curve at a rung is the
  start of the full run's. A trial's runs advance together: it is scored at a rung once all
  of them reached it (``auc`` over the rung's env steps, averaged over the levels).
- *Promotion.* After a rung the top 1/``reduction_factor`` (rounded up) of its sampled
  trials continue; ties go to the lower trial number. The reference continues besides,
  whatever its score: it is never pruned and always reaches the full budget. Nothing is
  pruned between rungs.
- *Offline methods* (budget 0 in the grid: ``bc`` trains on its dataset) have one rung:
  every trial is a full-budget trial, with the same trial count.
- *Selection.* The reference and the best finisher (the best sampled trial of the last
  rung) each train a full-budget run per level on the second tuning seed. Their score:
  ``auc`` over the full budget averaged over the levels and the two seeds. The finisher is
  adopted only if it beats the reference by more than ``margin``; else the reference is
  kept (the tuned file says so, with both scores).
- *Sampling.* Random search (Optuna's ``RandomSampler``) over the method's
  ``search_space``, drawn up front; its seed mixes the protocol's seed with a stable hash
  of the method's name (:func:`method_sampler_seed`), so no two methods' studies share
  draws, and the same file draws the same configurations on any machine.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.common.seeding import TUNING_SEED_MIN
from benchmark.tune.protocol import (
    ProtocolError,
    grid_budget,
    protocol_field,
    read_protocol_toml,
)

HALVING_SCHEMA_VERSION = 2
"""``schema_version`` of a halving protocol file (1 is the superseded single-fidelity one,
:mod:`benchmark.tune.protocol`)."""
HALVING_KIND = "successive-halving"
DEFAULT_HALVING_PROTOCOL = Path("ablations/tuning.toml")
DEFAULT_SPEEDS_ROOT = Path("results/studies/reduced")
"""Committed run records whose wall times price the protocol (:func:`price`)."""


@dataclasses.dataclass(frozen=True)
class MethodRungs:
    """One method's budgets under the protocol, derived from its grid cell."""

    budget_env_steps: int
    """The method's budget in the grid study: every run's budget, the last rung."""
    rung_env_steps: tuple[int, ...]
    """Env steps each rung ends at (whole evaluation periods; the last is the budget;
    ``(0,)`` for an offline method)."""
    eval_every_env_steps: int
    eval_episodes: int
    transfer_to: tuple[str, ...]
    """Tasks the adopted parameters are also written for (marked ``applied_to_task``)."""
    base_overrides: Mapping[str, Any]
    """Fixed config overrides under the sampled ones (tests: cheaper networks)."""


@dataclasses.dataclass(frozen=True)
class HalvingProtocol:
    """A validated halving protocol file (module docstring)."""

    path: Path
    digest: str
    """sha256 of the file's settings (canonical JSON of the parsed TOML; first 12 hex)."""
    task: str
    grid: str
    demo_levels: tuple[str, ...]
    demo_episodes: int
    demo_seed: int
    objective: str
    sampled: int
    """N: sampled configurations per method, besides the reference."""
    rungs: tuple[float, ...]
    """Rung fractions of each method's grid budget, increasing, the last 1.0."""
    reduction_factor: int
    """The top 1/this of a rung's sampled trials continue."""
    sampler_seed: int
    search_seed: int
    """Tuning seed of the rungs' runs."""
    selection_seed: int
    """Tuning seed of the selection's second full-budget runs."""
    margin: float
    """auc by which the best finisher must beat the reference to be adopted."""
    methods: Mapping[str, MethodRungs]

    def record(self) -> dict[str, Any]:
        """What the tuned files record of the protocol (JSON-plain)."""
        return {"file": str(self.path), "sha256_12": self.digest, "kind": HALVING_KIND,
                "sampled": self.sampled, "rungs": list(self.rungs),
                "reduction_factor": self.reduction_factor, "objective": self.objective,
                "grid": self.grid, "demo_levels": list(self.demo_levels),
                "seeds": [self.search_seed, self.selection_seed],
                "sampler": "random", "sampler_seed": self.sampler_seed,
                "margin": self.margin}


def rung_env_steps(budget_env_steps: int, fractions: Sequence[float],
                   every_env_steps: int) -> tuple[int, ...]:
    """Env steps of each rung: each fraction of the budget, rounded to whole evaluation
    periods (so a rung ends at an evaluation), the last the budget itself; ``(0,)`` for an
    offline method. Raises ``ValueError`` where two rungs round to the same env step."""
    if budget_env_steps == 0:
        return (0,)
    steps = [round(f * budget_env_steps / every_env_steps) * every_env_steps
             for f in fractions[:-1]] + [budget_env_steps]
    if any(s <= 0 for s in steps) or any(b <= a for a, b in itertools.pairwise(steps)):
        raise ValueError(f"rungs {list(fractions)} of {budget_env_steps} env steps give "
                         f"{steps} in whole evaluation periods ({every_env_steps}): need "
                         "distinct, increasing rungs")
    return tuple(steps)


def load_halving_protocol(path: Path | str = DEFAULT_HALVING_PROTOCOL) -> HalvingProtocol:
    """Read and validate a halving protocol file; errors name the file and the field."""
    from benchmark.methods.registry import get_method
    from benchmark.tune.search import search_space_for

    path = Path(path)
    data = read_protocol_toml(path)
    where = str(path)
    if data.get("schema_version") != HALVING_SCHEMA_VERSION:
        raise ProtocolError(f"{where}.schema_version: expected {HALVING_SCHEMA_VERSION} (a "
                            f"halving protocol); got {data.get('schema_version')!r}")
    if protocol_field(data, "kind", str, where) != HALVING_KIND:
        raise ProtocolError(f"{where}.kind: expected {HALVING_KIND!r}; got {data['kind']!r}")
    task = protocol_field(data, "task", str, where)
    grid = protocol_field(data, "grid", str, where)
    levels = protocol_field(data, "demo_levels", list, where)
    if not all(isinstance(level, str) for level in levels) or len(set(levels)) != len(levels):
        raise ProtocolError(f"{where}.demo_levels: expected distinct level names; got {levels}")
    objective = protocol_field(data, "objective", str, where)
    if objective != "auc":
        raise ProtocolError(f"{where}.objective: only 'auc' is supported; got {objective!r}")
    search = protocol_field(data, "search", dict, where)
    at = f"{where}.search"
    sampled = protocol_field(search, "sampled", int, at)
    if sampled < 1:
        raise ProtocolError(f"{at}.sampled: must be >= 1; got {sampled}")
    rungs = protocol_field(search, "rungs", list, at)
    if not rungs or not all(isinstance(f, int | float) and not isinstance(f, bool)
                            for f in rungs):
        raise ProtocolError(f"{at}.rungs: expected a list of budget fractions; got {rungs}")
    rungs = [float(f) for f in rungs]
    if rungs[-1] != 1.0 or any(not 0.0 < f <= 1.0 for f in rungs) or \
            any(b <= a for a, b in itertools.pairwise(rungs)):
        raise ProtocolError(f"{at}.rungs: expected increasing fractions in (0, 1] ending at "
                            f"1.0 (the last rung is the full budget); got {rungs}")
    factor = protocol_field(search, "reduction_factor", int, at)
    if factor < 2:
        raise ProtocolError(f"{at}.reduction_factor: must be >= 2; got {factor}")
    if protocol_field(search, "sampler", str, at) != "random":
        raise ProtocolError(f"{at}.sampler: only 'random' is supported; got "
                            f"{search['sampler']!r}")
    sampler_seed = protocol_field(search, "seed", int, at)
    selection = protocol_field(data, "selection", dict, where)
    at = f"{where}.selection"
    seeds = protocol_field(selection, "seeds", list, at)
    if len(seeds) != 2 or len(set(seeds)) != 2 or any(
            not isinstance(s, int) or isinstance(s, bool) or s < TUNING_SEED_MIN for s in seeds):
        raise ProtocolError(f"{at}.seeds: expected two distinct integers >= {TUNING_SEED_MIN} "
                            f"(never an evaluation seed): the rungs' and the selection's "
                            f"second; got {seeds}")
    margin = float(protocol_field(selection, "margin", (int, float), at))
    if not 0.0 <= margin < 1.0:
        raise ProtocolError(f"{at}.margin: must be in [0, 1) (an auc difference); got {margin}")
    evaluation = protocol_field(data, "evaluation", dict, where, {})
    methods_table = protocol_field(data, "methods", dict, where)
    if not methods_table:
        raise ProtocolError(f"{where}.methods: expected a table of method names")
    methods: dict[str, MethodRungs] = {}
    for method, entry in methods_table.items():
        at = f"{where}.methods.{method}"
        if not isinstance(entry, Mapping):
            raise ProtocolError(f"{at}: expected a table")
        try:
            search_space_for(method)
            uses_demos = get_method(method).uses_demos
        except ValueError as error:
            raise ProtocolError(f"{at}: {error}") from error
        if uses_demos and not levels:
            raise ProtocolError(f"{where}.demo_levels: {method} learns from demonstrations; "
                                "name at least one level")
        budget, every, episodes = grid_budget(grid, method, task, where)
        episodes = protocol_field(entry, "eval_episodes", int, at, protocol_field(
            evaluation, "episodes", int, f"{where}.evaluation", episodes))
        try:
            steps = rung_env_steps(budget, rungs, every)
        except ValueError as error:
            raise ProtocolError(f"{where}.search.rungs: {method}: {error}") from error
        methods[method] = MethodRungs(
            budget, steps, every, episodes,
            tuple(protocol_field(entry, "transfer_to", list, at, [])),
            dict(protocol_field(entry, "base_overrides", dict, at, {})))
    protocol = HalvingProtocol(
        path=path, digest=hashlib.sha256(json.dumps(data, sort_keys=True).encode())
        .hexdigest()[:12], task=task, grid=grid, demo_levels=tuple(levels),
        demo_episodes=protocol_field(data, "demo_episodes", int, where, 100),
        demo_seed=protocol_field(data, "demo_seed", int, where, 0), objective=objective,
        sampled=sampled, rungs=tuple(rungs), reduction_factor=factor,
        sampler_seed=sampler_seed, search_seed=seeds[0], selection_seed=seeds[1],
        margin=margin, methods=methods)
    for method in methods:  # the levels and fixed overrides make valid runs
        try:
            for level in levels_of(protocol, method):
                run_spec(protocol, method, {}, protocol.search_seed, level).method_config()
                if level is not None:
                    from benchmark.demos import quality

                    quality.get_level(task, level)
        except (ValueError, KeyError) as error:
            raise ProtocolError(f"{where}.methods.{method}: {error}") from error
    return protocol


def levels_of(protocol: HalvingProtocol, method: str) -> tuple[str | None, ...]:
    """The demonstration levels of a trial's runs (``(None,)``: a method without demos)."""
    from benchmark.methods.registry import get_method

    return protocol.demo_levels if get_method(method).uses_demos else (None,)


def run_spec(protocol: HalvingProtocol, method: str, overrides: Mapping[str, Any], seed: int,
             level: str | None) -> Any:
    """The full-budget run of one trial at one level and seed (a rung stops it early)."""
    from benchmark.run.spec import RunSpec

    rungs = protocol.methods[method]
    clash = sorted(set(overrides) & set(rungs.base_overrides))
    if clash:
        raise ValueError(f"sampled field(s) {clash} are also fixed by base_overrides")
    return RunSpec(method=method, task=protocol.task, seed=seed,
                   budget_env_steps=rungs.budget_env_steps, demo_level=level,
                   demo_episodes=protocol.demo_episodes, demo_seed=protocol.demo_seed,
                   config_overrides={**rungs.base_overrides, **overrides},
                   eval_every_env_steps=rungs.eval_every_env_steps,
                   eval_episodes=rungs.eval_episodes)


# ----- sampling ------------------------------------------------------------------------------
def method_sampler_seed(sampler_seed: int, method: str) -> int:
    """The sampler seed of one method's study: the protocol's seed and the first 8 bytes of
    sha256(method name) mixed by ``numpy.random.SeedSequence`` (stable across processes and
    machines, unlike ``hash()``)."""
    key = int.from_bytes(hashlib.sha256(method.encode()).digest()[:8], "big")
    return int(np.random.SeedSequence([sampler_seed, key]).generate_state(1)[0])


@dataclasses.dataclass(frozen=True)
class Trial:
    """One configuration of a method's search."""

    number: int
    """0: the reference; 1..N: sampled, in the order drawn."""
    params: dict[str, Any]
    """Optuna parameters (the search space's names)."""
    overrides: dict[str, Any]
    """The config overrides they give (what a tuned file's ``[params]`` holds)."""

    @property
    def reference(self) -> bool:
        return self.number == 0


def sample_trials(protocol: HalvingProtocol, method: str) -> list[Trial]:
    """Trial 0 (the reference parameters) and the N configurations drawn up front by a
    ``RandomSampler`` seeded with :func:`method_sampler_seed`."""
    import optuna

    from benchmark.tune.search import reference_params, search_space_for

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    space = search_space_for(method)
    reference = reference_params(method, space)
    trials = [Trial(0, reference, space(optuna.trial.FixedTrial(reference)))]
    sampler = optuna.samplers.RandomSampler(
        seed=method_sampler_seed(protocol.sampler_seed, method))
    study = optuna.create_study(sampler=sampler, direction="maximize")
    for number in range(1, protocol.sampled + 1):
        trial = study.ask()
        overrides = space(trial)
        trials.append(Trial(number, dict(trial.params), overrides))
    # JSON-plain, as the search's state file keeps them (and compares them on a resume)
    plain = json.loads(json.dumps([dataclasses.asdict(t) for t in trials]))
    return [Trial(**entry) for entry in plain]


# ----- the rules -----------------------------------------------------------------------------
def promote(scores: Mapping[int, float], factor: int, reference: int = 0) -> list[int]:
    """The trials that continue after a rung: the top ``ceil(n / factor)`` of the ``n``
    sampled trials by score (ties: the lower trial number first), and the reference
    whatever its score. Sorted by trial number."""
    challengers = sorted((number for number in scores if number != reference),
                         key=lambda number: (-scores[number], number))
    kept = challengers[:max(1, math.ceil(len(challengers) / factor))] if challengers else []
    return sorted({*kept, *([reference] if reference in scores else [])})


def best_finisher(scores: Mapping[int, float], reference: int = 0) -> int | None:
    """The best sampled trial (ties: the lower number); None if only the reference."""
    challengers = [number for number in scores if number != reference]
    return min(challengers, key=lambda number: (-scores[number], number)) \
        if challengers else None


def adopt(reference_score: float, challenger_score: float, margin: float) -> bool:
    """Whether the challenger replaces the reference: it beats it by more than ``margin``
    (a win by the margin or less keeps the reference)."""
    return challenger_score - reference_score > margin


def trials_per_rung(sampled: int, rungs: int, factor: int) -> list[int]:
    """Trials (reference included) at each rung of a search with ``sampled`` configs."""
    counts, challengers = [], sampled
    for index in range(rungs):
        if index:
            challengers = max(1, math.ceil(challengers / factor))
        counts.append(challengers + 1)
    return counts


# ----- plan and price ------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class MethodPlan:
    """What a method's search trains, and its price."""

    method: str
    trials: list[int]
    """Trials at each rung (reference included), then the selection's 2."""
    rung_env_steps: tuple[int, ...]
    runs_per_trial: int
    env_steps: int
    """Env steps trained in all (0 for an offline method)."""
    runs: int
    """Runs started (an offline method's runs each cost one run's time)."""
    core_hours: float | None
    """At measured speeds (None: no finished run of the method to measure)."""
    priced_from: str | None


def plan(protocol: HalvingProtocol, method: str, speeds: Any = None,
         speeds_label: str = str(DEFAULT_SPEEDS_ROOT)) -> MethodPlan:
    """The method's search: trials per rung, env steps, and (with ``speeds``, a
    :class:`benchmark.study.pricing.MeasuredSpeeds`) its single-core hours. A run continued
    to the next rung costs only the env steps between the rungs."""
    rungs = protocol.methods[method]
    per_trial = len(levels_of(protocol, method))
    counts = trials_per_rung(protocol.sampled, len(rungs.rung_env_steps),
                             protocol.reduction_factor)
    env_steps, previous = 0, 0
    for count, steps in zip(counts, rungs.rung_env_steps, strict=True):
        env_steps += count * per_trial * (steps - previous)
        previous = steps
    env_steps += 2 * per_trial * rungs.budget_env_steps  # the selection's second seed
    runs = (counts[0] + 2) * per_trial
    hours, source = None, None
    if speeds is not None:
        from benchmark.study.pricing import price_run

        if rungs.budget_env_steps == 0:
            priced = price_run(speeds, speeds, speeds_label, protocol.task, method, 0, 0)
            seconds = None if priced is None else priced[0] * runs
        else:
            priced = price_run(speeds, speeds, speeds_label, protocol.task, method, env_steps, 0)
            seconds = None if priced is None else priced[0]
        if priced is not None:
            hours = seconds / 3600
            source = speeds_label if priced[1] == "this study" else priced[1]
    return MethodPlan(method, [*counts, 2], rungs.rung_env_steps, per_trial, env_steps, runs,
                      hours, source)


def price(protocol: HalvingProtocol, speeds_roots: Sequence[Path | str] = (DEFAULT_SPEEDS_ROOT,),
          ) -> list[MethodPlan]:
    """Every method's :class:`MethodPlan`, priced at the wall time per env step (per run,
    offline) of the finished runs under ``speeds_roots`` (the committed grid records)."""
    from benchmark.study.pricing import finished_speeds

    speeds = finished_speeds(speeds_roots)
    label = ", ".join(map(str, speeds_roots))
    return [plan(protocol, method, speeds, label) for method in protocol.methods]


def plan_text(protocol: HalvingProtocol, plans: Sequence[MethodPlan]) -> str:
    """The plan and price as lines (``railbench tune halving --dry-run``; the protocol
    file's header quotes them)."""
    lines = [f"{protocol.path} (sha256 {protocol.digest}): N = {protocol.sampled} sampled "
             f"+ the reference per method, rungs {', '.join(f'{f:g}' for f in protocol.rungs)}"
             f" of the budget, top 1/{protocol.reduction_factor} continue; selection on "
             f"seeds {protocol.search_seed} and {protocol.selection_seed}, margin "
             f"{protocol.margin:g}"]
    total = 0.0
    for item in plans:
        rungs = ", ".join(f"{n} x {s}" for n, s in
                          zip(item.trials, item.rung_env_steps, strict=False))
        cost = "unpriced (no finished run to measure)" if item.core_hours is None \
            else f"{item.core_hours:.{1 if item.core_hours >= 0.1 else 2}f} core-hours " \
            f"(speed of {item.priced_from})"
        total += item.core_hours or 0.0
        lines.append(f"  {item.method}: trials x env steps per rung {rungs}; selection 2 x "
                     f"{protocol.methods[item.method].budget_env_steps}; "
                     f"{item.runs_per_trial} run(s) per trial; "
                     f"{item.env_steps / 1e6:.2f}M env steps, {item.runs} runs: {cost}")
    lines.append(f"  total: {total:.1f} core-hours")
    return "\n".join(lines)
