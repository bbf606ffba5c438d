"""The observation vector: layout, dtypes, and each entry against MuJoCo's own numbers.

The oracle for positions is the compiled model's ``site_xpos`` after
``mj_forward``; for velocities ``mj_objectVelocity`` in world orientation,
times the control dt (0.04 s), as Gymnasium-Robotics' Fetch computes them.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import tasks
from tasks.demonstrator import expert_policy
from tests.tasks.geometry import euler_xyz_matrix, matrix_to_quat

CONTROL_DT_S = 0.04
"""0.002 s x 20 substeps (docs/design.md section 2)."""
OBJECT_TASKS = ("Push", "PickAndPlace")


def _site_velocity(model: mujoco.MjModel, data: mujoco.MjData, site: str) -> np.ndarray:
    """(angular, linear) world-frame velocity of a site, from MuJoCo."""
    velocity = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, model.site(site).id,
                             velocity, 0)
    return velocity


def _joint_qpos(model: mujoco.MjModel, data: mujoco.MjData, joint: str) -> float:
    return float(data.qpos[model.joint(joint).qposadr[0]])


def _joint_qvel(model: mujoco.MjModel, data: mujoco.MjData, joint: str) -> float:
    return float(data.qvel[model.joint(joint).dofadr[0]])


@pytest.mark.parametrize(("name", "size"), [("Push", 25), ("PickAndPlace", 25), ("Reach", 10)])
def test_layout_and_dtypes(make_env, name: str, size: int) -> None:
    env = make_env(name)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert obs["observation"].shape == (size,)
    assert obs["achieved_goal"].shape == obs["desired_goal"].shape == (3,)
    for value in obs.values():
        assert value.dtype == np.float64
    assert env.observation_space.contains(obs)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
        assert obs["observation"].shape == (size,) and obs["observation"].dtype == np.float64
        assert env.observation_space.contains(obs)


@pytest.mark.parametrize("name", OBJECT_TASKS)
def test_object_entries_are_consistent(make_env, name: str) -> None:
    env = make_env(name)
    obs, _ = env.reset(seed=4)
    policy = expert_policy(name)
    for _ in range(15):
        flat = obs["observation"]
        np.testing.assert_array_equal(obs["achieved_goal"], flat[3:6])
        np.testing.assert_array_equal(flat[6:9], flat[3:6] - flat[0:3])
        obs, *_ = env.step(policy(obs))


def test_reach_achieved_goal_is_the_grip_position(make_env) -> None:
    env = make_env("Reach")
    obs, _ = env.reset(seed=2)
    for _ in range(5):
        obs, *_ = env.step(np.array([0.5, -0.5, 0.3, 0.0], dtype=np.float32))
        np.testing.assert_array_equal(obs["achieved_goal"], obs["observation"][0:3])


@pytest.mark.parametrize(
    ("name", "expected"),
    # docs/design.md section 2: about (1.363, 0.749, 0.416) for Push, 0.2 m higher
    # (about (1.342, 0.749, 0.535)) when the goal may be in the air.
    [("Push", (1.363, 0.749, 0.416)), ("PickAndPlace", (1.342, 0.749, 0.535)),
     ("Reach", (1.342, 0.749, 0.535))],
)
def test_initial_gripper_position(make_env, name: str, expected) -> None:
    env = make_env(name)
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        np.testing.assert_allclose(obs["observation"][0:3], expected, atol=1e-3)
        np.testing.assert_allclose(obs["observation"][0:3],
                                   tasks.get_spec(name).initial_gripper_pos, atol=1e-12)


@pytest.mark.parametrize("name", ("Push", "PickAndPlace", "Reach"))
def test_positions_and_velocities_match_mujoco(make_env, name: str) -> None:
    env = make_env(name)
    model, data = env.unwrapped.physics.model.ptr, env.unwrapped.physics.data.ptr
    obs, _ = env.reset(seed=5)
    policy = expert_policy(name)
    has_object = name != "Reach"
    moved_cube = False
    for _ in range(30):
        obs, *_ = env.step(policy(obs))
        flat = obs["observation"]
        # The step leaves kinematics (site_xpos, cvel) one integration behind
        # qpos/qvel; mj_forward brings them to the state the observation reads.
        mujoco.mj_forward(model, data)
        grip_velocity = _site_velocity(model, data, "gripper/grip")
        fingers = [_joint_qpos(model, data, f"gripper/{side}_finger_joint")
                   for side in ("left", "right")]
        finger_velocities = [_joint_qvel(model, data, f"gripper/{side}_finger_joint")
                             for side in ("left", "right")]
        np.testing.assert_allclose(flat[0:3], data.site("gripper/grip").xpos, atol=1e-10)
        if not has_object:
            np.testing.assert_allclose(flat[3:5], fingers, atol=0)
            np.testing.assert_allclose(flat[5:8], grip_velocity[3:] * CONTROL_DT_S, atol=1e-10)
            np.testing.assert_allclose(flat[8:10], np.multiply(finger_velocities, CONTROL_DT_S),
                                       atol=1e-12)
            continue
        cube_velocity = _site_velocity(model, data, "block/center")
        moved_cube |= bool(np.linalg.norm(cube_velocity[3:]) > 0.05)
        np.testing.assert_allclose(flat[3:6], data.site("block/center").xpos, atol=1e-10)
        np.testing.assert_allclose(flat[9:11], fingers, atol=0)
        np.testing.assert_allclose(
            flat[14:17], (cube_velocity[3:] - grip_velocity[3:]) * CONTROL_DT_S, atol=1e-9
        )
        np.testing.assert_allclose(flat[17:20], cube_velocity[:3] * CONTROL_DT_S, atol=1e-9)
        np.testing.assert_allclose(flat[20:23], grip_velocity[3:] * CONTROL_DT_S, atol=1e-10)
        np.testing.assert_allclose(flat[23:25], np.multiply(finger_velocities, CONTROL_DT_S),
                                   atol=1e-12)
    # The demonstrator reaches and moves the cube within 30 steps, so the
    # velocity entries were checked on a moving cube, not only at rest.
    assert moved_cube or not has_object


def test_gripper_velocity_is_not_zero_when_moving(make_env) -> None:
    env = make_env("Reach")
    env.reset(seed=0)
    obs, *_ = env.step(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32))
    # The mocap weld pulls the hand towards a target 5 cm away in +x.
    assert obs["observation"][5] > 0.005
    np.testing.assert_allclose(obs["observation"][6:8], 0.0, atol=1e-9)


@pytest.mark.parametrize("angles", [(0.3, -0.5, 1.2), (-2.5, 1.2, 0.1), (0.0, 0.0, -0.7)])
def test_euler_and_angular_velocity_of_a_hand_set_cube(make_env, angles) -> None:
    env = make_env("Push")
    env.reset(seed=0)
    model, data = env.unwrapped.physics.model.ptr, env.unwrapped.physics.data.ptr
    joint = model.joint("block/")
    qpos, dof = joint.qposadr[0], joint.dofadr[0]
    rotation = euler_xyz_matrix(*angles)
    body_angular_velocity = np.array([0.7, -1.3, 2.1])
    data.qpos[qpos + 3:qpos + 7] = matrix_to_quat(rotation)
    data.qvel[dof:dof + 6] = [0.0, 0.0, 0.0, *body_angular_velocity]
    mujoco.mj_forward(model, data)
    # MuJoCo agrees that the cube's orientation is the hand-made rotation.
    np.testing.assert_allclose(data.body("block/body").xmat.reshape(3, 3), rotation, atol=1e-12)
    flat = env.unwrapped.task.flat_observation()
    np.testing.assert_allclose(flat[11:14], angles, atol=1e-9)
    # A free joint's angular velocity is in the body frame; the observation's is
    # in the world frame: R @ w.
    world_angular = rotation @ body_angular_velocity
    np.testing.assert_allclose(flat[17:20], world_angular * CONTROL_DT_S, atol=1e-12)
    np.testing.assert_allclose(
        flat[17:20], _site_velocity(model, data, "block/center")[:3] * CONTROL_DT_S, atol=1e-12
    )


@pytest.mark.parametrize("name", OBJECT_TASKS)
def test_cube_starts_upright_and_at_rest(make_env, name: str) -> None:
    env = make_env(name)
    obs, _ = env.reset(seed=9)
    flat = obs["observation"]
    np.testing.assert_array_equal(flat[11:14], 0.0)
    np.testing.assert_array_equal(flat[14:20], 0.0)
    assert flat[5] == pytest.approx(0.425)


def test_blocked_fingers_stay_closed(make_env) -> None:
    env = make_env("Push")
    obs, _ = env.reset(seed=0)
    for command in [1.0] * 8 + [-1.0] * 4:
        obs, *_ = env.step(np.array([0.0, 0.0, 0.0, command], dtype=np.float32))
        np.testing.assert_allclose(obs["observation"][9:11], 0.0, atol=1e-4)


def test_position_controlled_fingers_open_and_close_within_their_range(make_env) -> None:
    env = make_env("PickAndPlace")
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs["observation"][9:11], 0.0, atol=1e-12)
    for _ in range(6):
        obs, *_ = env.step(np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32))
        left, right = obs["observation"][9:11]
        # Fetch's fingers travel 0 to 0.05 m, with a stiff limit (they peak at
        # ~0.0516 and settle at 0.05004).
        assert -1e-3 <= left <= 0.053 and -1e-3 <= right <= 0.053
        assert left == pytest.approx(right, abs=1e-6)
    assert obs["observation"][9] == pytest.approx(0.05, abs=5e-4)
    for _ in range(6):
        obs, *_ = env.step(np.array([0.0, 0.0, 0.0, -1.0], dtype=np.float32))
        assert obs["observation"][9:11].min() >= -3e-3
    np.testing.assert_allclose(obs["observation"][9:11], 0.0, atol=3e-3)


def test_observation_is_a_fresh_array_each_step(make_env) -> None:
    env = make_env("Push")
    first, _ = env.reset(seed=0)
    kept = first["observation"].copy()
    second, *_ = env.step(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32))
    assert second["observation"] is not first["observation"]
    np.testing.assert_array_equal(first["observation"], kept)
    assert not math.isclose(second["observation"][0], kept[0], abs_tol=1e-4)
