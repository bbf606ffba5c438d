"""A halving search carried without its checkpoints, with real training (Reach, ddpg-her,
a 400-step budget): stopped after its first rung, snapshotted, put back on a fresh folder
and continued. The promoted runs are trained again from env step 0 by ``train_run`` and
reproduce their recorded curves (the premise of benchmark/tune/halving_carry.py: training
is deterministic on one machine); the search ends with the curves and state of the same
search run unbroken. test_tune_halving_carry.py checks the logic with a stand-in."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from benchmark.run.directory import read_curve
from benchmark.tune import halving, halving_carry, halving_search
from tests.benchmark.test_tune_halving import _protocol, _strip

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

METHOD = "ddpg-her"


def _timeless(state: dict) -> dict:
    for part in [*state["rungs"], state["selection"]]:
        for score in part["scores"].values():
            score.pop("at")
    return state


def test_a_real_search_carried_without_checkpoints_ends_as_the_unbroken_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "disable")
    monkeypatch.setenv("RAILBENCH_ALLOW_DIRTY", "1")
    protocol = halving.load_halving_protocol(
        _protocol(tmp_path, task="Reach", method=METHOD, levels=(), sampled=2))

    def search(out: Path, fits=None, lines=None) -> dict:
        return halving_search.run_search(protocol, METHOD, out, tuned_root=None,
                                         log=(lines.append if lines is not None
                                              else lambda line: None), fits=fits)

    whole = search(tmp_path / "unbroken")
    assert whole["decision"] is not None
    asked: list[int] = []
    first = search(tmp_path / "first", fits=lambda steps, runs: asked.append(steps)
                   or len(asked) <= 3)  # rung 1's three trials
    assert first["decision"] is None and len(first["rungs"][0]["scores"]) == 3
    committed = tmp_path / "committed"
    halving_carry.snapshot_search(tmp_path / "first", METHOD, committed)
    halving_carry.snapshot_search(committed, METHOD, tmp_path / "second")
    lines: list[str] = []
    resumed = search(tmp_path / "second", lines=lines)
    promoted = first["rungs"][0]["promoted"]
    reproduced = [line for line in lines if "recorded evaluations reproduced" in line]
    assert len(reproduced) == len(promoted)  # each promoted run, trained again from 0
    assert _timeless(resumed) == _timeless(whole)
    for run in sorted((tmp_path / "unbroken" / METHOD).glob("trial-*/*")):
        again = tmp_path / "second" / METHOD / run.relative_to(tmp_path / "unbroken" / METHOD)
        assert _strip(read_curve(again)) == _strip(read_curve(run)), run.name
