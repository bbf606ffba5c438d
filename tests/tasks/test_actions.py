"""Actions: what they do to the mocap target, clipping, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

import tasks
from tasks.demonstrator import expert_policy
from tasks.gym_adapter import GoalEnv
from tasks.task import validate_action

TASKS = ("Push", "PickAndPlace", "Reach")


@pytest.mark.parametrize("name", TASKS)
def test_mocap_target_is_grip_plus_five_centimetres_times_action(make_env, name: str) -> None:
    env = make_env(name)
    data = env.unwrapped.physics.data.ptr
    obs, _ = env.reset(seed=0)
    for action in ([1.0, 0.0, 0.0, 0.0], [0.2, -0.6, 0.4, 1.0], [0.0, 0.0, -1.0, -1.0]):
        grip_before = obs["observation"][0:3].copy()
        obs, *_ = env.step(np.array(action, dtype=np.float32))
        np.testing.assert_allclose(data.mocap_pos[0], grip_before + 0.05 * np.array(action[:3]),
                                   atol=1e-7)  # float32 action
        np.testing.assert_allclose(data.mocap_quat[0], [1.0, 0.0, 0.0, 0.0], atol=0)


def test_gripper_follows_the_action_direction(make_env) -> None:
    env = make_env("Reach")
    obs, _ = env.reset(seed=0)
    start = obs["observation"][0:3].copy()
    for _ in range(10):
        obs, *_ = env.step(np.array([0.0, 1.0, 0.0, 0.0], dtype=np.float32))
    moved = obs["observation"][0:3] - start
    # At most 5 cm a step, and most of it in 10 steps (the weld lags a little).
    assert 0.3 < moved[1] <= 0.5
    np.testing.assert_allclose(moved[[0, 2]], 0.0, atol=1e-3)


@pytest.mark.parametrize("name", ["Push", "PickAndPlace"])
def test_actions_outside_the_box_are_clipped(make_env, name: str) -> None:
    rng = np.random.default_rng(3)
    big_actions = 5.0 * rng.uniform(-1, 1, size=(20, 4))
    envs = make_env(name), make_env(name)
    obs_big, _ = envs[0].reset(seed=2)
    obs_clipped, _ = envs[1].reset(seed=2)
    for action in big_actions:
        obs_big, *_ = envs[0].step(action)
        obs_clipped, *_ = envs[1].step(np.clip(action, -1.0, 1.0))
        for key in obs_big:
            np.testing.assert_array_equal(obs_big[key], obs_clipped[key])


def test_actions_inside_the_box_are_not_saturated(make_env) -> None:
    envs = make_env("PickAndPlace"), make_env("PickAndPlace")
    for env in envs:
        env.reset(seed=2)
    half, _, _, _, _ = envs[0].step(np.full(4, 0.5, dtype=np.float32))
    full, _, _, _, _ = envs[1].step(np.ones(4, dtype=np.float32))
    assert full["observation"][0] - half["observation"][0] > 0.005


def test_validate_action() -> None:
    np.testing.assert_array_equal(validate_action([2.0, -3.0, 0.5, -0.25]), [1.0, -1.0, 0.5, -0.25])
    assert validate_action(np.zeros(4, dtype=np.float32)).dtype == np.float64


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros(3), r"shape \(4,\).*got shape \(3,\)"),
        (np.zeros(5), r"shape \(4,\).*got shape \(5,\)"),
        (np.zeros((1, 4)), r"shape \(4,\).*got shape \(1, 4\)"),
        (np.float32(0.0), r"shape \(4,\).*got shape \(\)"),
        (np.array([0.0, np.nan, 0.0, 0.0]), "finite"),
        (np.array([np.inf, 0.0, 0.0, 0.0]), "finite"),
        (np.array([0.0, 0.0, 0.0, -np.inf]), "finite"),
    ],
)
@pytest.mark.parametrize("name", ["Push", "PickAndPlace"])
def test_bad_actions_raise_and_leave_the_state_alone(make_env, name, action, message) -> None:
    env = make_env(name)
    data = env.unwrapped.physics.data.ptr
    env.reset(seed=0)
    env.step(np.array([0.3, 0.3, 0.0, 1.0], dtype=np.float32))
    state = (data.time, data.qpos.copy(), data.qvel.copy(), data.mocap_pos.copy(),
             data.ctrl.copy())
    with pytest.raises(ValueError, match=message):
        env.step(action)
    with pytest.raises(ValueError, match=message):
        env.unwrapped.step(action)
    assert data.time == state[0]
    for before, after in zip(state[1:], (data.qpos, data.qvel, data.mocap_pos, data.ctrl),
                             strict=True):
        np.testing.assert_array_equal(before, after)


def test_list_action_is_accepted(make_env) -> None:
    env = make_env("Reach")
    env.reset(seed=0)
    obs, *_ = env.step([0.0, 0.0, 0.0, 0.0])
    assert obs["observation"].shape == (10,)


@pytest.mark.parametrize(
    "call",
    [tasks.make, tasks.get_spec, tasks.gym_id, tasks.make_composer_env, expert_policy],
    ids=["make", "get_spec", "gym_id", "make_composer_env", "expert_policy"],
)
def test_unknown_task_lists_the_known_ones(call) -> None:
    with pytest.raises(ValueError, match="unknown task 'Pusj'") as error:
        call("Pusj")
    for known in ("Push", "PickAndPlace", "Reach"):
        assert known in str(error.value)


def test_bad_render_mode_is_refused() -> None:
    # (gymnasium.make would wrap an rgb_array env for "human"; the env itself refuses.)
    with pytest.raises(ValueError, match="render_mode"):
        GoalEnv(task="Push", render_mode="human")
