"""Running the scripted demonstrator over many episodes and summarising it."""

from __future__ import annotations

import dataclasses

import numpy as np
from tqdm.auto import tqdm

import tasks
from tasks.demonstrator import expert_policy, run_episode


@dataclasses.dataclass(frozen=True)
class PlaybackSummary:
    """What the demonstrator achieved over a run of episodes."""

    task: str
    episodes: int
    successes: int
    mean_return: float

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes


def play_demonstrator(task: str, episodes: int = 100, seed: int = 0,
                      progress: bool = True) -> PlaybackSummary:
    """Run the scripted expert on episodes seeded ``seed, seed + 1, ...``."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1; got {episodes}")
    env = tasks.make(task)
    policy = expert_policy(task)
    successes, returns = 0, []
    for episode in tqdm(range(episodes), desc=f"{task} demonstrator", disable=not progress):
        rollout = run_episode(env, policy, seed=seed + episode)
        successes += int(rollout["success"])
        returns.append(float(rollout["rewards"].sum()))
    env.close()
    return PlaybackSummary(task, episodes, successes, float(np.mean(returns)))
