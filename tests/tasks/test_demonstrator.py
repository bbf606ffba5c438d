"""The scripted demonstrator: episode record shape and success rate.

The full 200-episode check is ``railbench demo-play``; 50 episodes a task keep
the suite fast while still catching a broken script (a 0.95 bar over 50
episodes fails anything that succeeds less than ~85% of the time, p < 0.01).
"""

from __future__ import annotations

import numpy as np
import pytest

from tasks.demonstrator import expert_policy, run_episode

EPISODES = 50


@pytest.mark.parametrize("name", ["Push", "PickAndPlace", "Reach"])
def test_expert_success_rate(make_env, name: str) -> None:
    env = make_env(name)
    policy = expert_policy(name)
    successes = [run_episode(env, policy, seed=seed)["success"] for seed in range(EPISODES)]
    assert np.mean(successes) >= 0.95


@pytest.mark.parametrize(("name", "size"), [("Push", 25), ("PickAndPlace", 25), ("Reach", 10)])
def test_episode_record(make_env, name: str, size: int) -> None:
    env = make_env(name)
    episode = run_episode(env, expert_policy(name), seed=3)
    assert episode["observations"].shape == (51, size)
    assert episode["achieved_goals"].shape == episode["desired_goals"].shape == (51, 3)
    assert episode["actions"].shape == (50, 4) and episode["actions"].dtype == np.float32
    assert np.abs(episode["actions"]).max() <= 1.0
    assert episode["rewards"].shape == (50,) and episode["rewards"].dtype == np.float32
    assert set(np.unique(episode["rewards"])) <= {-1.0, 0.0}
    np.testing.assert_array_equal(episode["step_success"], episode["rewards"] == 0.0)
    assert episode["success"] == bool(episode["step_success"][-1])
    # The goal is fixed within an episode; the record starts at the reset state.
    np.testing.assert_array_equal(episode["desired_goals"],
                                  episode["desired_goals"][:1].repeat(51, axis=0))
    first_obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(episode["observations"][0], first_obs["observation"])


def test_pick_and_place_expert_lifts_to_goals_in_the_air(make_env) -> None:
    """The expert must grasp, not push: on an in-air goal the cube ends up lifted."""
    env = make_env("PickAndPlace")
    policy = expert_policy("PickAndPlace")
    lifted_goals = 0
    for seed in range(20):
        episode = run_episode(env, policy, seed=seed)
        goal_z = episode["desired_goals"][0, 2]
        if goal_z > 0.425 + 0.1:
            lifted_goals += 1
            assert episode["achieved_goals"][-1, 2] > 0.425 + 0.05
    assert lifted_goals >= 3
