"""A run's spec and identity: :class:`RunSpec` (everything that decides a run's numbers)
and its run id, a hash of the spec and the resolved method config as the identity sees it
(:func:`identity_config`)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from typing import Any

import tasks
from benchmark.core.config import config_from_mapping, config_to_dict
from benchmark.core.evaluation import DEFAULT_EVAL_EPISODES, DEFAULT_EVAL_EVERY_ENV_STEPS
from benchmark.methods.registry import get_method

OPTIONAL_SPEC_FIELDS = ("eval_final_episodes",)
"""RunSpec fields recorded only when set (None is their default and is not recorded)."""


IDENTITY_NEUTRAL_FIELDS: dict[str, Any] = {"discriminator_agent_actions": "all"}
"""Method config fields added after runs were recorded, each with the value that computes
what those runs computed. At that value a field is left out of a run's identity, so adding
an option does not orphan every finished run; any other value is part of it."""


def identity_config(method_config: Mapping[str, Any]) -> dict[str, Any]:
    """The method config as a run's identity sees it (:data:`IDENTITY_NEUTRAL_FIELDS`
    at their neutral value left out)."""
    return {name: value for name, value in method_config.items()
            if name not in IDENTITY_NEUTRAL_FIELDS or value != IDENTITY_NEUTRAL_FIELDS[name]}


def run_id_of(spec: Mapping[str, Any], method_config: Mapping[str, Any]) -> str:
    """Short hash of a run's spec (``RunSpec.to_dict()``) and its method config (as
    recorded in run.json, :func:`identity_config`): what :attr:`RunSpec.run_id` is, and
    what a recorded run is."""
    canonical = json.dumps({"spec": spec, "method_config": identity_config(method_config)},
                           sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]


def recorded_run_id(run_record: Mapping[str, Any]) -> str:
    """The identity of a run.json's run, recomputed from its recorded spec and config
    (records of schema 1 stored a hash of the spec alone)."""
    return run_id_of(run_record["spec"], run_record["method_config"])


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that decides a run's numbers (and nothing that does not)."""

    method: str
    """Registered method name (``railbench methods``)."""
    task: str
    """Task name (Push, PickAndPlace, Reach)."""
    seed: int
    """Root seed of the run (training, evaluation and network seeds derive from it)."""
    budget_env_steps: int
    """Training env steps (rounded up to whole cycles by the method; 0 for ``bc``)."""
    demo_level: str | None = None
    """Quality level of the demonstrations (None for methods that use none)."""
    demo_episodes: int = 100
    """Demonstration episodes."""
    demo_seed: int = 0
    """Root seed of the demonstration dataset (shared by all training seeds)."""
    config_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Method config fields that differ from the method's defaults."""
    eval_every_env_steps: int = DEFAULT_EVAL_EVERY_ENV_STEPS
    """Env steps between evaluations."""
    eval_episodes: int = DEFAULT_EVAL_EPISODES
    """Deterministic test episodes per evaluation."""
    eval_final_episodes: int | None = None
    """Test episodes of the evaluation at the end of the budget (None: ``eval_episodes``)."""

    def __post_init__(self) -> None:
        tasks.get_spec(self.task)
        if self.budget_env_steps < 0:
            raise ValueError(f"budget_env_steps must be >= 0; got {self.budget_env_steps}")
        method = get_method(self.method)
        if method.uses_demos and self.demo_level is None:
            raise ValueError(f"method {self.method!r} needs demonstrations: give a demo level")
        if not method.uses_demos and self.demo_level is not None:
            raise ValueError(f"method {self.method!r} uses no demonstrations; "
                             f"got demo level {self.demo_level!r}")
        from benchmark.demos.quality import LEVELS

        if self.demo_level is not None and self.demo_level not in LEVELS:
            raise ValueError(f"unknown demo level {self.demo_level!r}; known: {list(LEVELS)}")

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["config_overrides"] = dict(self.config_overrides)
        # Fields added after run.json schema 2 enter the record (and the run id) only when
        # set, so the runs recorded before they existed keep their identity.
        for name in OPTIONAL_SPEC_FIELDS:
            if data[name] is None:
                del data[name]
        return data

    @property
    def run_id(self) -> str:
        """The run's identity: a hash of the spec and the resolved method config, so a
        change of a method's defaults is a new run, not a done one."""
        return run_id_of(self.to_dict(), config_to_dict(self.method_config()))

    def method_config(self) -> Any:
        """The method's config: its defaults with ``config_overrides`` applied (validated)."""
        method = get_method(self.method)
        defaults = (method.default_config() if hasattr(method, "default_config")
                    else method.config_type())
        return config_from_mapping(method.config_type,
                                   merge_tables(config_to_dict(defaults), self.config_overrides))


def merge_tables(base: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``changes`` applied; nested tables merge field by field (an override
    ``discriminator = {lr = 3e-4}`` keeps the method's other discriminator defaults)."""
    merged = dict(base)
    for key, value in changes.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge_tables(merged[key], value)
        else:
            merged[key] = value
    return merged


def config_digest(method_config: Mapping[str, Any]) -> str:
    """Short hash of a resolved method config as a run's identity sees it
    (:func:`identity_config`): what a checkpoint records beside its run id."""
    canonical = json.dumps(identity_config(method_config), sort_keys=True,
                           separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:12]

