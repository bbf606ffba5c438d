"""The showcase grid: several methods' kept policies side by side, one captioned GIF per
task (a row per method, a column per kept policy, e.g. 50k env steps and the end), plus a
still frame of it for a README.

Every tile plays the same test episode (the first of the runs' evaluation seeds, the same
for every run of a seed) with its policy, so the rows differ only by what was learned;
each caption gives the method, the policy's env steps and the success its run recorded
there. Reads a study directory whose runs kept their policies (``ablations/showcase.toml``)::

    MUJOCO_GL=egl python -m benchmark.run.showcase results/studies/showcase --out paper/showcase
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

import tasks
from benchmark.common.fileio import atomic_output
from benchmark.common.seeding import evaluation_seeds
from benchmark.core.policy import load_policy
from benchmark.run.replay import FINAL, choose_policy, parse_at, recorded_success
from benchmark.run.video import captioned, tile, write_video

DEFAULT_AT: tuple[str | int, ...] = (50_000, FINAL)
DEFAULT_TILE = 200
"""Pixels of a tile's side (frames are rendered at the env's size, then scaled down)."""
STILL_STEP = 30
"""The episode step whose grid frame is saved as the still image."""


@dataclasses.dataclass(frozen=True)
class Tile:
    """One method's policy at one kept step: where it lives and what its run recorded."""

    method: str
    run_dir: Path
    label: str
    env_steps: int
    success: float | None
    episodes: int | None


def _study_runs(study_dir: Path) -> list[tuple[dict, Path]]:
    index = study_dir / "study.json"
    if not index.is_file():
        raise FileNotFoundError(f"{study_dir}: not a study directory (no study.json)")
    runs = json.loads(index.read_text())["runs"]
    found = []
    for run in runs:
        directory = study_dir / run["directory"]
        if (directory / "run.json").is_file():
            found.append((json.loads((directory / "run.json").read_text()), directory))
    return found


def plan_tiles(study_dir: Path | str, task: str, at: Sequence[str | int] = DEFAULT_AT,
               seed: int = 0) -> list[list[Tile]]:
    """Rows of tiles (a row per method of ``task`` at ``seed``, in the study's order)."""
    study_dir = Path(study_dir)
    rows = []
    for record, directory in _study_runs(study_dir):
        spec = record["spec"]
        if spec["task"] != task or int(spec["seed"]) != seed:
            continue
        row = []
        for wanted in at:
            entry = choose_policy(directory, record, wanted)
            success, episodes = recorded_success(directory, int(entry["env_steps"]))
            row.append(Tile(spec["method"], directory, entry["label"],
                            int(entry["env_steps"]), success, episodes))
        rows.append(row)
    if not rows:
        raise ValueError(f"{study_dir}: no run of task {task!r} at seed {seed}")
    return rows


def _tile_frames(item: Tile, env, episode_seed: int, size: int) -> list[np.ndarray]:
    policy = load_policy(item.run_dir / f"policies/{item.label}.pt",
                         task=json.loads((item.run_dir / "run.json").read_text())["spec"]["task"])
    obs, info = env.reset(seed=int(episode_seed))
    steps = f"{item.env_steps // 1000}k" if item.env_steps % 1000 == 0 else str(item.env_steps)
    recorded = (f"success {item.success:.2f} ({item.episodes} ep.)"
                if item.success is not None else "success not recorded")
    head = f"{item.method} @ {steps} env steps\n{recorded}"
    frames, done, step, outcome = [], False, 0, ""
    while True:
        image = Image.fromarray(env.render()).resize((size, size), Image.BILINEAR)
        frames.append(captioned(np.asarray(image), f"{head}  t={step} {outcome}"))
        if done:
            return frames
        obs, _, terminated, truncated, info = env.step(policy(obs))
        done, step = terminated or truncated, step + 1
        if done:
            outcome = "solved" if info["is_success"] else "failed"


def render_grid(study_dir: Path | str, task: str, out: Path | str,
                at: Sequence[str | int] = DEFAULT_AT, seed: int = 0,
                size: int = DEFAULT_TILE) -> tuple[Path, Path]:
    """The grid GIF of ``task`` at ``out`` and its still frame (``out`` as .png)."""
    rows = plan_tiles(study_dir, task, at, seed)
    env = tasks.make(task, render_mode="rgb_array")
    episode_seed = evaluation_seeds(seed, 1)[0]
    frames = [[_tile_frames(item, env, episode_seed, size) for item in row] for row in rows]
    env.close()
    length = max(len(f) for row in frames for f in row)
    # A tile whose episode ended early holds its last frame.
    grid = [tile([[f[min(t, len(f) - 1)] for f in row] for row in frames])
            for t in range(length)]
    video = write_video(out, grid, fps=10)
    still = Path(out).with_suffix(".png")
    with atomic_output(still) as temporary:
        Image.fromarray(grid[min(STILL_STEP, length - 1)]).save(temporary, format="PNG")
    return video, still


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    parser.add_argument("study", type=Path, help="a study directory whose runs kept policies")
    parser.add_argument("--out", type=Path, default=Path("runs/showcase"),
                        help="folder for <task>.gif and <task>.png (default: runs/showcase; "
                             "the committed one: paper/showcase)")
    parser.add_argument("--at", nargs="+", default=["50k", FINAL],
                        help="the kept policies, one column each (default: 50k final)")
    parser.add_argument("--seed", type=int, default=0, help="the runs' seed (default: 0)")
    parser.add_argument("--size", type=int, default=DEFAULT_TILE, help="tile side, pixels")
    parser.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                        help="render only these tasks' grids (default: every task the "
                             "study's runs are on)")
    args = parser.parse_args(argv)
    at = [parse_at(text) for text in args.at]
    present = {record["spec"]["task"] for record, _ in _study_runs(args.study)}
    if args.tasks is not None:
        missing = sorted(set(args.tasks) - present)
        if missing:
            parser.error(f"--tasks: no runs of {', '.join(missing)} in {args.study} (it has "
                         f"{', '.join(sorted(present)) or 'none'})")
        present = set(args.tasks)
    names = sorted(present, key=lambda name: list(tasks.task_names()).index(name))
    for task in names:
        for path in render_grid(args.study, task, args.out / f"{task}.gif", at, args.seed,
                                args.size):
            print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
