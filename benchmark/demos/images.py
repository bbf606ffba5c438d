"""Rendering a demonstrator episode to a PNG strip (used for the README images)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import tasks
from benchmark.common.fileio import atomic_output
from tasks.demonstrator import expert_policy


def render_episode_strip(task: str, path: Path, seed: int = 3,
                         frame_steps: tuple[int, ...] = (0, 12, 50)) -> Path:
    """Render the scripted expert's episode at the given steps, side by side."""
    from PIL import Image

    env = tasks.make(task, render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=seed)
        policy = expert_policy(task)
        frames = [env.render()] if 0 in frame_steps else []
        for step in range(1, env.spec.max_episode_steps + 1):
            obs, *_ = env.step(policy(obs))
            if step in frame_steps:
                frames.append(env.render())
    finally:
        env.close()
    with atomic_output(path) as tmp:
        Image.fromarray(np.concatenate(frames, axis=1)).save(tmp)
    return path


if __name__ == "__main__":
    for name in ("Push", "PickAndPlace"):
        print(render_episode_strip(name, Path("docs") / f"{name.lower()}.png"))
