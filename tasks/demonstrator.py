"""Scripted demonstrators: proportional controllers over the goal observation.

Each is a stateless function of the current Dict observation, so it can be
degraded step by step (``benchmark.demos.quality``) and replayed deterministically.

- PickAndPlace follows the three phases of the OpenAI baselines data script:
  move above the cube with the fingers open, descend and close, carry to the
  goal and hold.
- Push has its own script: come down behind the cube on the goal-cube line,
  then push through to the goal.
- Reach moves the gripper to the goal.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from tasks import registry as task_registry

Observation = dict[str, np.ndarray]
Policy = Callable[[Observation], np.ndarray]


@dataclasses.dataclass(frozen=True)
class ScriptParams:
    """Gains and geometry of the scripted controllers (one set for all tasks)."""

    gain: float = 10.0
    """Action per metre of position error (an action of 1 moves the target 5 cm)."""
    hover_height_m: float = 0.05
    """Height above the cube at which the gripper travels before descending."""
    align_tolerance_m: float = 0.012
    """xy error below which the gripper counts as over (or behind) its target."""
    grasp_tolerance_m: float = 0.012
    """Distance grip-to-cube below which the fingers close."""
    push_standoff_m: float = 0.06
    """Distance behind the cube's centre where the push starts."""
    push_depth_m: float = 0.012
    """How far below the cube centre the grip site pushes (fingertips near the table)."""
    grasp_height_m: float = 0.0
    """Height above the cube centre at which the fingers close (m). 0 for the expert;
    above 0 the grasp is shallow (a pinch of the cube's top edge), and from about
    0.04 (the fingertips reach 1.5 cm below the grip site, the cube's top is 2.5 cm
    above its centre) the fingers close above the cube and miss it. A flaw that
    ``benchmark.demos.quality`` switches on per episode (PickAndPlace)."""
    push_lateral_offset_m: float = 0.0
    """Sideways offset of the push line from the cube centre (m). 0 for the expert;
    above 0 the contact is off-line (the cube turns and drifts off the line), and
    beyond about 0.035 (cube half-width plus the finger's half-depth) the gripper
    slides past the cube. A flaw that ``benchmark.demos.quality`` switches on per episode (Push)."""


DEFAULT_PARAMS = ScriptParams()


def _toward(target: np.ndarray, grip: np.ndarray, gain: float) -> np.ndarray:
    return np.clip(gain * (target - grip), -1.0, 1.0)


def reach_action(obs: Observation, params: ScriptParams = DEFAULT_PARAMS) -> np.ndarray:
    """Move the grip site to the goal."""
    grip = obs["observation"][0:3]
    action = np.zeros(4)
    action[:3] = _toward(obs["desired_goal"], grip, params.gain)
    return action


def pick_and_place_action(obs: Observation, params: ScriptParams = DEFAULT_PARAMS) -> np.ndarray:
    """Above the cube (open), down (open), close, then carry to the goal (closed).

    The fingers close at ``params.grasp_height_m`` above the cube centre (0: at
    the centre, the expert's grasp).
    """
    flat = obs["observation"]
    grip, cube, goal = flat[0:3], flat[3:6], obs["desired_goal"]
    finger_opening = float(flat[9] + flat[10])
    # The point the fingers close on: the cube centre for the expert (adding
    # 0.0 leaves it bit-identical).
    grasp_point = cube + np.array([0.0, 0.0, params.grasp_height_m])
    rel = grasp_point - grip
    xy_error = float(np.linalg.norm(rel[:2]))
    action = np.zeros(4)
    holding = float(np.linalg.norm(rel)) < 0.02 and finger_opening < 0.055
    if holding:
        action[:3] = _toward(goal, grip, params.gain)
        action[3] = -1.0
    elif xy_error > params.align_tolerance_m:
        above = cube + np.array([0.0, 0.0, params.hover_height_m])
        target = above.copy()
        # Stay high while travelling so the fingers never sweep the cube away.
        target[2] = max(above[2], grip[2]) if xy_error > 0.03 else above[2]
        action[:3] = _toward(target, grip, params.gain)
        action[3] = 1.0
    elif float(np.linalg.norm(rel)) > params.grasp_tolerance_m:
        action[:3] = _toward(grasp_point, grip, params.gain)
        action[3] = 1.0
    else:
        action[:3] = _toward(grasp_point, grip, params.gain)
        action[3] = -1.0
    return action


def push_action(obs: Observation, params: ScriptParams = DEFAULT_PARAMS) -> np.ndarray:
    """Behind the cube on the goal-cube line (travelling high), down, then push through.

    The push line runs ``params.push_lateral_offset_m`` to the side of the cube
    centre (0: through the centre, the expert's push).
    """
    flat = obs["observation"]
    grip, cube, goal = flat[0:3], flat[3:6], obs["desired_goal"]
    to_goal = goal[:2] - cube[:2]
    distance = float(np.linalg.norm(to_goal))
    action = np.zeros(4)
    if distance < 0.01:
        return action  # arrived: stop pushing
    direction = to_goal / distance
    # The point the push line passes through: the cube centre for the expert
    # (adding 0.0 leaves it bit-identical).
    line_point = cube[:2] + params.push_lateral_offset_m * np.array([-direction[1], direction[0]])
    offset = grip[:2] - cube[:2]
    line_offset = grip[:2] - line_point
    along = float(line_offset @ direction)
    lateral = abs(float(line_offset[0] * direction[1] - line_offset[1] * direction[0]))
    low_z = cube[2] - params.push_depth_m
    behind = line_point - params.push_standoff_m * direction
    if along < -0.03 and lateral < params.align_tolerance_m and grip[2] < cube[2] + 0.01:
        # Pushing: keep the grip behind the cube and drive it to the goal.
        target_xy = (goal[:2] + (line_point - cube[:2])
                     - (params.push_standoff_m - 0.03) * direction)
        target = np.array([*target_xy, low_z])
        # Slow down over the last 10 cm so the 2 kg cube does not slide past the goal.
        action[:3] = _toward(target, grip, params.gain) * min(1.0, max(0.3, distance / 0.1))
        return action
    elif float(np.linalg.norm(grip[:2] - behind)) > params.align_tolerance_m:
        high = cube[2] + params.hover_height_m
        target_z = high if float(np.linalg.norm(offset)) < 0.09 or grip[2] > low_z + 0.02 else low_z
        target = np.array([*behind, target_z])
        if grip[2] < high - 0.01 and float(np.linalg.norm(offset)) < 0.09:
            target = np.array([*grip[:2], high])  # rise clear of the cube first
    else:
        target = np.array([*behind, low_z])
    action[:3] = _toward(target, grip, params.gain)
    return action


def expert_policy(task: str, params: ScriptParams = DEFAULT_PARAMS) -> Policy:
    """The scripted expert of a registered task (its registration's ``script``) as a policy
    ``obs -> action`` (float32)."""
    script = task_registry.get_registration(task).script
    if script is None:
        raise ValueError(f"task {task!r} has no scripted demonstrator")
    return lambda obs: np.asarray(script(obs, params)).astype(np.float32)


def run_episode(env, policy: Policy, seed: int | None = None) -> dict[str, np.ndarray]:
    """Roll out one episode; returns per-step arrays and the final success."""
    obs, info = env.reset(seed=seed)
    observations, achieved, desired, actions, rewards, successes = [], [], [], [], [], []
    truncated = terminated = False
    while not (truncated or terminated):
        action = policy(obs)
        observations.append(obs["observation"])
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        obs, reward, terminated, truncated, info = env.step(action)
        actions.append(np.asarray(action, dtype=np.float32))
        rewards.append(reward)
        successes.append(info["is_success"])
    observations.append(obs["observation"])
    achieved.append(obs["achieved_goal"])
    desired.append(obs["desired_goal"])
    return {
        "observations": np.asarray(observations),
        "achieved_goals": np.asarray(achieved),
        "desired_goals": np.asarray(desired),
        "actions": np.asarray(actions),
        "rewards": np.asarray(rewards, dtype=np.float32),
        "step_success": np.asarray(successes, dtype=bool),
        "success": bool(successes[-1]),
    }
