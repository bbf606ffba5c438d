"""Edges of :mod:`benchmark.tune.search` the main tests do not reach: demonstration levels
given as a list are kept as a tuple (the config is frozen and hashed into names), the auc of
a run evaluated one env step in, and reference parameters whose name is a sizes field
without its ``_width`` suffix or the width of a one-layer network."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from benchmark.methods import registry
from benchmark.tune.search import TuneConfig, reference_params, run_auc

optuna = pytest.importorskip("optuna", reason="needs the 'tune' extra (optuna)")


@dataclasses.dataclass(frozen=True)
class NarrowConfig:
    hidden_sizes: tuple[int, ...] = (64, 64)
    single_sizes: tuple[int, ...] = (48,)


class Narrow:
    """A method of fields only (never trained): what reference_params reads."""

    config_type = NarrowConfig
    uses_demos = False
    supports_checkpointing = False

    def train(self, *args: Any, **kwargs: Any) -> list[Any]:
        raise AssertionError("reference_params trains nothing")


@pytest.fixture
def narrow(monkeypatch: pytest.MonkeyPatch) -> str:
    registry.method_names()
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    registry.register_method("narrow")(Narrow())
    return "narrow"


def test_demo_levels_given_as_a_list_are_kept_as_a_tuple() -> None:
    config = TuneConfig(method="rail", task="Push", demo_levels=["poor", "expert"])
    assert config.demo_levels == ("poor", "expert")
    assert config.runs[0] == ("poor", 10_000)
    assert hash(config.demo_levels) == hash(("poor", "expert"))


def test_run_auc_one_env_step_in_is_that_steps_area_over_the_budget() -> None:
    # success 1 over [0, 1]: area 1, over the budget of 100
    assert run_auc([0, 1], [1.0, 1.0], 100, upto=1) == pytest.approx(0.01)
    assert run_auc([0, 1], [0.5, 0.5], 100, upto=1) == pytest.approx(0.005)


def test_a_sizes_field_searched_without_the_width_suffix_names_no_field(narrow: str) -> None:
    """Only ``<x>_width`` stands for ``<x>_sizes``: a parameter named ``hidden`` is no
    field, even though ``hidden_sizes`` is."""
    def space(trial: Any) -> dict[str, object]:
        width = trial.suggest_categorical("hidden", [32, 64])
        return {"hidden_sizes": [width, width]}

    with pytest.raises(ValueError) as error:
        reference_params(narrow, space)
    assert str(error.value) == ("method 'narrow': searched parameter 'hidden' names no field "
                                "of its config")


def test_the_width_of_a_one_layer_network_is_its_layers(narrow: str) -> None:
    def space(trial: Any) -> dict[str, object]:
        return {"single_sizes": [trial.suggest_categorical("single_width", [16, 48, 96])]}

    assert reference_params(narrow, space) == {"single_width": 48}
