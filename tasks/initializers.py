"""Episode initializers: where the cube starts and where the goal is.

Each is a pure sampler over a random state (``numpy.random.Generator`` or
``RandomState``: only ``uniform`` is used) plus a composer ``Initializer`` call
that writes the sample into the physics.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from dm_control import composer, mjcf

from tasks import spec as task_spec


class UniformSource(Protocol):
    """The one method the samplers need; both numpy RNG classes provide it."""

    def uniform(
        self, low: float = ..., high: float = ..., size: int | None = ...
    ) -> np.ndarray: ...


def sample_object_start_xy(spec: task_spec.TaskSpec, random_state: UniformSource) -> np.ndarray:
    """Cube start: gripper xy + U(-r, r)^2, redrawn until >= the minimum distance away."""
    gripper_xy = np.asarray(spec.initial_gripper_pos[:2])
    while True:
        offset = random_state.uniform(-spec.object_range_m, spec.object_range_m, size=2)
        if np.linalg.norm(offset) >= spec.object_min_gripper_dist_m:
            return gripper_xy + offset


def sample_goal(spec: task_spec.TaskSpec, random_state: UniformSource) -> np.ndarray:
    """Goal: gripper position + U(-r, r)^3; with an object, z is the resting height,
    lifted by U(0, h) with probability p on tasks whose goals may be in the air."""
    goal = np.asarray(spec.initial_gripper_pos, dtype=np.float64) + random_state.uniform(
        -spec.target_range_m, spec.target_range_m, size=3
    )
    if spec.has_object:
        goal[2] = task_spec.OBJECT_REST_Z
        if spec.target_in_the_air and random_state.uniform() < spec.air_goal_probability:
            goal[2] += random_state.uniform(0.0, spec.air_goal_max_height_m)
    return goal


class ObjectStartPlacer(composer.Initializer):
    """Puts the cube, upright and at rest, at a sampled start on the table."""

    def __init__(self, spec: task_spec.TaskSpec, free_joint: mjcf.Element) -> None:
        self._spec = spec
        self._free_joint = free_joint

    def __call__(self, physics: mjcf.Physics, random_state: UniformSource) -> None:
        x, y = sample_object_start_xy(self._spec, random_state)
        joint = physics.bind(self._free_joint)
        joint.qpos = [x, y, task_spec.OBJECT_REST_Z, 1.0, 0.0, 0.0, 0.0]
        joint.qvel = np.zeros(6)
