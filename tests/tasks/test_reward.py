"""Sparse reward and success: hand-made cases, batches, and consistency with step()."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.demonstrator import expert_policy
from tasks.task import goal_distance, sparse_reward

THRESHOLD_M = 0.05


@pytest.mark.parametrize(
    ("offset", "expected"),
    [
        ((0.0, 0.0, 0.0), 0.0),
        ((0.049, 0.0, 0.0), 0.0),
        ((0.0, 0.0, -0.0499), 0.0),
        ((0.051, 0.0, 0.0), -1.0),
        ((0.0, -0.0501, 0.0), -1.0),
        # sqrt(0.03^2 + 0.039^2) = 0.0492 -> hit; sqrt(0.03^2 + 0.041^2) = 0.0508 -> miss.
        ((0.03, 0.039, 0.0), 0.0),
        ((0.03, 0.041, 0.0), -1.0),
        # Each coordinate below 0.05, the distance above: sqrt(3) * 0.03 = 0.052.
        ((0.03, 0.03, 0.03), -1.0),
        ((1.0, 1.0, 1.0), -1.0),
    ],
)
def test_compute_reward_hand_made(make_env, offset, expected) -> None:
    env = make_env("Push")
    achieved = np.array([1.3, 0.75, 0.425])
    desired = achieved + np.array(offset)
    reward = env.unwrapped.compute_reward(achieved, desired, {})
    assert reward == expected
    assert np.asarray(reward).dtype == np.float32
    # The same through the pure function.
    assert sparse_reward(achieved, desired, THRESHOLD_M) == expected


def test_distance_exactly_at_the_threshold_counts_as_reached() -> None:
    # Fetch: reward = -(d > threshold); success = d < threshold. At d == 0.05
    # exactly the reward is 0 (0.05 = 0.0 + 0.05 in binary, so d is exact).
    achieved, desired = np.zeros(3), np.array([0.05, 0.0, 0.0])
    assert goal_distance(achieved, desired) == 0.05
    assert sparse_reward(achieved, desired, THRESHOLD_M) == 0.0


@pytest.mark.parametrize("name", ["Push", "PickAndPlace", "Reach"])
def test_compute_reward_is_vectorised(make_env, name: str) -> None:
    env = make_env(name)
    rng = np.random.default_rng(0)
    achieved = rng.uniform(1.2, 1.4, size=(1000, 3))
    desired = achieved + rng.normal(scale=0.04, size=(1000, 3))
    rewards = env.unwrapped.compute_reward(achieved, desired, [{}] * 1000)
    assert rewards.shape == (1000,) and rewards.dtype == np.float32
    expected = np.where(np.sqrt(((achieved - desired) ** 2).sum(axis=1)) > THRESHOLD_M, -1.0, 0.0)
    np.testing.assert_array_equal(rewards, expected)
    # Both outcomes occur, so the comparison means something.
    assert 0.1 < (rewards == 0.0).mean() < 0.9
    singles = [env.unwrapped.compute_reward(one_achieved, one_desired, {})
               for one_achieved, one_desired in zip(achieved, desired, strict=True)]
    np.testing.assert_array_equal(rewards, singles)
    # Any leading batch shape.
    grid = env.unwrapped.compute_reward(achieved.reshape(10, 100, 3), desired.reshape(10, 100, 3),
                                        None)
    assert grid.shape == (10, 100)
    np.testing.assert_array_equal(grid.ravel(), rewards)


@pytest.mark.parametrize("name", ["Push", "PickAndPlace", "Reach"])
def test_step_reward_and_success_agree_with_compute_reward(make_env, name: str) -> None:
    env = make_env(name)
    policy = expert_policy(name)
    outcomes = set()
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        distance = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
        assert info["is_success"] == (distance < THRESHOLD_M)
        truncated = False
        while not truncated:
            obs, reward, _, truncated, info = env.step(policy(obs))
            distance = np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
            assert isinstance(reward, float)
            assert reward == env.unwrapped.compute_reward(obs["achieved_goal"],
                                                          obs["desired_goal"], info)
            assert info["is_success"] == (distance < THRESHOLD_M)
            assert info["is_success"] == (reward == 0.0)
            outcomes.add(bool(info["is_success"]))
    # The demonstrator starts away from the goal and gets there: both branches ran.
    assert outcomes == {False, True}
