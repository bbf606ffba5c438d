"""The Gymnasium side: registration, env_checker, spaces, time limit, model facts."""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tasks

TASKS = ("Push", "PickAndPlace", "Reach")


def test_registered_ids() -> None:
    assert tasks.TASK_NAMES == TASKS
    for name in TASKS:
        env_spec = gym.registry[f"railbench/{name}-v0"]
        assert env_spec.max_episode_steps == 50
        assert tasks.gym_id(name) == f"railbench/{name}-v0"


@pytest.mark.parametrize("name", TASKS)
def test_env_checker_passes(make_env, name: str) -> None:
    env = make_env(name)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # Rendering needs a GL back-end; tests/tasks/test_render.py covers it.
        check_env(env.unwrapped, skip_render_check=True)
    # The goal spaces are unbounded on purpose (positions, as in Fetch); any
    # other complaint of the checker is a failure.
    complaints = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert complaints == []


@pytest.mark.parametrize("name", TASKS)
def test_spaces(make_env, name: str) -> None:
    env = make_env(name)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
    size = 10 if name == "Reach" else 25
    assert env.observation_space["observation"].shape == (size,)
    assert env.observation_space["achieved_goal"].shape == (3,)
    assert env.observation_space["desired_goal"].shape == (3,)


@pytest.mark.parametrize("name", TASKS)
def test_fifty_step_truncation_and_no_termination(make_env, name: str) -> None:
    env = make_env(name)
    assert env.spec.max_episode_steps == 50
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        env.reset(seed=seed)
        for step in range(1, 51):
            _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            assert terminated is False
            assert truncated is (step == 50)


def test_physics_and_scene_facts(make_env) -> None:
    """The numbers of docs/design.md section 2, read from the compiled model."""
    env = make_env("PickAndPlace")
    env.reset(seed=0)
    model, data = env.unwrapped.physics.model.ptr, env.unwrapped.physics.data.ptr
    spec = tasks.get_spec("PickAndPlace")
    assert model.opt.timestep == 0.002
    assert spec.n_substeps == 20 and spec.control_dt_s == pytest.approx(0.04)
    table = model.geom("table_top")
    table_centre = data.geom("table_top").xpos
    assert table_centre[2] + table.size[2] == pytest.approx(0.4)
    np.testing.assert_allclose(table_centre[:2], (1.3, 0.75))
    np.testing.assert_allclose(table.size[:2], (0.25, 0.35))
    cube = model.geom("block/geom")
    assert cube.type[0] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(cube.size, (0.025, 0.025, 0.025))
    assert model.body("block/body").mass[0] == pytest.approx(2.0)
    # composer's boundmass gives the free joint's frame body 1e-5 kg.
    assert model.body("block/").subtreemass[0] == pytest.approx(2.0, abs=1e-4)
    assert model.joint("block/").type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert model.nmocap == 1
    assert model.eq("gripper_weld").type[0] == mujoco.mjtEq.mjEQ_WELD


def test_gripper_blocked_on_push_and_actuated_on_pick_and_place(make_env) -> None:
    push = make_env("Push").unwrapped.physics.model.ptr
    pick = make_env("PickAndPlace").unwrapped.physics.model.ptr
    assert push.nu == 0
    joint_constraints = [i for i in range(push.neq) if push.eq_type[i] == mujoco.mjtEq.mjEQ_JOINT]
    assert len(joint_constraints) == 2
    assert pick.nu == 2
    np.testing.assert_allclose(pick.actuator_ctrlrange, [[0.0, 0.2], [0.0, 0.2]])
    for side in ("left", "right"):
        np.testing.assert_allclose(pick.joint(f"gripper/{side}_finger_joint").range, (0.0, 0.05))


def test_push_cube_rests_on_the_table(make_env) -> None:
    env = make_env("Push")
    obs, _ = env.reset(seed=1)
    start = obs["achieved_goal"].copy()
    for _ in range(50):
        obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    # Contact settles the cube by a fraction of a millimetre, no more; the
    # gripper holds its place under zero actions.
    np.testing.assert_allclose(obs["achieved_goal"], start, atol=5e-4)
    np.testing.assert_allclose(obs["observation"][0:3], tasks.get_spec("Push").initial_gripper_pos,
                               atol=1e-4)
