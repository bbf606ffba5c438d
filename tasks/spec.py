"""The facts of each task, as frozen data.

Every number here is a fact of the Gymnasium-Robotics Fetch tasks that our
tasks reproduce (see docs/design.md section 2); the task code reads them from here
and never hard-codes them.
"""

from __future__ import annotations

import dataclasses

TABLE_CENTER_XY: tuple[float, float] = (1.3, 0.75)
"""Table centre in the world frame (m)."""
TABLE_HALF_SIZE_XY: tuple[float, float] = (0.25, 0.35)
"""Half extent of the table top (m)."""
TABLE_TOP_Z: float = 0.4
"""Height of the table top (m)."""
OBJECT_HALF_SIZE: float = 0.025
"""Half edge of the cube (m): a 5 cm cube."""
OBJECT_MASS: float = 2.0
"""Mass of the cube (kg)."""
OBJECT_REST_Z: float = TABLE_TOP_Z + OBJECT_HALF_SIZE
"""Height of the cube's centre resting on the table (m); also the goal height."""


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One multi-goal Fetch-like task, described by its facts."""

    name: str
    """Task name, as in ``railbench/<name>-v0``."""
    has_object: bool
    """Whether a cube is on the table (False: Reach, the goal is the gripper's)."""
    gripper_blocked: bool
    """Fingers held closed at 0 (Push, Reach) instead of position-controlled."""
    initial_gripper_pos: tuple[float, float, float]
    """Gripper (grip site) position at the start of every episode (m)."""
    target_in_the_air: bool
    """Whether goals may be lifted above the table."""
    timestep_s: float = 0.002
    """Physics timestep (s)."""
    n_substeps: int = 20
    """Physics steps per control step."""
    episode_steps: int = 50
    """Control steps per episode (truncation, never termination)."""
    action_scale_m: float = 0.05
    """Gripper target displacement for a unit action (m)."""
    object_range_m: float = 0.15
    """Half width of the square the cube start is drawn from, around the gripper (m)."""
    object_min_gripper_dist_m: float = 0.1
    """Minimum xy distance of the cube start from the gripper (m)."""
    target_range_m: float = 0.15
    """Half width of the cube the goal is drawn from, around the gripper (m)."""
    air_goal_probability: float = 0.5
    """Probability that a goal is lifted, when ``target_in_the_air``."""
    air_goal_max_height_m: float = 0.45
    """Largest lift of an in-air goal above the table-resting height (m)."""
    distance_threshold_m: float = 0.05
    """Success radius around the goal (m)."""

    @property
    def control_dt_s(self) -> float:
        """Duration of one control step (s)."""
        return self.timestep_s * self.n_substeps

    @property
    def observation_size(self) -> int:
        """Length of the flat observation vector."""
        return 25 if self.has_object else 10


PUSH = TaskSpec(
    name="Push",
    has_object=True,
    gripper_blocked=True,
    initial_gripper_pos=(1.3631, 0.7491, 0.4160),
    target_in_the_air=False,
)
PICK_AND_PLACE = TaskSpec(
    name="PickAndPlace",
    has_object=True,
    gripper_blocked=False,
    initial_gripper_pos=(1.3419, 0.7491, 0.5347),
    target_in_the_air=True,
)
REACH = TaskSpec(
    name="Reach",
    has_object=False,
    gripper_blocked=True,
    initial_gripper_pos=(1.3419, 0.7491, 0.5347),
    target_in_the_air=True,
)

SPECS: dict[str, TaskSpec] = {spec.name: spec for spec in (PUSH, PICK_AND_PLACE, REACH)}
"""Our built-in tasks by name. Every task the benchmark runs, these, the Fetch envs and any
variant, is registered in ``tasks.registry`` (whose ``get_spec`` finds them all)."""


def get_spec(name: str) -> TaskSpec:
    """The spec of one of our built-in tasks (:data:`SPECS`) by name; an unknown name lists
    the known ones. ``tasks.get_spec`` looks up every registered task."""
    try:
        return SPECS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(SPECS)}") from None
