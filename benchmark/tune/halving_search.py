"""Running one method's search under the halving protocol (:mod:`benchmark.tune.halving`:
the rules): rung by rung, then the selection, then the tuned file. ``railbench tune
halving`` calls :func:`run_search` per method.

Files, under ``<out>/<method>/``:

- ``trial-<k>/<level>-seed<s>/``: one run directory per run (:mod:`benchmark.run.train`),
  each the full-budget run, stopped at a rung's env steps and continued from its
  checkpoint at the next;
- ``halving.json``: the search's state (:data:`STATE_SCHEMA_VERSION`), rewritten atomically
  after every trial scored: the trials, each rung's members, scores and promotions, the
  selection and the decision. A killed search (even by SIGKILL) rerun with the same
  ``--out`` reads it and goes on: a trial scored is not trained again, a run killed
  mid-rung continues from its checkpoint (its curve is the uninterrupted run's). The state
  is tied to the protocol file's settings (its sha256) and to the sampled configurations:
  a rerun under another is refused.
- ``<out>/.<method>.lock``: held by the process working the method's search (a second one
  is refused), or copying it (:mod:`benchmark.tune.halving_carry`).

The objective at a rung is each run's ``auc`` over the rung's env steps (the area under its
success curve up to there, divided by them), averaged over the trial's runs; a run whose
losses became non-finite scores 0 there and at every later rung (it is not trained again).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import fcntl
import json
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.common.fileio import atomic_write_bytes, atomic_write_text
from benchmark.run.spec import RunSpec
from benchmark.run.train import NonFiniteLossError
from benchmark.study.tuned_params import TUNED_SCHEMA_VERSION, tuned_params_path
from benchmark.tune.halving import (
    HalvingProtocol,
    Trial,
    adopt,
    best_finisher,
    levels_of,
    promote,
    run_spec,
    sample_trials,
)
from benchmark.tune.search import DEFAULT_TUNED_OUT, run_auc

STATE_FILE = "halving.json"
STATE_SCHEMA_VERSION = 1
DEFAULT_OUT = Path("runs/tuning/halving")
"""Where the searches' runs and state go unless told (not committed: runs keep
checkpoints)."""
REFERENCE_KEPT = "reference kept"
CHALLENGER_ADOPTED = "challenger adopted"

Curve = list[tuple[int, float]]
"""(env steps, success rate) of each evaluation of a run, in order."""
Trainer = Callable[[RunSpec, Path, int], Curve]
"""Trains (or continues) a run in a directory until it has evaluated at the given env steps
(its budget: to the end) and returns its curve so far; :func:`train_to` by default, a
stand-in with hand-made curves in tests."""


class HalvingStateError(ValueError):
    """A search's state that cannot be continued as asked (the message says why)."""


def trains(records: Sequence[Any], state: str, env_steps: int, budget_env_steps: int) -> bool:
    """Whether :func:`train_to` trains a run with these records and status state: not when
    it is done, nor when its curve already reaches a rung short of the budget."""
    reached = bool(records) and records[-1].env_steps >= env_steps
    return state != "done" and not (reached and env_steps < budget_env_steps)


def train_to(spec: RunSpec, directory: Path, env_steps: int,
             command: Sequence[str] | None = None) -> Curve:
    """The plain :data:`Trainer`: ``train_run`` resumed from the run's checkpoint and
    stopped after its evaluation at ``env_steps`` (the run stays resumable); nothing is
    trained where :func:`trains` says so."""
    from benchmark.run.directory import read_curve, read_status
    from benchmark.run.train import train_run

    records = read_curve(directory)
    if trains(records, read_status(directory)["state"], env_steps, spec.budget_env_steps):
        train_run(spec, directory, progress=False, command=command,
                  on_record=lambda record: record.env_steps >= env_steps)
        records = read_curve(directory)
    return [(int(r.env_steps), float(r.success_rate)) for r in records]


# ----- runs carried without their checkpoint (benchmark.tune.halving_carry) -----------------
CARRIED_CURVE_FILE = "curve.carried.jsonl"
"""The recorded curve of a run carried without its checkpoint, kept until the retrained
run has reproduced it."""
UNCOMPARED_FIELDS = ("wall_s",)
"""Fields of an evaluation record a retrained run need not reproduce: its timing."""


class CarriedRunMismatchError(HalvingStateError):
    """A run trained again from env step 0 whose curve differs from the one it carried."""


def _records(path: Path) -> dict[int, dict[str, Any]]:
    """env steps -> the evaluation record (less its timing) of a ``curve.jsonl``-format
    file."""
    records: dict[int, dict[str, Any]] = {}
    if not path.exists():
        return records
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        try:
            record = json.loads(line)
            records[int(record["env_steps"])] = {
                k: v for k, v in record.items() if k not in UNCOMPARED_FIELDS}
        except (ValueError, KeyError, TypeError, AttributeError) as error:
            raise HalvingStateError(f"{path}:{number}: not an evaluation record "
                                    f"({error})") from None
    return records


def keep_carried_curve(directory: Path) -> bool:
    """Before a run with records and no checkpoint is trained again: keep its curve as
    :data:`CARRIED_CURVE_FILE` (once: a file already there is the original). True if the
    run now carries a curve to reproduce."""
    carried = directory / CARRIED_CURVE_FILE
    if carried.exists():
        return True
    curve = directory / "curve.jsonl"
    if (directory / "checkpoint.pt").exists() or not curve.exists() \
            or not curve.read_text().strip():
        return False
    atomic_write_bytes(carried, curve.read_bytes())
    return True


def check_carried_curve(directory: Path) -> int:
    """Compare a retrained run's curve with the one it carried: every carried evaluation
    up to the run's last must be in it, each field but the timing the same
    (:class:`CarriedRunMismatchError` otherwise). Once the run has passed them all the
    carried file goes. Returns how many carried evaluations were checked (0: none
    carried)."""
    carried_path = directory / CARRIED_CURVE_FILE
    if not carried_path.exists():
        return 0
    carried = _records(carried_path)
    now = _records(directory / "curve.jsonl")
    reached = max(now, default=-1)
    checked = 0
    for env_steps, record in sorted(carried.items()):
        if env_steps > reached:
            break
        if now.get(env_steps) != record:
            differ = "no evaluation there" if env_steps not in now else ", ".join(
                f"{k} {record.get(k)!r} recorded, {now[env_steps].get(k)!r} now"
                for k in sorted(set(record) | set(now[env_steps]))
                if record.get(k) != now[env_steps].get(k))
            raise CarriedRunMismatchError(
                f"{directory}: trained again from env step 0 (carried without its "
                f"checkpoint), the run does not reproduce its recorded curve at env step "
                f"{env_steps}: {differ}. The rungs scored on the recorded curve would be "
                f"another run's; the machine (its CPU model), the library versions or the "
                f"code differ from the run's (run.json, segments). The recorded curve is "
                f"kept in {carried_path.name}. Continue the search where it started, or "
                f"begin it again under another --out")
        checked += 1
    if reached >= max(carried):
        carried_path.unlink()
    return checked


def train_carried(spec: RunSpec, directory: Path, env_steps: int,
                  command: Sequence[str] | None = None,
                  log: Callable[[str], Any] | None = None) -> Curve:
    """The search's default trainer: :func:`train_to`, for runs that may have been carried
    to this machine without their checkpoint (:mod:`benchmark.tune.halving_carry`): such a
    run is trained again from env step 0 and must reproduce its recorded curve. One whose
    losses become non-finite before the end of its recorded curve did not reproduce it
    either."""
    from benchmark.run.directory import read_curve, read_status

    carried = trains(read_curve(directory), read_status(directory)["state"], env_steps,
                     spec.budget_env_steps) and keep_carried_curve(directory)
    try:
        curve = train_to(spec, directory, env_steps, command)
    except NonFiniteLossError as error:
        if carried:
            check_carried_curve(directory)
            if (directory / CARRIED_CURVE_FILE).exists():
                raise CarriedRunMismatchError(
                    f"{directory}: trained again from env step 0 (carried without its "
                    f"checkpoint), its losses became non-finite before the end of its "
                    f"recorded curve ({error}); the recorded run's did not. The recorded "
                    f"curve is kept in {CARRIED_CURVE_FILE}") from error
        raise
    checked = check_carried_curve(directory) if carried else 0
    if checked and log is not None:
        log(f"{directory}: trained again from env step 0 (carried without its checkpoint): "
            f"its {checked} recorded evaluations reproduced")
    return curve


def run_directory_name(level: str | None, seed: int) -> str:
    """``<level>-seed<s>``, or ``seed<s>`` for a method without demonstrations."""
    return f"{level}-seed{seed}" if level else f"seed{seed}"


def method_dir(out_dir: Path | str, method: str) -> Path:
    return Path(out_dir) / method


def trial_dir(out_dir: Path | str, method: str, number: int) -> Path:
    return method_dir(out_dir, method) / f"trial-{number:04d}"


def curve_auc(curve: Curve, env_steps: int) -> float:
    """A run's ``auc`` over [0, env_steps] (evaluations after it ignored); an offline run's
    (``env_steps`` 0) last evaluation's success."""
    kept = [(s, v) for s, v in curve if s <= env_steps]
    if not kept:
        raise ValueError(f"no evaluation at or before env step {env_steps}")
    steps, success = zip(*kept, strict=True)
    return run_auc(list(steps), list(success), env_steps)


# ----- state ---------------------------------------------------------------------------------
def state_path(out_dir: Path | str, method: str) -> Path:
    return method_dir(out_dir, method) / STATE_FILE


def read_state(out_dir: Path | str, method: str) -> dict[str, Any] | None:
    """The method's search state (None before it started)."""
    path = state_path(out_dir, method)
    if not path.exists():
        return None
    state = json.loads(path.read_text())
    if state.get("schema_version") != STATE_SCHEMA_VERSION:
        raise HalvingStateError(f"{path}: schema_version {state.get('schema_version')!r}; "
                                f"this code reads {STATE_SCHEMA_VERSION}")
    return state


def check_protocol(state: Mapping[str, Any], protocol: HalvingProtocol, path: Path) -> None:
    """Refuse a state written under another protocol file (its sha256 differs): its rungs,
    trials and decision answer that file, not this one."""
    if state["protocol"]["sha256_12"] != protocol.digest:
        raise HalvingStateError(
            f"{path}: this search was run under {state['protocol']['file']} (sha256 "
            f"{state['protocol']['sha256_12']}), not {protocol.path} (sha256 "
            f"{protocol.digest}); use another --out")


def _write_state(out_dir: Path | str, method: str, state: Mapping[str, Any]) -> None:
    atomic_write_text(state_path(out_dir, method), json.dumps(state, indent=1, sort_keys=True)
                      + "\n")


def _new_state(protocol: HalvingProtocol, method: str, trials: Sequence[Trial]
               ) -> dict[str, Any]:
    rungs = protocol.methods[method].rung_env_steps
    return {
        "schema_version": STATE_SCHEMA_VERSION, "method": method, "task": protocol.task,
        "protocol": protocol.record(), "trials": [dataclasses.asdict(t) for t in trials],
        "rungs": [{"env_steps": steps, "members": [t.number for t in trials] if not i
                   else None, "scores": {}, "promoted": None} for i, steps in enumerate(rungs)],
        "selection": {"seed": protocol.selection_seed, "members": None, "scores": {}},
        "decision": None,
    }


def _open_state(protocol: HalvingProtocol, method: str, out_dir: Path) -> dict[str, Any]:
    """The stored state, checked against the protocol and the sampled trials, or a new one."""
    trials = sample_trials(protocol, method)
    state = read_state(out_dir, method)
    path = state_path(out_dir, method)
    if state is None:
        state = _new_state(protocol, method, trials)
        _write_state(out_dir, method, state)
        return state
    check_protocol(state, protocol, path)
    if state["trials"] != [dataclasses.asdict(t) for t in trials]:
        raise HalvingStateError(f"{path}: its trials are not the configurations the protocol "
                                "draws now (the search space changed?); use another --out")
    return state


@contextlib.contextmanager
def search_lock(directory: Path) -> Iterator[None]:
    """Held by the one process working (or copying) a method's search folder: the file
    ``.<folder>.lock`` beside it, which stays put while a snapshot swaps the folder
    (git-ignored: a snapshot copied out of the committed record locks it too)."""
    directory.parent.mkdir(parents=True, exist_ok=True)
    with (directory.parent / f".{directory.name}.lock").open("w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise HalvingStateError(f"{directory}: another process is running this "
                                    "search") from None
        yield


# ----- the search ----------------------------------------------------------------------------
def _score(protocol: HalvingProtocol, method: str, trial: Trial, out_dir: Path, seed: int,
           env_steps: int, trainer: Trainer, skip: set[str]) -> dict[str, Any]:
    """Train a trial's runs (one per level, in order) to ``env_steps`` and score it; runs
    in ``skip`` diverged earlier and score 0."""
    by_run: dict[str, float] = {}
    diverged: list[str] = []
    for level in levels_of(protocol, method):
        name = run_directory_name(level, seed)
        if name in skip:
            by_run[name], diverged = 0.0, [*diverged, name]
            continue
        spec = run_spec(protocol, method, trial.overrides, seed, level)
        try:
            curve = trainer(spec, trial_dir(out_dir, method, trial.number) / name, env_steps)
        except NonFiniteLossError:
            by_run[name], diverged = 0.0, [*diverged, name]
            continue
        by_run[name] = curve_auc(curve, env_steps)
    return {"value": float(np.mean(list(by_run.values()))), "by_run": by_run,
            "diverged": diverged}


def _to_train(protocol: HalvingProtocol, method: str, number: int, out_dir: Path, seed: int,
              env_steps: int, skip: set[str]) -> tuple[int, int]:
    """Env steps and runs a trial's scoring would train with the default trainer: none for
    a run done, diverged or already at a rung short of the budget; from its last
    evaluation for a run with a checkpoint; from env step 0 otherwise."""
    from benchmark.run.directory import read_curve, read_status

    budget = protocol.methods[method].budget_env_steps
    steps = runs = 0
    for level in levels_of(protocol, method):
        name = run_directory_name(level, seed)
        directory = trial_dir(out_dir, method, number) / name
        records = read_curve(directory)
        at = records[-1].env_steps if records else 0
        if name in skip or read_status(directory)["state"] == "done" or (
                records and at >= env_steps and env_steps < budget):
            continue
        more = env_steps - (at if (directory / "checkpoint.pt").exists() else 0)
        if more > 0 or budget == 0:
            steps, runs = steps + more, runs + 1
    return steps, runs


def _diverged(state: Mapping[str, Any], number: int) -> set[str]:
    return {name for rung in state["rungs"] for name in
            rung["scores"].get(str(number), {}).get("diverged", [])}


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def run_search(protocol: HalvingProtocol, method: str, out_dir: Path | str = DEFAULT_OUT, *,
               tuned_root: Path | str | None = DEFAULT_TUNED_OUT,
               trainer: Trainer | None = None, log: Callable[[str], Any] = print,
               command: Sequence[str] | None = None,
               fits: Callable[[int, int], bool] | None = None) -> dict[str, Any]:
    """Run (or continue) the method's search (module docstring) and write its tuned file
    (to ``tuned_root``, by default the uncommitted ``runs/tuned``; the committed files the
    specs read are the project's ``ablations/tuned``; None writes none); returns the
    state. The default trainer is :func:`train_carried`: a run
    carried to this machine without its checkpoint is trained again and must reproduce its
    recorded curve. ``fits(env_steps, runs)`` (:func:`benchmark.tune.halving_carry.fits_in_hours`)
    is asked before each trial's scoring; where it says no, the search stops there, its
    state written and undecided (rerun to go on)."""
    if method not in protocol.methods:
        raise HalvingStateError(f"{protocol.path}: no method {method!r} (it has "
                                f"{list(protocol.methods)})")
    out_dir = Path(out_dir)
    if trainer is None:
        def trainer(spec: RunSpec, directory: Path, steps: int) -> Curve:
            return train_carried(spec, directory, steps, command, log)

    def stop_here(where: str, number: int, seed: int, env_steps: int) -> bool:
        if fits is None or fits(*_to_train(protocol, method, number, out_dir, seed, env_steps,
                                           _diverged(state, number))):
            return False
        log(f"{method}: stopped before {where}, trial {number}: its price does not fit in the "
            "time left; rerun the same command to go on")
        return True

    with search_lock(method_dir(out_dir, method)):
        method_dir(out_dir, method).mkdir(parents=True, exist_ok=True)
        state = _open_state(protocol, method, out_dir)
        trials = {t["number"]: Trial(**t) for t in state["trials"]}
        rungs = state["rungs"]
        for index, rung in enumerate(rungs):
            members = rung["members"]
            for position, number in enumerate(members, 1):
                if str(number) in rung["scores"]:
                    continue
                if stop_here(f"rung {index + 1}", number, protocol.search_seed,
                             rung["env_steps"]):
                    return state
                score = _score(protocol, method, trials[number], out_dir, protocol.search_seed,
                               rung["env_steps"], trainer, _diverged(state, number))
                score["at"] = _now()
                rung["scores"][str(number)] = score
                _write_state(out_dir, method, state)
                shown = ", ".join(f"{k} {v:.3f}" for k, v in score["by_run"].items())
                log(f"{method}: rung {index + 1}/{len(rungs)} ({rung['env_steps']} env steps):"
                    f" trial {number} ({position} of {len(members)}): {score['value']:.3f} "
                    f"({shown})")
            if index + 1 < len(rungs) and rungs[index + 1]["members"] is None:
                values = {int(k): v["value"] for k, v in rung["scores"].items()}
                rung["promoted"] = promote(values, protocol.reduction_factor)
                rungs[index + 1]["members"] = rung["promoted"]
                _write_state(out_dir, method, state)
                log(f"{method}: rung {index + 1}: trials {rung['promoted']} continue")
        selection = state["selection"]
        last = {int(k): v["value"] for k, v in rungs[-1]["scores"].items()}
        if selection["members"] is None:
            selection["members"] = [0, best_finisher(last)]
            _write_state(out_dir, method, state)
        budget = protocol.methods[method].budget_env_steps
        for number in selection["members"]:
            if str(number) in selection["scores"]:
                continue
            if stop_here("the selection", number, selection["seed"], budget):
                return state
            second = _score(protocol, method, trials[number], out_dir, selection["seed"],
                            budget, trainer, _diverged(state, number))
            first = rungs[-1]["scores"][str(number)]
            runs = {**first["by_run"], **second["by_run"]}
            selection["scores"][str(number)] = {
                "value": float(np.mean(list(runs.values()))), "by_run": runs,
                "fresh_value": second["value"],
                "diverged": [*first["diverged"], *second["diverged"]], "at": _now()}
            _write_state(out_dir, method, state)
            log(f"{method}: selection: trial {number}: "
                f"{selection['scores'][str(number)]['value']:.3f} over "
                f"{len(runs)} full-budget runs")
        if state["decision"] is None:
            state["decision"] = decide(selection, protocol.margin)
            _write_state(out_dir, method, state)
        log(f"{method}: {describe_decision(state['decision'])}")
        if tuned_root is not None:
            for path in write_tuned_files(protocol, method, state, tuned_root, command):
                log(f"{method}: wrote {path}")
        return state


def decide(selection: Mapping[str, Any], margin: float) -> dict[str, Any]:
    """The decision of a finished selection: the challenger adopted if it beats the
    reference by more than ``margin`` over both seeds (:func:`benchmark.tune.halving.adopt`)
    and also beats it on the fresh seed alone. Half the two-seed score is the runs the
    challenger was selected on (their early curve won its rungs), which favours it; a win
    that the unseen seed does not share is that selection's, not the parameters'."""
    reference, challenger = selection["members"]
    scores = selection["scores"]
    reference_value = scores[str(reference)]["value"]
    challenger_value = scores[str(challenger)]["value"]
    fresh_difference = (scores[str(challenger)]["fresh_value"]
                        - scores[str(reference)]["fresh_value"])
    adopted = adopt(reference_value, challenger_value, margin) and fresh_difference > 0
    return {"decision": CHALLENGER_ADOPTED if adopted else REFERENCE_KEPT,
            "adopted_trial": challenger if adopted else reference,
            "reference_trial": reference, "challenger_trial": challenger,
            "reference_value": reference_value, "challenger_value": challenger_value,
            "difference": challenger_value - reference_value, "margin": margin,
            "fresh_seed_difference": fresh_difference}


def describe_decision(decision: Mapping[str, Any]) -> str:
    """One line: the decision and both scores."""
    return (f"{decision['decision']}: challenger (trial {decision['challenger_trial']}) "
            f"{decision['challenger_value']:.3f} v reference {decision['reference_value']:.3f}"
            f" (difference {decision['difference']:+.3f}, margin {decision['margin']:g}; "
            f"on the fresh seed alone {decision['fresh_seed_difference']:+.3f})")


def write_tuned_files(protocol: HalvingProtocol, method: str, state: Mapping[str, Any],
                      tuned_root: Path | str, command: Sequence[str] | None = None
                      ) -> list[Path]:
    """``<tuned_root>/<task>/<method>.toml`` of a decided search (``[params]``: the adopted
    trial's config overrides, the reference's when it is kept; ``[tuning]``: the decision,
    both scores, the protocol), and a copy per ``transfer_to`` task."""
    from benchmark.common import provenance
    from benchmark.tune.output import toml_dumps
    from benchmark.tune.report import write_transfer

    decision = state["decision"]
    trials = {t["number"]: t for t in state["trials"]}
    adopted = trials[decision["adopted_trial"]]
    rungs = protocol.methods[method]
    levels = [level for level in levels_of(protocol, method) if level is not None]
    tuning = {
        "method": method, "task": protocol.task, "demo_levels": levels,
        "decision": decision["decision"], "margin": decision["margin"],
        "reference_value": decision["reference_value"], "reference_state": "complete",
        "best_value": decision["challenger_value"], "best_trial": decision["challenger_trial"],
        "adopted_trial": decision["adopted_trial"],
        "fresh_seed_difference": decision["fresh_seed_difference"],
        "objective": (f"auc over the full budget ([0, {rungs.budget_env_steps}] env steps; "
                      "offline: the one evaluation's success), averaged over the levels and "
                      f"tuning seeds {protocol.search_seed} and {protocol.selection_seed}"),
        "budget_env_steps": rungs.budget_env_steps,
        "rung_env_steps": list(rungs.rung_env_steps),
        "trials_per_rung": [len(rung["members"]) for rung in state["rungs"]],
        "seeds": [protocol.search_seed, protocol.selection_seed],
        "eval_every_env_steps": rungs.eval_every_env_steps,
        "eval_episodes": rungs.eval_episodes, "demo_episodes": protocol.demo_episodes,
        "demo_seed": protocol.demo_seed, "optuna_params": adopted["params"],
        "challenger_params": trials[decision["challenger_trial"]]["overrides"],
        "base_overrides": dict(rungs.base_overrides), "protocol": protocol.record(),
        "provenance": provenance.collect(command),
    }
    path = tuned_params_path(protocol.task, method, None, tuned_root)
    header = (f"# Tuned hyper-parameters of {method} on {protocol.task}, written by `railbench "
              f"tune halving` ({protocol.path}): {describe_decision(decision)}.\n"
              "# [params]: the config overrides studies pass (the reference's when it is "
              "kept); [tuning]: how they were chosen.\n")
    atomic_write_text(path, header + toml_dumps({"schema_version": TUNED_SCHEMA_VERSION,
                                                 "params": adopted["overrides"],
                                                 "tuning": tuning}))
    written = [path]
    for task in rungs.transfer_to:
        written.append(write_transfer(path, method, task, Path(tuned_root)))
    return written
