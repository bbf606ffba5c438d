"""The task as a dm_control composer environment (tasks.make_composer_env)."""

from __future__ import annotations

import dm_env
import mujoco
import numpy as np
import pytest

import tasks

ENTITY_OBSERVABLES = {
    "gripper/grip_position": (3,),
    "gripper/grip_velocity": (3,),
    "gripper/finger_positions": (2,),
    "gripper/finger_velocities": (2,),
}
BLOCK_OBSERVABLES = {"block/position": (3,), "block/orientation_quat": (4,)}


@pytest.mark.parametrize("name", ["Push", "PickAndPlace", "Reach"])
def test_reset_step_and_observables(name: str) -> None:
    env = tasks.make_composer_env(name, seed=0)
    size = 10 if name == "Reach" else 25
    expected = {"observation": (size,), "achieved_goal": (3,), "desired_goal": (3,),
                **ENTITY_OBSERVABLES, **(BLOCK_OBSERVABLES if name != "Reach" else {})}
    timestep = env.reset()
    assert timestep.step_type == dm_env.StepType.FIRST
    assert {key: value.shape for key, value in timestep.observation.items()} == expected
    spec = env.action_spec()
    assert spec.shape == (4,)
    np.testing.assert_array_equal(spec.minimum, -1.0)
    np.testing.assert_array_equal(spec.maximum, 1.0)
    rng = np.random.default_rng(0)
    for step in range(1, 51):
        timestep = env.step(rng.uniform(-1, 1, 4))
        obs = timestep.observation
        flat = obs["observation"]
        assert timestep.step_type == (dm_env.StepType.LAST if step == 50 else dm_env.StepType.MID)
        assert timestep.discount == 1.0
        distance = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
        assert timestep.reward == (0.0 if distance <= 0.05 else -1.0)
        # The entity observables (read by composer from MuJoCo) agree with the
        # task's flat vector (read from qpos/qvel).
        np.testing.assert_allclose(obs["gripper/grip_position"], flat[0:3], atol=1e-10)
        fingers = flat[3:5] if name == "Reach" else flat[9:11]
        np.testing.assert_allclose(obs["gripper/finger_positions"], fingers, atol=1e-12)
        grip_velocity = flat[5:8] if name == "Reach" else flat[20:23]
        np.testing.assert_allclose(obs["gripper/grip_velocity"] * 0.04, grip_velocity, atol=1e-12)
        if name == "Reach":
            np.testing.assert_array_equal(obs["achieved_goal"], flat[0:3])
        else:
            np.testing.assert_allclose(obs["block/position"], flat[3:6], atol=1e-10)
            np.testing.assert_array_equal(obs["achieved_goal"], flat[3:6])
    assert env.step(np.zeros(4)).step_type == dm_env.StepType.FIRST  # auto-reset after LAST


def test_seeded_composer_env_is_reproducible() -> None:
    goals = []
    for _ in range(2):
        env = tasks.make_composer_env("PickAndPlace", seed=42)
        goals.append([env.reset().observation["desired_goal"] for _ in range(3)])
    np.testing.assert_array_equal(goals[0], goals[1])
    assert not np.array_equal(goals[0][0], goals[0][1])


def test_composer_env_refuses_bad_actions() -> None:
    env = tasks.make_composer_env("Push", seed=0)
    env.reset()
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0, 0.0, 0.0]))


def test_composer_and_gymnasium_dynamics_agree() -> None:
    """Started from the same state, both step paths integrate the same physics
    (composer's legacy step must not apply the new mocap target a substep late)."""
    composer_env = tasks.make_composer_env("PickAndPlace", seed=0)
    composer_env.reset()
    gym_env = tasks.make("PickAndPlace")
    gym_env.reset(seed=0)
    source = composer_env.physics.data.ptr
    model, target = gym_env.unwrapped.physics.model.ptr, gym_env.unwrapped.physics.data.ptr
    target.qpos[:] = source.qpos
    target.qvel[:] = source.qvel
    mujoco.mj_forward(model, target)
    rng = np.random.default_rng(5)
    for _ in range(20):
        action = rng.uniform(-1, 1, 4)
        composer_obs = composer_env.step(action).observation["observation"]
        gym_obs = gym_env.step(action)[0]["observation"]
        np.testing.assert_allclose(gym_obs, composer_obs, atol=1e-8)
    gym_env.close()
