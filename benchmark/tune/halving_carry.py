"""Carrying a successive-halving search across machines and sessions without its
checkpoints.

A search takes longer than one sitting on most machines (``ddpg-her-bc``'s is about 4 core
hours, ``gail``'s 9), and its checkpoints (replay buffers, tens of MB a run) are too big
to commit. What travels is small: the state file and each run's records
(:func:`snapshot_search`, ``railbench tune halving-snapshot``; a few hundred kB a method).
A carried run that stopped at a rung then has its records and no checkpoint. Promoted, it
is trained again from env step 0. Training is deterministic on one machine, so the retrained
run must reproduce the curve the earlier rungs were scored on.
:func:`benchmark.tune.halving_search.train_carried`, the search's default trainer, checks
this at every recorded evaluation. Until the check passes, the recorded curve is kept
beside the run as ``curve.carried.jsonl`` (it survives a kill and a second carry). A run
that does not reproduce its curve stops the search (:class:`CarriedRunMismatchError`): the
rungs already scored would belong to another run. The retraining is the price of carrying a
search: the env steps of the rungs a run had reached, once more.

A search also stops cleanly before it runs out of time (:func:`fits_until`,
``--max-hours``): a trial's runs start only if their price at measured speeds fits in what
is left, so a sitting ends on scored trials, ready to carry.
"""

from __future__ import annotations

import secrets
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from benchmark.tune.halving_search import (
    CARRIED_CURVE_FILE,
    STATE_FILE,
    HalvingStateError,
    method_dir,
    read_state,
    search_lock,
)

CARRIED_RUN_FILES = ("run.json", "curve.jsonl", "status.json", CARRIED_CURVE_FILE)
"""What a snapshot keeps of each run: its records; no checkpoint, policy or progress file."""

# ----- stopping in time ----------------------------------------------------------------------
Fits = Callable[[int, int], bool]
"""Whether a trial's scoring may start that trains this many env steps over this many
runs (the runs count for an offline method, whose price is per run)."""


def fits_until(deadline: float, task: str, method: str, speeds: Any, speeds_label: str,
               clock: Callable[[], float] = time.monotonic) -> Fits:
    """A :data:`Fits` that lets a scoring start only if its price at ``speeds`` (a
    :class:`benchmark.study.pricing.MeasuredSpeeds`) fits before ``deadline`` (on
    ``clock``; one deadline for all the methods a command searches). A scoring the speeds
    cannot price is let start: there is nothing to go by."""
    from benchmark.study.pricing import price_run

    def fits(env_steps: int, runs: int) -> bool:
        if env_steps == 0 and runs == 0:
            return True
        priced = price_run(speeds, speeds, speeds_label, task, method, env_steps, 0)
        if priced is None:
            return True
        seconds = priced[0] if env_steps else priced[0] * runs
        return seconds <= deadline - clock()

    return fits


# ----- the snapshot --------------------------------------------------------------------------
def progress(state: Mapping[str, Any]) -> int:
    """How far a search's state is: the scores it holds, and its decision."""
    return (sum(len(rung["scores"]) for rung in state["rungs"])
            + len(state["selection"]["scores"]) + (state["decision"] is not None))


def snapshot_search(runs_dir: Path | str, method: str, to_dir: Path | str) -> Path | None:
    """Copy a method's search from ``runs_dir`` to ``to_dir`` (both ``--out`` folders of
    ``railbench tune halving``): its state file and other top-level files, and each run's
    :data:`CARRIED_RUN_FILES`. Used both ways: to a folder to commit, and from it onto a
    new machine. The copy is staged beside the destination and swapped in, both searches
    locked meanwhile. A destination that holds the very same state is left as it is (None:
    the live search the copy came from keeps its checkpoints and policies). Refused: a
    destination under another protocol file, or with another state as far along or further
    (two searches that went apart: neither is the other's past)."""
    source, destination = method_dir(runs_dir, method), method_dir(to_dir, method)
    if source.resolve() == destination.resolve():
        raise HalvingStateError(f"{source}: the snapshot's source and destination are one "
                                "folder")
    if not (source / STATE_FILE).is_file():
        raise HalvingStateError(f"{source}: no search of {method} to copy (no {STATE_FILE})")
    with search_lock(source), search_lock(destination):  # neither may be running
        state = read_state(runs_dir, method)
        held = read_state(to_dir, method)
        if state is None:  # removed while the copy waited for the lock
            raise HalvingStateError(f"{source}: its {STATE_FILE} went before the copy")
        if held is not None:
            if held == state:
                return None
            if held["protocol"]["sha256_12"] != state["protocol"]["sha256_12"]:
                raise HalvingStateError(
                    f"{destination} holds a search under another protocol file (sha256 "
                    f"{held['protocol']['sha256_12']}, not {state['protocol']['sha256_12']}"
                    "): copy to another folder")
            if progress(held) >= progress(state):  # further along, or as far but not it
                raise HalvingStateError(
                    f"{destination} holds a state as far along or further ({progress(held)} "
                    f"scores) than {source} ({progress(state)}) and not the same: copying "
                    "would lose its progress")
        _copy_swapped(source, destination)
    return destination


def _copy_swapped(source: Path, destination: Path) -> None:
    """The copy staged in ``.<name>.<random>`` beside ``destination`` (whose folder the
    destination's lock made), then renamed into place (the old one moved aside first, and
    back if the rename fails)."""
    staging = destination.parent / f".{destination.name}.{secrets.token_hex(4)}"
    try:
        staging.mkdir()
        for path in sorted(source.iterdir()):
            if path.is_file() and not path.name.startswith("."):
                shutil.copy2(path, staging / path.name)
        for trial in sorted(source.glob("trial-*")):
            for run in sorted(p for p in trial.iterdir() if p.is_dir()):
                kept = staging / trial.name / run.name
                kept.mkdir(parents=True)
                for name in CARRIED_RUN_FILES:
                    if (run / name).is_file():
                        shutil.copy2(run / name, kept / name)
        aside = None
        if destination.exists():
            aside = destination.parent / f".{destination.name}.old.{secrets.token_hex(4)}"
            destination.rename(aside)
        try:
            staging.rename(destination)
        except OSError:
            if aside is not None:
                aside.rename(destination)
            raise
        if aside is not None:
            shutil.rmtree(aside)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
