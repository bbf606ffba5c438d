"""Same seed and actions -> bitwise the same episode; another seed -> another episode."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.demonstrator import expert_policy, run_episode

TASKS = ("Push", "PickAndPlace", "Reach")


def _rollout(env, seed: int, actions: np.ndarray) -> dict[str, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    steps = [obs]
    rewards = []
    for action in actions:
        obs, reward, *_ = env.step(action)
        steps.append(obs)
        rewards.append(reward)
    return {
        **{key: np.array([step[key] for step in steps]) for key in steps[0]},
        "rewards": np.array(rewards),
    }


def _assert_bitwise_equal(first: dict, second: dict) -> None:
    assert first.keys() == second.keys()
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key)


@pytest.mark.parametrize("name", TASKS)
def test_same_seed_same_actions_is_bitwise_identical(make_env, name: str) -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, size=(50, 4)).astype(np.float32)
    first = _rollout(make_env(name), 11, actions)
    second = _rollout(make_env(name), 11, actions)
    _assert_bitwise_equal(first, second)
    # The random actions moved the gripper: the comparison covers a real trajectory.
    assert np.ptp(first["observation"][:, 0]) > 0.05


@pytest.mark.parametrize("name", TASKS)
def test_reset_clears_the_previous_episode(make_env, name: str) -> None:
    """One env replays an episode exactly after other episodes ran in it."""
    env = make_env(name)
    actions = np.random.default_rng(1).uniform(-1, 1, size=(20, 4)).astype(np.float32)
    first = _rollout(env, 3, actions)
    _rollout(env, 4, actions[::-1])
    second = _rollout(env, 3, actions)
    _assert_bitwise_equal(first, second)


@pytest.mark.parametrize("name", TASKS)
def test_demonstrator_episode_is_reproducible(make_env, name: str) -> None:
    policy = expert_policy(name)
    first = run_episode(make_env(name), policy, seed=21)
    second = run_episode(make_env(name), policy, seed=21)
    assert first.keys() == second.keys()
    for key, value in first.items():
        np.testing.assert_array_equal(value, second[key], err_msg=key)


@pytest.mark.parametrize("name", TASKS)
def test_different_seeds_give_different_episodes(make_env, name: str) -> None:
    env = make_env(name)
    actions = np.zeros((5, 4), dtype=np.float32)
    first = _rollout(env, 0, actions)
    second = _rollout(env, 1, actions)
    assert not np.array_equal(first["desired_goal"][0], second["desired_goal"][0])
    if name != "Reach":
        assert not np.array_equal(first["achieved_goal"][0], second["achieved_goal"][0])


def test_unseeded_reset_continues_the_seeded_stream(make_env) -> None:
    env = make_env("Push")
    seeded, _ = env.reset(seed=5)
    following, _ = env.reset()
    assert not np.array_equal(seeded["desired_goal"], following["desired_goal"])
    # ... and that continuation is itself reproducible.
    other = make_env("Push")
    other.reset(seed=5)
    again, _ = other.reset()
    np.testing.assert_array_equal(following["desired_goal"], again["desired_goal"])
