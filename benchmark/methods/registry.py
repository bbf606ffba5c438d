"""The method registry: every method, built in or third-party, behind one interface.

A method is an object with

- ``name``: its registry name (set by registration);
- ``config_type``: a frozen config dataclass (defaults = the reference setting);
- ``uses_demos``: whether ``train`` needs demonstrations;
- ``supports_checkpointing``: whether ``train`` takes a ``checkpointer`` and resumes from it
  (the run directory then passes one and an interrupted run continues from its last
  evaluation; without it a run starts again from scratch). Declared by the class; a method
  that does not declare it is registered with :data:`DEFAULT_SUPPORTS_CHECKPOINTING`;
- ``train(env_factory, demos, budget_env_steps, seed, config=None, *, evaluation=None,
  recorder=None, checkpointer=None) -> list[EvaluationRecord]`` (``checkpointer`` only where
  ``supports_checkpointing``).

It joins the registry in one of two ways:

- the decorator ``@register_method("my-method")`` on the class (instantiated
  with no arguments) or on an instance, in a module the registry imports
  (built-ins are listed in :data:`BUILTIN_MODULES`);
- a Python entry point in the group ``railbench.methods`` whose name is the
  method name and whose object is the class, an instance, or a module that
  registers itself on import. Entry points are loaded lazily: only when a
  name is asked for that no built-in provides.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import inspect
import types
from collections.abc import Callable
from typing import Any, Protocol, TypeVar, runtime_checkable

from benchmark.core.evaluation import EvaluationConfig, EvaluationRecord, Recorder

ENTRY_POINT_GROUP = "railbench.methods"
"""Entry-point group of third-party methods."""
BUILTIN_MODULES: tuple[str, ...] = (
    "benchmark.methods.ddpg_her",
    "benchmark.methods.ddpg_her_bc",
    "benchmark.methods.rail",
    "benchmark.methods.gail",
    "benchmark.methods.bc",
)
"""Modules whose import registers the built-in methods (a new built-in adds its module here)."""
DEFAULT_SUPPORTS_CHECKPOINTING = True
"""``supports_checkpointing`` of a method that does not declare it: the interface's ``train``
takes a ``checkpointer`` (README, "Add a method"); a method without one says False."""


@runtime_checkable
class Method(Protocol):
    """What the study runner calls."""

    name: str
    config_type: type
    uses_demos: bool
    supports_checkpointing: bool
    """True: ``train`` takes ``checkpointer=`` (a ``benchmark.core.training.Checkpointer``),
    saves its state after each evaluation and resumes from a saved state."""

    def train(self, env_factory: Callable[[], Any], demos: Any, budget_env_steps: int,
              seed: int, config: Any = None, *, evaluation: EvaluationConfig | None = None,
              recorder: Recorder | None = None,
              checkpointer: Any = None) -> list[EvaluationRecord]:
        """Train from scratch under the protocol, or resume from ``checkpointer`` (passed only
        to a method that ``supports_checkpointing``); the evaluation records, in order."""
        ...


_REGISTRY: dict[str, Method] = {}
_builtins_loaded = False

T = TypeVar("T")


def _check_method(name: str, method: Any) -> None:
    if not callable(getattr(method, "train", None)):
        raise TypeError(f"method {name!r} has no callable train()")
    config_type = getattr(method, "config_type", None)
    if not (isinstance(config_type, type) and dataclasses.is_dataclass(config_type)):
        raise TypeError(f"method {name!r}: config_type must be a dataclass type; "
                        f"got {config_type!r}")
    if not isinstance(getattr(method, "uses_demos", None), bool):
        raise TypeError(f"method {name!r}: uses_demos must be a bool")
    if not isinstance(getattr(method, "supports_checkpointing",
                              DEFAULT_SUPPORTS_CHECKPOINTING), bool):
        raise TypeError(f"method {name!r}: supports_checkpointing must be a bool")


def _same_definition(a: Any, b: Any) -> bool:
    # A module imported twice (reload, tests) re-registers an equal class.
    return (type(a).__module__, type(a).__qualname__) == (type(b).__module__,
                                                          type(b).__qualname__)


def _add(name: str, target: Any) -> Method:
    method = target() if inspect.isclass(target) else target
    _check_method(name, method)
    existing = _REGISTRY.get(name)
    if existing is not None and not _same_definition(existing, method):
        raise ValueError(f"method name {name!r} is already registered by "
                         f"{type(existing).__module__}.{type(existing).__qualname__}")
    method.name = name
    if not hasattr(method, "supports_checkpointing"):
        method.supports_checkpointing = DEFAULT_SUPPORTS_CHECKPOINTING
    _REGISTRY[name] = method
    return method


def register_method(name: str) -> Callable[[T], T]:
    """Class or instance decorator: register under ``name`` (unique, e.g. "ddpg-her")."""
    if not name or name != name.strip():
        raise ValueError(f"bad method name {name!r}")

    def decorator(target: T) -> T:
        _add(name, target)
        return target

    return decorator


def _load_builtins() -> None:
    global _builtins_loaded
    if not _builtins_loaded:
        _builtins_loaded = True
        for module in BUILTIN_MODULES:
            importlib.import_module(module)


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _load_entry_point(entry_point: importlib.metadata.EntryPoint) -> Method:
    loaded = entry_point.load()
    if entry_point.name in _REGISTRY:  # the module registered itself with the decorator
        return _REGISTRY[entry_point.name]
    if isinstance(loaded, types.ModuleType):
        raise ValueError(f"entry point {entry_point.value!r} imported a module that did not "
                         f"register a method named {entry_point.name!r}")
    return _add(entry_point.name, loaded)


def get_method(name: str) -> Method:
    """The method registered under ``name`` (built-ins first, then entry points)."""
    _load_builtins()
    if name in _REGISTRY:
        return _REGISTRY[name]
    entry_point = _entry_points().get(name)
    if entry_point is not None:
        return _load_entry_point(entry_point)
    raise ValueError(f"unknown method {name!r}; available: {', '.join(method_names())}")


def method_names() -> tuple[str, ...]:
    """Names of all available methods, sorted (entry points listed without loading them)."""
    _load_builtins()
    return tuple(sorted(set(_REGISTRY) | set(_entry_points())))
