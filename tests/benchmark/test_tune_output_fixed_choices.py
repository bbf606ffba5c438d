"""What :mod:`benchmark.tune.output` fixes whatever the environment: the importances are
PED-ANOVA's (the plot's axis says so), the bars are blue under any matplotlib colour cycle
(a user's matplotlibrc), and the TOML writer strips only blank lines before the first key
(a key may start with any letter)."""

from __future__ import annotations

import importlib
from typing import Any

import pytest

from benchmark.tune.output import importance_png, parameter_importances, toml_dumps

optuna = pytest.importorskip("optuna", reason="needs the 'tune' extra (optuna)")


def _study() -> Any:
    study = optuna.create_study(direction="maximize")
    distributions = {"x": optuna.distributions.FloatDistribution(0.0, 1.0),
                     "y": optuna.distributions.FloatDistribution(0.0, 1.0)}
    for x, y in ((0.0, 1.0), (1.0, 0.0)):
        study.add_trial(optuna.trial.create_trial(params={"x": x, "y": y},
                                                  distributions=distributions, value=x))
    return study


def test_the_importances_are_ped_anovas(monkeypatch: pytest.MonkeyPatch) -> None:
    """The evaluator is named, not left to optuna's default of the day."""
    evaluators: list[Any] = []

    def evaluate(study: Any, evaluator: Any = None) -> dict[str, float]:
        evaluators.append(evaluator)
        return {"x": 0.5, "y": 0.5}

    # the module itself: optuna.importance is a lazy proxy until first imported
    monkeypatch.setattr(importlib.import_module("optuna.importance"), "get_param_importances",
                        evaluate)
    assert parameter_importances(_study()) == ({"x": 0.5, "y": 0.5}, None)
    (evaluator,) = evaluators
    assert type(evaluator) is optuna.importance.PedAnovaImportanceEvaluator
    default = optuna.importance.PedAnovaImportanceEvaluator()
    assert (evaluator._target_quantile, evaluator._region_quantile,
            evaluator._evaluate_on_local) == (default._target_quantile,
                                              default._region_quantile,
                                              default._evaluate_on_local)


def test_the_bars_are_blue_under_any_colour_cycle(monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib
    from cycler import cycler
    from matplotlib.figure import Figure

    figures: list[Any] = []
    real = Figure.savefig

    def keep(self, *args, **kwargs):
        figures.append(self)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", keep)
    with matplotlib.rc_context({"axes.prop_cycle": cycler(color=["#ff0000"])}):
        importance_png({"x": 0.75, "y": 0.25}, None, "t")
    blue = matplotlib.colors.to_rgba("tab:blue")
    assert [bar.get_facecolor() for bar in figures[0].axes[0].patches] == [blue, blue]


def test_the_first_key_keeps_its_letters() -> None:
    assert toml_dumps({"X": 1, "y": 2}) == "X = 1\ny = 2\n"
    assert toml_dumps({"XX": {"a": 1}}) == "[XX]\na = 1\n"
