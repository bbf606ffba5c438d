"""The methods run on any goal env of the Gymnasium convention, e.g. Gymnasium-Robotics Fetch.

Skipped where gymnasium-robotics is not installed (``pip install -e ".[fetch]"``).
"""

from __future__ import annotations

import gymnasium as gym
import pytest

from benchmark.evaluation import EvaluationConfig
from benchmark.methods.rail import RAILConfig
from benchmark.methods.registry import get_method
from tasks.demonstrator import expert_policy, run_episode

gymnasium_robotics = pytest.importorskip("gymnasium_robotics")
gym.register_envs(gymnasium_robotics)

SMALL = {"hidden_sizes": (32,), "batch_size": 16, "updates_per_cycle": 2}


@pytest.mark.parametrize("method", ["ddpg-her", "rail"])
def test_methods_train_on_fetch_push(method: str) -> None:
    env = gym.make("FetchPush-v4")
    demos = None
    config = get_method(method).config_type(**SMALL)
    if method == "rail":
        assert isinstance(config, RAILConfig)
        policy = expert_policy("Push")  # reads only the Dict observation: works on Fetch too
        demos = [run_episode(env, policy, seed=i) for i in range(2)]
    env.close()
    records = get_method(method).train(
        lambda: gym.make("FetchPush-v4"), demos, 200, 0, config,
        evaluation=EvaluationConfig(every_env_steps=100, episodes=2))
    assert [r.env_steps for r in records] == [0, 100, 200]
    assert all(0.0 <= r.success_rate <= 1.0 for r in records)
    assert records[-1].diagnostics["updates"] == 4
