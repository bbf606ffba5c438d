"""Where the cube starts and where the goal is (tasks.initializers), and env.reset."""

from __future__ import annotations

import numpy as np
import pytest

import tasks
from tasks import initializers
from tasks.spec import OBJECT_REST_Z, PICK_AND_PLACE, PUSH, REACH

GOAL_Z = 0.425
"""Table top 0.4 + cube half-size 0.025 (docs/design.md section 2)."""


class ScriptedSource:
    """A random state that returns scripted draws and records what was asked for."""

    def __init__(self, draws: list) -> None:
        self._draws = list(draws)
        self.calls: list[tuple] = []

    def uniform(self, low: float = 0.0, high: float = 1.0,
                size: int | None = None) -> np.ndarray | float:
        self.calls.append((low, high, size))
        draw = self._draws.pop(0)
        if size is not None:
            assert np.shape(draw) == (size,)
        return np.asarray(draw, dtype=np.float64) if size is not None else float(draw)


def test_object_start_redraws_until_far_enough_from_the_gripper() -> None:
    # (0.05, 0.05) is 0.0707 m from the gripper: rejected; (0.1, -0.02): 0.102 m, kept.
    source = ScriptedSource([[0.05, 0.05], [0.09, 0.0], [0.1, -0.02]])
    xy = initializers.sample_object_start_xy(PUSH, source)
    np.testing.assert_allclose(xy, (1.3631 + 0.1, 0.7491 - 0.02), atol=1e-12)
    assert source.calls == [(-0.15, 0.15, 2)] * 3


def test_push_goal_is_on_the_table() -> None:
    source = ScriptedSource([[0.1, -0.1, 0.05]])
    goal = initializers.sample_goal(PUSH, source)
    np.testing.assert_allclose(goal, (1.4631, 0.6491, GOAL_Z), atol=1e-12)
    assert source.calls == [(-0.15, 0.15, 3)]  # no coin flip on Push


@pytest.mark.parametrize(
    ("coin", "lift", "expected_z"),
    [(0.3, 0.2, GOAL_Z + 0.2), (0.49, 0.45, GOAL_Z + 0.45), (0.5, None, GOAL_Z),
     (0.9, None, GOAL_Z)],
)
def test_pick_and_place_goal_is_lifted_when_the_coin_says_so(coin, lift, expected_z) -> None:
    draws = [[-0.02, 0.03, 0.1], coin] + ([lift] if lift is not None else [])
    source = ScriptedSource(draws)
    goal = initializers.sample_goal(PICK_AND_PLACE, source)
    np.testing.assert_allclose(goal, (1.3419 - 0.02, 0.7491 + 0.03, expected_z), atol=1e-12)
    if lift is not None:
        assert source.calls[-1] == (0.0, 0.45, None)


def test_reach_goal_keeps_its_sampled_height() -> None:
    source = ScriptedSource([[0.1, 0.0, -0.12]])
    goal = initializers.sample_goal(REACH, source)
    np.testing.assert_allclose(goal, (1.4419, 0.7491, 0.5347 - 0.12), atol=1e-12)


def test_object_start_distribution() -> None:
    rng = np.random.default_rng(123)
    gripper_xy = np.asarray(PUSH.initial_gripper_pos[:2])
    offsets = np.array([initializers.sample_object_start_xy(PUSH, rng) for _ in range(3000)])
    offsets -= gripper_xy
    assert np.abs(offsets).max() <= 0.15
    assert np.linalg.norm(offsets, axis=1).min() >= 0.1
    # The whole square minus the disc is covered, corners included.
    assert offsets.min(axis=0) == pytest.approx([-0.15, -0.15], abs=0.005)
    assert offsets.max(axis=0) == pytest.approx([0.15, 0.15], abs=0.005)
    assert (np.abs(offsets) > 0.14).all(axis=1).any()
    assert np.linalg.norm(offsets, axis=1).min() < 0.102
    # Symmetric around the gripper.
    np.testing.assert_allclose(offsets.mean(axis=0), 0.0, atol=0.01)


@pytest.mark.parametrize("spec", [PUSH, PICK_AND_PLACE, REACH], ids=lambda s: s.name)
def test_goal_xy_distribution(spec) -> None:
    rng = np.random.default_rng(7)
    goals = np.array([initializers.sample_goal(spec, rng) for _ in range(3000)])
    offsets = goals[:, :2] - np.asarray(spec.initial_gripper_pos[:2])
    assert np.abs(offsets).max() <= 0.15
    assert offsets.min(axis=0) == pytest.approx([-0.15, -0.15], abs=0.005)
    assert offsets.max(axis=0) == pytest.approx([0.15, 0.15], abs=0.005)


def test_push_goal_heights() -> None:
    rng = np.random.default_rng(8)
    goals = np.array([initializers.sample_goal(PUSH, rng) for _ in range(500)])
    np.testing.assert_allclose(goals[:, 2], GOAL_Z, atol=1e-12)
    assert abs(OBJECT_REST_Z - GOAL_Z) < 1e-12


def test_pick_and_place_half_of_the_goals_are_in_the_air() -> None:
    rng = np.random.default_rng(9)
    n_goals = 4000
    heights = np.array([initializers.sample_goal(PICK_AND_PLACE, rng)[2] for _ in range(n_goals)])
    lifts = heights - OBJECT_REST_Z
    assert lifts.min() >= 0.0 and lifts.max() <= 0.45
    in_air = lifts > 0.0
    # Binomial(4000, 0.5): sd = 0.0079; 0.04 is five sd (and the seed is fixed).
    assert in_air.mean() == pytest.approx(0.5, abs=0.04)
    # Lifts are U(0, 0.45): mean 0.225, range covered.
    assert lifts[in_air].mean() == pytest.approx(0.225, abs=0.015)
    assert lifts[in_air].max() > 0.44 and lifts[in_air].min() < 0.01


def test_reach_goal_is_a_cube_around_the_gripper() -> None:
    rng = np.random.default_rng(10)
    goals = np.array([initializers.sample_goal(REACH, rng) for _ in range(3000)])
    offsets = goals - np.asarray(REACH.initial_gripper_pos)
    assert np.abs(offsets).max() <= 0.15
    assert offsets.min(axis=0) == pytest.approx([-0.15] * 3, abs=0.005)
    assert offsets.max(axis=0) == pytest.approx([0.15] * 3, abs=0.005)


def _reset_many(name: str, seeds: range) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    env = tasks.make(name)
    grips, cubes, goals = [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        grips.append(obs["observation"][0:3])
        cubes.append(obs["achieved_goal"])
        goals.append(obs["desired_goal"])
    env.close()
    return np.array(grips), np.array(cubes), np.array(goals)


@pytest.mark.parametrize("name", ["Push", "PickAndPlace"])
def test_reset_places_cube_and_goal_by_the_spec(name: str) -> None:
    spec = tasks.get_spec(name)
    grips, cubes, goals = _reset_many(name, range(300))
    gripper = np.asarray(spec.initial_gripper_pos)
    np.testing.assert_allclose(grips, np.broadcast_to(gripper, grips.shape), atol=1e-12)
    cube_offsets = cubes[:, :2] - gripper[:2]
    assert np.abs(cube_offsets).max() <= 0.15
    assert np.linalg.norm(cube_offsets, axis=1).min() >= 0.1
    np.testing.assert_allclose(cubes[:, 2], GOAL_Z, atol=1e-12)
    goal_offsets = goals[:, :2] - gripper[:2]
    assert np.abs(goal_offsets).max() <= 0.15
    assert np.abs(goal_offsets).max() > 0.14
    lifts = goals[:, 2] - OBJECT_REST_Z
    assert lifts.min() >= -1e-12 and lifts.max() <= 0.45
    in_air = (lifts > 1e-12).mean()
    if name == "Push":
        assert in_air == 0.0
    else:
        # Binomial(300, 0.5): sd = 0.029; 0.15 is five sd (the seeds are fixed).
        assert in_air == pytest.approx(0.5, abs=0.15)
    # Every seed gives its own episode.
    assert len(np.unique(cubes[:, 0])) == len(cubes)
    assert len(np.unique(goals[:, 0])) == len(goals)


def test_reset_reach_goal_around_the_gripper() -> None:
    grips, achieved, goals = _reset_many("Reach", range(300))
    gripper = np.asarray(REACH.initial_gripper_pos)
    np.testing.assert_allclose(achieved, grips, atol=0)
    offsets = goals - gripper
    assert np.abs(offsets).max() <= 0.15
    assert (offsets.max(axis=0) > 0.13).all() and (offsets.min(axis=0) < -0.13).all()
