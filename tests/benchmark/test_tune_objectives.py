"""The tuner on hand-made curves that tell its objectives apart: a stub method, registered
for these tests only, plays a scripted curve per seed through the real run directories
(``train_run``), and a trial of two runs (two seeds) is scored and reported to the pruner by
the study's own objective (``benchmark.tune.search.make_objective``). Every expected number
is written by hand, its arithmetic beside it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from benchmark.core.evaluation import EvaluationRecord
from benchmark.methods import registry
from benchmark.tune.search import TuneConfig, make_objective

optuna = pytest.importorskip("optuna", reason="needs the 'tune' extra (optuna)")

CURVES: dict[str, dict[int, list[tuple[int, float]]]] = {
    # Budget 250, an evaluation every 100 env steps: at 0, 100, 200 and the budget's at 250.
    "on time": {10_000: [(0, 0.0), (100, 0.6), (200, 0.8), (250, 0.4)],
                10_001: [(0, 0.2), (100, 0.2), (200, 0.4), (250, 1.0)]},
    # Cycles of 120 env steps: each evaluation a little after the one due (at 100, 200), the
    # budget's (250) at the end of the cycle past it, 360.
    "late": {10_000: [(0, 0.0), (120, 0.5), (240, 0.5), (360, 1.0)],
             10_001: [(0, 0.0), (120, 0.0), (240, 0.5), (360, 0.5)]},
}
"""``curve name -> seed -> [(env steps, success rate)]`` of the stub's evaluations."""


@dataclasses.dataclass(frozen=True)
class ScriptedConfig:
    """The stub's one knob."""

    curve: str = "on time"
    """Which of :data:`CURVES` to play."""


class ScriptedCurve:
    """Trains nothing: hands the recorder its scripted evaluations, stopping when told."""

    config_type = ScriptedConfig
    uses_demos = False
    supports_checkpointing = False

    def train(self, env_factory, demos, budget_env_steps, seed, config=None, *,
              evaluation=None, recorder=None) -> list[EvaluationRecord]:
        records = []
        for env_steps, success in CURVES[(config or ScriptedConfig()).curve][seed]:
            records.append(EvaluationRecord(env_steps=env_steps, success_rate=success,
                                            mean_return=-50.0 * (1 - success),
                                            mean_final_distance=0.1, wall_s=0.0, episodes=10))
            if recorder is not None and recorder(records[-1]):
                break
        return records


class _Bar:
    def set_postfix_str(self, text: str) -> None:
        pass


@pytest.fixture
def scripted(monkeypatch: pytest.MonkeyPatch) -> str:
    """The stub, registered in a copy of the registry that the test's end throws away."""
    registry.method_names()  # the built-ins first, so the copy holds them
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    registry.register_method("scripted-curve")(ScriptedCurve)
    return "scripted-curve"


def _trial(tmp_path: Path, method: str, curve: str, **config):
    """One trial of two runs (seeds 10000 then 10001) under the study's objective, never
    pruned; the finished trial (value, intermediate values, value by run)."""
    tune_config = TuneConfig(method=method, task="Reach", budget_env_steps=250,
                             eval_every_env_steps=100, seeds=(10_000, 10_001),
                             out_dir=tmp_path, **config)
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.NopPruner())
    objective = make_objective(tune_config, lambda trial: {"curve": curve}, _Bar(), None)
    trial = study.ask()
    study.tell(trial, objective(trial))
    return study.trials[0]


@pytest.mark.parametrize(("objective", "last", "by_run", "value"), [
    # auc, the trapezoid rule over [0, 250] / 250:
    #   seed 10000: (0+.6)/2*100 + (.6+.8)/2*100 + (.8+.4)/2*50 = 30 + 70 + 30 = 130 -> .52
    #   seed 10001: (.2+.2)/2*100 + (.2+.4)/2*100 + (.4+1)/2*50 = 20 + 30 + 35 = 85 -> .34
    #   trial: (.52 + .34) / 2 = .43 (left steps would give (100 + 60) / 250 / 2 = .32)
    pytest.param("auc", 3, {"seed10000": 0.52, "seed10001": 0.34}, 0.43, id="auc"),
    # final success (the last evaluation): .4 and 1.0 -> .7 (auc ranks the seeds the other way)
    pytest.param("last_evaluations", 1, {"seed10000": 0.4, "seed10001": 1.0}, 0.7,
                 id="final-success"),
    # mean of the last 3: (.6+.8+.4)/3 = .6 and (.2+.4+1)/3 = 1.6/3 -> (.6 + 1.6/3)/2 = 1.7/3
    pytest.param("last_evaluations", 3, {"seed10000": 0.6, "seed10001": 1.6 / 3}, 1.7 / 3,
                 id="last-3"),
])
def test_a_trials_value_is_its_objective_by_hand(tmp_path: Path, scripted: str, objective: str,
                                                 last: int, by_run: dict, value: float) -> None:
    trial = _trial(tmp_path, scripted, "on time", objective=objective,
                   objective_last_evaluations=last)
    assert trial.user_attrs["value_by_run"] == pytest.approx(by_run, abs=1e-12)
    assert trial.value == pytest.approx(value, abs=1e-12)


def test_both_runs_report_at_their_pruner_steps_by_hand(tmp_path: Path, scripted: str) -> None:
    """4 evaluations a run (0, 100, 200, 250): the first run's at steps 0-3, the second's at
    4-7. Under ``auc`` each report is the trial's objective so far: (finished runs' aucs + the
    current run's area so far / 250) / 2 runs."""
    trial = _trial(tmp_path, scripted, "on time", objective="auc")
    assert trial.intermediate_values == pytest.approx({
        0: 0.0,             # area 0
        1: 30 / 250 / 2,    # (0+.6)/2*100 = 30 -> .06
        2: 100 / 250 / 2,   # 30 + (.6+.8)/2*100 = 100 -> .2
        3: 130 / 250 / 2,   # 100 + (.8+.4)/2*50 = 130 -> .26
        4: (0.52 + 0) / 2,  # the first run's .52, the second's area 0 -> .26
        5: (0.52 + 20 / 250) / 2,  # (.2+.2)/2*100 = 20 -> .30
        6: (0.52 + 50 / 250) / 2,  # 20 + (.2+.4)/2*100 = 50 -> .36
        7: (0.52 + 85 / 250) / 2,  # 50 + (.4+1)/2*50 = 85 -> .43, the trial's value
    }, abs=1e-12)
    assert trial.intermediate_values[7] == pytest.approx(trial.value, abs=1e-12)

    final = _trial(tmp_path / "final", scripted, "on time", objective="last_evaluations",
                   objective_last_evaluations=1)
    # Under last_evaluations each report is the evaluation's own success rate.
    assert final.intermediate_values == {0: 0.0, 1: 0.6, 2: 0.8, 3: 0.4,
                                         4: 0.2, 5: 0.2, 6: 0.4, 7: 1.0}


def test_evaluations_a_little_late_keep_their_pruner_steps(tmp_path: Path,
                                                           scripted: str) -> None:
    """Cycles of 120 env steps: the evaluations due at 100 and 200 come at 120 and 240 and
    keep steps 1 and 2; the budget's (250), at 360, takes the run's last step, 3 (7 for the
    second run). Each report is that evaluation's success rate."""
    trial = _trial(tmp_path, scripted, "late", objective="last_evaluations",
                   objective_last_evaluations=1)
    assert trial.intermediate_values == {0: 0.0, 1: 0.5, 2: 0.5, 3: 1.0,
                                         4: 0.0, 5: 0.0, 6: 0.5, 7: 0.5}
    assert trial.value == pytest.approx((1.0 + 0.5) / 2)  # the last evaluations: 1.0 and .5
