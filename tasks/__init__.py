"""railbench tasks: Fetch-like Push, PickAndPlace (and Reach) on dm_control composer, and
the Gymnasium-Robotics Fetch envs they reproduce.

Importing this package registers every built-in task with the task registry
(``tasks.registry``; ``railbench/Push-v0``, ``railbench/PickAndPlace-v0`` and
``railbench/Reach-v0`` with Gymnasium too). ``FetchPush-v4`` and ``FetchPickAndPlace-v4``
are registered as tasks whatever is installed; building their env needs the ``fetch`` extra
(gymnasium-robotics).
"""

from __future__ import annotations

from tasks._gl import choose_gl_backend

choose_gl_backend()

import dataclasses  # noqa: E402 - after the GL back-end is chosen

import gymnasium as gym  # noqa: E402

from tasks.demonstrator import pick_and_place_action, push_action, reach_action  # noqa: E402
from tasks.registry import (  # noqa: E402
    TaskRegistration,
    composer_task,
    get_registration,
    get_spec,
    gym_task,
    register_task,
    register_variant,
    task_names,
    unregister_task,
)
from tasks.spec import PICK_AND_PLACE, PUSH, REACH, SPECS, TaskSpec  # noqa: E402

FETCH_EXTRA = ("gymnasium_robotics", "fetch")
"""(module, pip extra) of the Gymnasium-Robotics envs."""

# Budgets: the reduced profile's (ablations/reduced.toml says how they were chosen).
register_task(composer_task(
    PUSH, script=push_action, flaw_field="push_lateral_offset_m", report=True,
    default_budget_env_steps=200_000, description="push the cube to a goal on the table"))
register_task(composer_task(
    PICK_AND_PLACE, script=pick_and_place_action, flaw_field="grasp_height_m", report=True,
    default_budget_env_steps=150_000,
    description="pick the cube up and place it at a goal, on the table or in the air"))
register_task(composer_task(REACH, script=reach_action,
                            description="move the gripper to a goal (a test task)"))
# The originals our tasks reproduce: same facts, demonstrator and quality ladder.
register_task(gym_task(
    dataclasses.replace(PUSH, name="FetchPush-v4"), module=FETCH_EXTRA[0],
    requires=FETCH_EXTRA, script=push_action, flaw_field="push_lateral_offset_m",
    ladder="Push", counterpart="Push", default_budget_env_steps=200_000,
    description="Gymnasium-Robotics FetchPush-v4 (the original of Push)"))
register_task(gym_task(
    dataclasses.replace(PICK_AND_PLACE, name="FetchPickAndPlace-v4"), module=FETCH_EXTRA[0],
    requires=FETCH_EXTRA, script=pick_and_place_action, flaw_field="grasp_height_m",
    ladder="PickAndPlace", counterpart="PickAndPlace", default_budget_env_steps=150_000,
    description="Gymnasium-Robotics FetchPickAndPlace-v4 (the original of PickAndPlace)"))

TASK_NAMES: tuple[str, ...] = tuple(SPECS)
"""Names of our own (dm_control) built-in tasks; :func:`task_names` lists every registered
task, the Fetch envs and variants included."""


def gym_id(name: str) -> str:
    """The Gymnasium id of a task: ``railbench/<name>-v0`` for ours, the id itself for a
    reference env."""
    return get_registration(name).gym_id


def make(name: str, **kwargs: object) -> gym.Env:
    """The env of a registered task (``gymnasium.make``, with the 50-step time limit)."""
    return get_registration(name).make_env(**kwargs)


def make_composer_env(name: str, seed: int | None = None):  # -> composer.Environment
    """One of our tasks as a dm_control composer (dm_env) environment."""
    from dm_control import composer

    from tasks.registry import ComposerEnvFactory
    from tasks.task import FetchLikeTask

    registration = get_registration(name)
    if not isinstance(registration.make_env, ComposerEnvFactory):
        raise ValueError(f"task {name!r} is not one of ours: it has no composer environment")
    spec = registration.spec
    return composer.Environment(
        FetchLikeTask(spec), time_limit=spec.episode_steps * spec.control_dt_s,
        random_state=seed, recompile_mjcf_every_episode=False,
        strip_singleton_obs_buffer_dim=True,
    )


@dataclasses.dataclass(frozen=True)
class EnvFactory:
    """``make(task)`` as a picklable callable (process pools pass it to their workers)."""

    task: str
    """A registered task name."""

    def __call__(self) -> gym.Env:
        return make(self.task)


__all__ = ["TASK_NAMES", "EnvFactory", "TaskRegistration", "TaskSpec", "composer_task",
           "get_registration", "get_spec", "gym_id", "gym_task", "make", "make_composer_env",
           "register_task", "register_variant", "task_names", "unregister_task"]
