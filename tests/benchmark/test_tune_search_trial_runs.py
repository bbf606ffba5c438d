"""A tuning trial's runs as :mod:`benchmark.tune.search` hands them to ``train_run``, on stub
methods that play scripted curves (no training): a study with demonstration levels trains
one run per level, each in its own ``<level>-seed<s>`` folder with that level in its spec;
the command a study was started with is what each run records; a trial shows no run's
progress bar (the study has its own); the warning that a trial's wall time could not be
recorded points at the search module, not at whoever called the objective."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from benchmark.methods import registry
from benchmark.run import train
from benchmark.tune import search
from benchmark.tune.search import TuneConfig, make_objective
from tests.benchmark.test_tune_search import Scripted, _Bar, _config

optuna = pytest.importorskip("optuna", reason="needs the 'tune' extra (optuna)")


class ScriptedWithDemos(Scripted):
    """The scripted stub as a method that needs demonstrations (it ignores them)."""

    uses_demos = True


@pytest.fixture
def stubs(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """``stub`` and ``stub-demos`` registered in a throwaway copy of the registry; the
    demonstrations a run loads are replaced by a record of which level it asked for (none
    are generated)."""
    registry.method_names()
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    registry.register_method("stub")(Scripted())
    registry.register_method("stub-demos")(ScriptedWithDemos())
    loaded: list[str] = []

    def load_demos(spec: Any, progress: bool = False) -> tuple[None, dict[str, Any]]:
        loaded.append(spec.demo_level)
        return None, {"level": spec.demo_level}

    monkeypatch.setattr(train, "load_demos", load_demos)
    return loaded


def _study() -> Any:
    return optuna.create_study(direction="maximize", pruner=optuna.pruners.NopPruner())


def _run_json(tmp_path: Path, study: str, run: str) -> dict[str, Any]:
    return json.loads((tmp_path / study / "trial-0000" / run / "run.json").read_text())


def test_each_demo_level_trains_its_own_run_named_after_it(tmp_path: Path,
                                                         stubs: list[str]) -> None:
    """Levels outer, seeds inner: expert then poor, one seed; each run's folder carries its
    level and its spec the level it trained with (what the trial's value is averaged
    over)."""
    config = TuneConfig(method="stub-demos", task="Push", demo_levels=["expert", "poor"],
                        seeds=(10_000,), budget_env_steps=250, eval_every_env_steps=100,
                        out_dir=tmp_path)
    study = _study()
    trial = study.ask()
    value = make_objective(config, lambda t: {"curve": "split"}, _Bar(), None)(trial)
    # both runs play seed 10000's curve, last 3: (0 + .2 + 1) / 3 = .4
    assert value == pytest.approx(0.4)
    assert stubs == ["expert", "poor"]
    directory = tmp_path / "stub-demos-Push" / "trial-0000"
    assert sorted(p.name for p in directory.iterdir()) == ["expert-seed10000",
                                                          "poor-seed10000"]
    for level in ("expert", "poor"):
        record = _run_json(tmp_path, "stub-demos-Push", f"{level}-seed10000")
        assert record["spec"]["demo_level"] == level
        assert record["demonstrations"] == {"level": level}
    frozen = study._storage.get_trial(trial._trial_id)
    assert frozen.user_attrs["value_by_run"] == pytest.approx(
        {"expert-seed10000": 0.4, "poor-seed10000": 0.4})


def test_each_run_records_the_command_the_study_was_started_with(
        tmp_path: Path, stubs: list[str]) -> None:
    config = _config(tmp_path)
    command = ["railbench", "tune", "--method", "stub", "--trials", "3"]
    make_objective(config, lambda t: {"curve": "split"}, _Bar(), command)(_study().ask())
    for run in ("seed10000", "seed10001"):
        record = _run_json(tmp_path, "stub-Reach", run)
        assert record["provenance"]["command"] == "railbench tune --method stub --trials 3"
        assert [s["provenance"]["command"] for s in record["segments"]] == [
            "railbench tune --method stub --trials 3"]


def test_a_trial_shows_no_runs_progress_bar(tmp_path: Path, stubs: list[str],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """The study's own bar (``bar``) says how a trial goes; a run's tqdm bar would write
    over it on stderr."""
    config = _config(tmp_path)
    study = _study()
    trial = study.ask()
    capsys.readouterr()
    bar = _Bar()
    make_objective(config, lambda t: {"curve": "split"}, bar, None)(trial)
    assert capsys.readouterr() == ("", "")
    assert bar.texts[-1] == "trial 0 seed10001: 250 steps, success 0.20"


def test_the_unrecorded_wall_warning_points_at_the_search_module(
        tmp_path: Path, stubs: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    real = search._TrialReporter.record_wall

    def record_wall(self: Any) -> None:
        calls.append(1)
        if len(calls) == 10:  # the one after the runs: 1 at the start, 8 evaluations
            raise OSError("disk full")
        real(self)

    monkeypatch.setattr(search._TrialReporter, "record_wall", record_wall)
    objective = make_objective(_config(tmp_path), lambda t: {"curve": "split"}, _Bar(), None)
    with pytest.warns(UserWarning) as caught:
        objective(_study().ask())
    (warning,) = caught
    assert str(warning.message) == ("trial 0: its attempt's wall time was not recorded at "
                                    "the end (OSError: disk full)")
    assert Path(warning.filename) == Path(search.__file__)
