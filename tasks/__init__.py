"""railbench tasks: Fetch-like Push, PickAndPlace (and Reach) on dm_control composer.

Importing this package registers ``railbench/Push-v0``, ``railbench/PickAndPlace-v0``
and ``railbench/Reach-v0`` with Gymnasium.
"""

from __future__ import annotations

from tasks._gl import choose_gl_backend

choose_gl_backend()

import gymnasium as gym  # noqa: E402 - after the GL back-end is chosen

from tasks.spec import SPECS, TaskSpec, get_spec  # noqa: E402

TASK_NAMES: tuple[str, ...] = tuple(SPECS)
"""Names of all tasks."""


def gym_id(name: str) -> str:
    """The Gymnasium id of a task: ``railbench/<name>-v0``."""
    get_spec(name)
    return f"railbench/{name}-v0"


def make(name: str, **kwargs: object) -> gym.Env:
    """``gymnasium.make`` of a task by name (with the 50-step time limit)."""
    return gym.make(gym_id(name), **kwargs)


def make_composer_env(name: str, seed: int | None = None):  # -> composer.Environment
    """The task as a dm_control composer (dm_env) environment."""
    from dm_control import composer

    from tasks.task import FetchLikeTask

    spec = get_spec(name)
    return composer.Environment(
        FetchLikeTask(spec), time_limit=spec.episode_steps * spec.control_dt_s,
        random_state=seed, recompile_mjcf_every_episode=False,
        strip_singleton_obs_buffer_dim=True,
    )


for _name, _spec in SPECS.items():
    if f"railbench/{_name}-v0" not in gym.registry:
        gym.register(
            id=f"railbench/{_name}-v0",
            entry_point="tasks.gym_adapter:GoalEnv",
            max_episode_steps=_spec.episode_steps,
            kwargs={"task": _name},
        )

__all__ = ["TASK_NAMES", "TaskSpec", "get_spec", "gym_id", "make", "make_composer_env"]
