"""The task registry: one registration per task name, read by every stage.

A :class:`TaskRegistration` holds everything the benchmark needs to know about a task:
its facts (``tasks.spec.TaskSpec``), how to build its env, its scripted demonstrator, which
flaw of the demonstrator the quality ladder switches on, which ladder of
``ablations/demo_levels.toml`` it uses, whether ``railbench demos report`` covers it by
default, its default env-step budget in a study, and, for a reference env such as
Gymnasium-Robotics Fetch, which of our tasks it is the counterpart of. The env factory,
the demonstrator, the ladder, the demo report and the study specs all look the task up
here by name, so adding a task is one :func:`register_task` call (docs/design.md section 2,
"Add a task"):

- :func:`composer_task`: a task of ours, a ``tasks.task.FetchLikeTask`` built from a spec
  (Gymnasium id ``railbench/<name>-v0``);
- :func:`register_variant`: one of those with some facts changed (a larger table range, a
  tighter success radius), keeping the base task's demonstrator and ladder;
- :func:`gym_task`: an env another package registers with Gymnasium (``FetchPush-v4``),
  behind an optional extra.

A registration made in a module that a study lists under ``plugins`` reaches the study's
worker processes too (they import the plugins before running).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from tasks.spec import TaskSpec

Observation = dict[str, np.ndarray]
Script = Callable[[Observation, Any], np.ndarray]
"""A scripted demonstrator: ``(observation, tasks.demonstrator.ScriptParams) -> action``."""
EnvFactory = Callable[..., gym.Env]
"""``(**gymnasium.make kwargs) -> env`` with the task's time limit."""

COMPOSER_ENTRY_POINT = "tasks.gym_adapter:GoalEnv"
"""The Gymnasium entry point of every task of ours."""


@dataclasses.dataclass(frozen=True)
class ComposerEnvFactory:
    """``gymnasium.make`` of one of our tasks (picklable: process pools pass it on)."""

    task: str
    """Task name; the Gymnasium id is ``railbench/<task>-v0``."""

    @property
    def env_id(self) -> str:
        return f"railbench/{self.task}-v0"

    def __call__(self, **kwargs: Any) -> gym.Env:
        return gym.make(self.env_id, **kwargs)


@dataclasses.dataclass(frozen=True)
class GymEnvFactory:
    """``gymnasium.make`` of an id that ``module`` registers on import (picklable)."""

    env_id: str
    """The Gymnasium id, e.g. ``FetchPush-v4``."""
    module: str | None = None
    """Module whose import registers the id (``gymnasium_robotics``); None: registered."""

    def __call__(self, **kwargs: Any) -> gym.Env:
        if self.module is not None:
            # A missing module raises ModuleNotFoundError naming it; the command line maps
            # it to the extra to install (benchmark.common.extras).
            gym.register_envs(importlib.import_module(self.module))
        return gym.make(self.env_id, **kwargs)


@dataclasses.dataclass(frozen=True)
class TaskRegistration:
    """Everything the benchmark knows about one task, under its name."""

    name: str
    """Task name: what ``--task``, study specs, run records and dataset files say."""
    spec: TaskSpec
    """The task's facts (episode length, observation size, ranges, success radius)."""
    make_env: EnvFactory
    """Builds the env (through ``gymnasium.make``, with the episode's time limit)."""
    gym_id: str
    """The Gymnasium id ``make_env`` builds."""
    script: Script | None = None
    """The scripted demonstrator (None: the task has no demonstrations)."""
    flaw_field: str | None = None
    """The ``benchmark.demos.quality.Degradation`` flaw-magnitude field that applies to this
    task's demonstrator (``push_lateral_offset_m``, ``grasp_height_m``; None: no flaw)."""
    ladder: str | None = None
    """The table of ``ablations/demo_levels.toml`` holding this task's quality levels
    (None: the table named like the task). A variant or a reference env reuses the ladder
    of the task it copies, so a level names the same degradation on both."""
    report: bool = False
    """Whether ``railbench demos report`` reports this task by default."""
    default_budget_env_steps: int | None = None
    """Env-step budget a study spec uses when it gives none for this task (None: a spec
    must give one)."""
    counterpart: str | None = None
    """For a reference env: the task of ours it is the original of (``FetchPush-v4`` ->
    ``Push``); the cross-check tables pair them."""
    requires: tuple[str, str] | None = None
    """(module, pip extra) that ``make_env`` needs, e.g. ``("gymnasium_robotics",
    "fetch")``; None: nothing beyond the base install."""
    description: str = ""
    """One line on what the task is."""

    def __post_init__(self) -> None:
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f"a task name must be a non-empty string; got {self.name!r}")
        if self.spec.name != self.name:
            raise ValueError(f"task {self.name!r}: its spec is named {self.spec.name!r}; they "
                             "must agree")
        if self.flaw_field is not None and self.script is None:
            raise ValueError(f"task {self.name!r}: a flaw_field needs a script")
        budget = self.default_budget_env_steps
        if budget is not None and (isinstance(budget, bool) or not isinstance(budget, int)
                                   or budget < 0):
            raise ValueError(f"task {self.name!r}: default_budget_env_steps must be an "
                             f"integer >= 0 or None; got {budget!r}")

    @property
    def ladder_name(self) -> str:
        """The levels table of ``ablations/demo_levels.toml`` this task reads."""
        return self.ladder or self.name


_REGISTRY: dict[str, TaskRegistration] = {}


def composer_task(spec: TaskSpec, *, script: Script | None, flaw_field: str | None = None,
                  ladder: str | None = None, report: bool = False,
                  default_budget_env_steps: int | None = None,
                  description: str = "") -> TaskRegistration:
    """The registration of a task of ours built from ``spec`` (``railbench/<name>-v0``)."""
    factory = ComposerEnvFactory(spec.name)
    return TaskRegistration(
        name=spec.name, spec=spec, make_env=factory, gym_id=factory.env_id, script=script,
        flaw_field=flaw_field, ladder=ladder, report=report,
        default_budget_env_steps=default_budget_env_steps, description=description)


def gym_task(spec: TaskSpec, *, module: str | None, requires: tuple[str, str] | None,
             script: Script | None, flaw_field: str | None = None, ladder: str | None = None,
             counterpart: str | None = None, report: bool = False,
             default_budget_env_steps: int | None = None,
             description: str = "") -> TaskRegistration:
    """The registration of an env registered with Gymnasium by another package; its
    Gymnasium id is the task name (``spec.name``)."""
    return TaskRegistration(
        name=spec.name, spec=spec, make_env=GymEnvFactory(spec.name, module),
        gym_id=spec.name, script=script, flaw_field=flaw_field, ladder=ladder,
        report=report, default_budget_env_steps=default_budget_env_steps,
        counterpart=counterpart, requires=requires, description=description)


def register_task(registration: TaskRegistration) -> TaskRegistration:
    """Add a task under its name (and, for a task of ours, its Gymnasium id).

    Registering the same registration again is a no-op (modules may be imported twice);
    another registration under a taken name is refused."""
    known = _REGISTRY.get(registration.name)
    if known is not None:
        if known == registration:
            return known
        raise ValueError(f"task {registration.name!r} is already registered (with other "
                         "facts); pick another name")
    if registration.counterpart is not None and registration.counterpart not in _REGISTRY:
        raise ValueError(f"task {registration.name!r}: counterpart "
                         f"{registration.counterpart!r} is not a registered task")
    if registration.ladder is not None and registration.ladder not in _REGISTRY:
        raise ValueError(f"task {registration.name!r}: ladder {registration.ladder!r} is not "
                         "a registered task")
    if isinstance(registration.make_env, ComposerEnvFactory):
        env_id = registration.make_env.env_id
        if env_id in gym.registry:
            if gym.registry[env_id].kwargs.get("task") != registration.name:
                raise ValueError(f"Gymnasium id {env_id!r} is taken by another env")
        else:
            gym.register(id=env_id, entry_point=COMPOSER_ENTRY_POINT,
                         max_episode_steps=registration.spec.episode_steps,
                         kwargs={"task": registration.name})
    _REGISTRY[registration.name] = registration
    return registration


def register_variant(name: str, base: str, *, report: bool = False,
                     default_budget_env_steps: int | None = None, description: str = "",
                     **spec_changes: Any) -> TaskRegistration:
    """Register a task of ours that is ``base`` with some facts changed (``spec_changes``:
    fields of ``TaskSpec``), with ``base``'s demonstrator, flaw and quality ladder."""
    parent = get_registration(base)
    if not isinstance(parent.make_env, ComposerEnvFactory):
        raise ValueError(f"register_variant: base {base!r} is not a task of ours (its env "
                         "comes from another package)")
    unknown = sorted(set(spec_changes) - {f.name for f in dataclasses.fields(TaskSpec)})
    if unknown or "name" in spec_changes:
        raise ValueError(f"register_variant: {(unknown or ['name'])[0]!r} is not a TaskSpec "
                         "field a variant may change")
    spec = dataclasses.replace(parent.spec, name=name, **spec_changes)
    return register_task(composer_task(
        spec, script=parent.script, flaw_field=parent.flaw_field, ladder=parent.ladder_name,
        report=report, description=description or f"{base} with {spec_changes}",
        default_budget_env_steps=(default_budget_env_steps if default_budget_env_steps
                                  is not None else parent.default_budget_env_steps)))


def unregister_task(name: str) -> None:
    """Remove a task (and its Gymnasium id, for a task of ours): for tests that register
    one for their own use."""
    registration = _REGISTRY.pop(name, None)
    if registration is not None and isinstance(registration.make_env, ComposerEnvFactory):
        gym.registry.pop(registration.make_env.env_id, None)


def get_registration(name: str) -> TaskRegistration:
    """The registration of a task; an unknown name lists the known ones."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(_REGISTRY)}") from None


def task_names() -> tuple[str, ...]:
    """Every registered task, in registration order."""
    return tuple(_REGISTRY)


def get_spec(name: str) -> TaskSpec:
    """The facts of a registered task; an unknown name lists the known ones."""
    return get_registration(name).spec


def counterpart_of(name: str) -> str | None:
    """The registered reference env whose counterpart is our task ``name`` (e.g. ``Push``
    -> ``FetchPush-v4``), or None."""
    return next((r.name for r in _REGISTRY.values() if r.counterpart == name), None)
