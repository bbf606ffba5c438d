"""The method registry: built-ins, the decorator, lazy entry points, errors."""

from __future__ import annotations

import dataclasses
import importlib.metadata

import pytest

from benchmark.methods import registry
from benchmark.methods.registry import get_method, method_names, register_method


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    """A config with one field."""

    value: int = 1
    """A number."""


class ToyMethod:
    """A method that trains nothing."""

    config_type = ToyConfig
    uses_demos = False
    supports_checkpointing = False

    def train(self, env_factory, demos, budget_env_steps, seed, config=None, *,
              evaluation=None, recorder=None):
        return []


@pytest.fixture
def clean_registry(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    return registry._REGISTRY


def test_builtins_are_available_with_their_configs() -> None:
    names = method_names()
    assert {"ddpg-her", "ddpg-her-bc"} <= set(names)
    method = get_method("ddpg-her-bc")
    assert method.name == "ddpg-her-bc" and method.uses_demos
    assert method.config_type.__name__ == "DDPGHERBCConfig"
    assert not get_method("ddpg-her").uses_demos
    assert isinstance(method, registry.Method)


def test_decorator_registers_a_class(clean_registry) -> None:
    register_method("toy")(ToyMethod)
    assert isinstance(get_method("toy"), ToyMethod)
    assert get_method("toy").name == "toy"
    register_method("toy")(ToyMethod)  # the same definition again (a re-import) is fine

    class Other(ToyMethod):
        pass

    with pytest.raises(ValueError, match="already registered"):
        register_method("toy")(Other)


def test_invalid_methods_are_refused(clean_registry) -> None:
    class NoConfig:
        uses_demos = False

        def train(self) -> list:
            return []

    with pytest.raises(TypeError, match="config_type"):
        register_method("broken")(NoConfig)

    class VagueCheckpoints(ToyMethod):
        supports_checkpointing = "yes"

    with pytest.raises(TypeError, match="supports_checkpointing must be a bool"):
        register_method("vague")(VagueCheckpoints)


def test_every_method_says_whether_it_takes_a_checkpointer(clean_registry) -> None:
    """What a run directory passes a method follows ``supports_checkpointing``, declared by
    the built-ins (``bc`` fits offline and takes none) and defaulted for the others."""
    import inspect

    for name in method_names():
        method = get_method(name)
        takes = "checkpointer" in inspect.signature(method.train).parameters
        assert method.supports_checkpointing is takes, name
    assert get_method("bc").supports_checkpointing is False

    class Undeclared:
        config_type = ToyConfig
        uses_demos = False

        def train(self, env_factory, demos, budget_env_steps, seed, config=None, *,
                  evaluation=None, recorder=None, checkpointer=None):
            return []

    register_method("undeclared")(Undeclared)
    assert get_method("undeclared").supports_checkpointing is \
        registry.DEFAULT_SUPPORTS_CHECKPOINTING


def test_entry_points_load_lazily(clean_registry, monkeypatch: pytest.MonkeyPatch) -> None:
    entry_point = importlib.metadata.EntryPoint(
        name="toy-plugin", value=f"{__name__}:ToyMethod", group=registry.ENTRY_POINT_GROUP)
    loads = []
    real_load = importlib.metadata.EntryPoint.load

    def counting_load(self):
        loads.append(self.name)
        return real_load(self)

    monkeypatch.setattr(importlib.metadata.EntryPoint, "load", counting_load)
    monkeypatch.setattr(registry.importlib.metadata, "entry_points",
                        lambda group: [entry_point] if group == registry.ENTRY_POINT_GROUP
                        else [])
    assert "toy-plugin" in method_names()
    get_method("ddpg-her")
    assert loads == []  # listing and built-ins do not load plugins
    method = get_method("toy-plugin")
    assert isinstance(method, ToyMethod) and method.name == "toy-plugin"
    assert loads == ["toy-plugin"]
    get_method("toy-plugin")
    assert loads == ["toy-plugin"]  # loaded once


def test_unknown_names_list_the_available_ones() -> None:
    with pytest.raises(ValueError, match="ddpg-her"):
        get_method("no-such-method")
