"""The edges of the carry and stopping code in benchmark/tune/halving_search.py (the search
side of benchmark/tune/halving_carry.py): what a trial's scoring would train, the carried
curve's check with no curve yet or several fields differing, and the lines a search stopped
by ``fits`` writes (before a rung, before the selection). Found by its mutation run."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest

from benchmark.run.train import NonFiniteLossError
from benchmark.tune import halving_search
from tests.benchmark.test_tune_halving_carry import CARRIED, _carrying, _write_curve
from tests.benchmark.test_tune_halving_resume import StandInTraining, _protocol

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

METHOD = "ddpg-her-bc"


def test_what_a_trial_would_train_run_by_run(tmp_path: Path) -> None:
    """Budget 400: a run at its rung is skipped and the next one still counted; a run at
    the budget without a checkpoint (carried) trains it all again; one env step to go
    counts."""
    protocol = _protocol(tmp_path)
    trial = halving_search.trial_dir(tmp_path, METHOD, 1)
    expert, poor = trial / "expert-seed10000", trial / "poor-seed10000"

    def to_train(env_steps: int) -> tuple[int, int]:
        return halving_search._to_train(protocol, METHOD, 1, tmp_path, 10000, env_steps,
                                        set())

    _write_curve(expert, [(0, 0.1), (100, 0.2), (200, 0.3)])  # at rung 2
    assert to_train(200) == (200, 1)  # expert skipped, poor from 0
    (expert / "checkpoint.pt").write_bytes(b"state")
    assert to_train(300) == (100 + 300, 2)  # from its last record (200), not its second
    _write_curve(poor, [(0, 0.1), (100, 0.2), (200, 0.3), (300, 0.4), (400, 0.5)])
    assert to_train(400) == (200 + 400, 2)  # poor at the budget, carried: all again
    (poor / "checkpoint.pt").write_bytes(b"state")
    _write_curve(poor, [(0, 0.1), (399, 0.2)])
    assert to_train(400) == (200 + 1, 2)
    fresh = halving_search.trial_dir(tmp_path, METHOD, 2) / "expert-seed10000"
    fresh.mkdir(parents=True)
    (fresh / "checkpoint.pt").write_bytes(b"state")  # checkpointed at 0, before a record
    assert halving_search._to_train(protocol, METHOD, 2, tmp_path, 10000, 100,
                                    set()) == (100 + 100, 2)


def test_a_carried_curve_with_no_retrained_record_yet_is_kept_unchecked(
        tmp_path: Path) -> None:
    run = _carrying(tmp_path)
    (run / "curve.jsonl").unlink()
    assert halving_search.check_carried_curve(run) == 0
    assert (run / halving_search.CARRIED_CURVE_FILE).exists()


def test_a_difference_in_several_fields_names_each(tmp_path: Path) -> None:
    from tests.benchmark.test_tune_halving_carry import _retrained

    run = _carrying(tmp_path)
    with pytest.raises(halving_search.CarriedRunMismatchError) as error:
        _retrained(run, CARRIED, mean_return=-3.0, success_rate=0.9)
    assert ("at env step 100: mean_return 0.0 recorded, -3.0 now, success_rate 0.2 "
            "recorded, 0.9 now. ") in str(error.value)


def _stopped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, scorings: int
             ) -> tuple[list[tuple[int, int]], list[str]]:
    protocol = _protocol(tmp_path)
    monkeypatch.setattr("benchmark.run.train.train_run", StandInTraining(tmp_path / "out"))
    asked: list[tuple[int, int]] = []
    lines: list[str] = []

    def fits(env_steps: int, runs: int) -> bool:
        asked.append((env_steps, runs))
        return len(asked) <= scorings

    halving_search.run_search(protocol, METHOD, tmp_path / "out", tuned_root=None,
                              log=lines.append, fits=fits)
    return asked, lines


def test_a_search_stopped_before_a_rung_says_where(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _, lines = _stopped(tmp_path, monkeypatch, 6)
    assert lines[-1] == ("ddpg-her-bc: stopped before rung 2, trial 0: its price does not fit "
                         "in the time left; rerun the same command to go on")


def test_a_search_stopped_before_the_selection_says_so_and_prices_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Six, three and two trials scored at the rungs; then the reference's runs on the
    second seed, from 0 to the budget (400 each), do not fit."""
    asked, lines = _stopped(tmp_path, monkeypatch, 11)
    assert asked[-1] == (800, 2)
    assert lines[-1] == ("ddpg-her-bc: stopped before the selection, trial 0: its price does "
                         "not fit in the time left; rerun the same command to go on")


def test_the_price_leaves_out_a_run_that_diverged(tmp_path: Path) -> None:
    """The reference's poor run diverged at rung 1: at rung 2 only its expert run is
    priced (200 env steps from 0: this trainer keeps no files)."""
    protocol = _protocol(tmp_path)

    def trainer(spec: Any, directory: Path, steps: int) -> list[tuple[int, float]]:
        if directory.parent.name == "trial-0000" and directory.name.startswith("poor"):
            raise NonFiniteLossError("critic_loss nan")
        return [(s, 0.5) for s in range(0, steps + 1, 100)]

    asked: list[tuple[int, int]] = []

    def fits(env_steps: int, runs: int) -> bool:
        asked.append((env_steps, runs))
        return len(asked) <= 6

    halving_search.run_search(protocol, METHOD, tmp_path / "out", tuned_root=None,
                              trainer=trainer, log=lambda line: None, fits=fits)
    assert asked[6] == (200, 1)


def test_an_offline_methods_runs_count_though_they_train_no_env_steps() -> None:
    from benchmark.tune import halving

    protocol = halving.load_halving_protocol("ablations/tuning.toml")
    assert protocol.methods["bc"].budget_env_steps == 0
    assert halving_search._to_train(protocol, "bc", 1, Path("/nonexistent"), 10000, 0,
                                    set()) == (0, 2)


def test_the_selection_is_priced_from_its_own_seeds_runs(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The reference's expert run on the selection's seed already checkpointed at 200 (a
    search stopped there earlier): only its other 200 env steps are priced."""
    run = tmp_path / "out" / METHOD / "trial-0000" / "expert-seed10001"
    _write_curve(run, [(0, 0.1), (100, 0.2), (200, 0.3)])
    (run / "checkpoint.pt").write_bytes(b"not read: the search stops before training it")
    asked, _ = _stopped(tmp_path, monkeypatch, 11)
    assert asked[-1] == (200 + 400, 2)
