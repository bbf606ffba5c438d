"""Re-evaluating a run's kept policy (``railbench evaluate``): on the run's own test
episodes, where it gives the recorded success, or on another task of the same observation
layout (our Push policy on Gymnasium-Robotics ``FetchPush-v4``); optionally rendered.

The test episodes are the run's (:func:`benchmark.common.seeding.evaluation_seeds` of its
seed): the first ``episodes`` of them, by default as many as the run's evaluation at that
step played, so the numbers are the record's unless the task or the count differs.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import tasks
from benchmark.common.seeding import evaluation_seeds
from benchmark.core.evaluation import TestEpisodesSummary, run_test_episodes
from benchmark.core.policy import LoadedPolicy, PolicyFileError, load_policy
from benchmark.run.video import captioned, check_video_path, write_video

FINAL = "final"


@dataclasses.dataclass(frozen=True)
class Replay:
    """One re-evaluation of a kept policy."""

    run_dir: str
    label: str
    """The kept policy (``50k``, ``final``)."""
    env_steps: int
    """Training env steps of the policy."""
    trained_on: str
    task: str
    """The task it was evaluated on."""
    method: str
    demo_level: str | None
    seed: int
    summary: TestEpisodesSummary
    episodes: int
    recorded_success: float | None
    """The run's own evaluation at that step (None: another task or episode count)."""

    def describe(self) -> str:
        where = self.task if self.task == self.trained_on else \
            f"{self.task} (trained on {self.trained_on})"
        recorded = ("" if self.recorded_success is None
                    else f"; recorded {self.recorded_success:.2f}")
        return (f"{self.method} {self.demo_level or ''} seed {self.seed}, policy {self.label} "
                f"({self.env_steps} env steps) on {where}: success "
                f"{self.summary.success_rate:.2f} over {self.episodes} episodes{recorded}")


def write_replay(replay: Replay, out: Path | str) -> Path:
    """``replay`` and the provenance of this re-evaluation as JSON, written atomically."""
    from benchmark.common import provenance
    from benchmark.common.fileio import atomic_write_text

    document = {"replay": dataclasses.asdict(replay), "described": replay.describe(),
                "provenance": provenance.collect()}
    return atomic_write_text(out, json.dumps(document, indent=1, sort_keys=True) + "\n")


def _run_record(run_dir: Path) -> dict[str, Any]:
    path = run_dir / "run.json"
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run directory")
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir}: not a run directory (no run.json)")
    return json.loads(path.read_text())


def parse_at(text: str) -> str | int:
    """``--at``: ``final``, ``50k`` or ``50000`` (env steps)."""
    text = text.strip().lower()
    if text == FINAL:
        return FINAL
    try:
        return int(text[:-1]) * 1000 if text.endswith("k") else int(text)
    except ValueError:
        raise ValueError(f"--at: expected 'final', '<n>k' or env steps; got {text!r}") from None


def choose_policy(run_dir: Path, record: Mapping[str, Any], at: str | int = FINAL
                  ) -> dict[str, Any]:
    """The run.json entry of the kept policy at ``at`` (its label, or its env steps), with
    an error that lists what the run kept, or says why it kept none."""
    entries = list(record.get("policies", []))
    if not entries:
        why = record.get("policies_unavailable") or (
            "it was trained before runs kept policies (nothing is retrained for that)")
        raise PolicyFileError(f"{run_dir}: the run kept no policy: {why}")
    wanted = [e for e in entries if (e["label"] == FINAL if at == FINAL
                                     else e["label"] != FINAL and e["env_steps"] == at)]
    if not wanted:
        kept = ", ".join(f"{e['label']} ({e['env_steps']} env steps)" for e in entries)
        raise PolicyFileError(f"{run_dir}: no kept policy at {at}; the run kept {kept}")
    entry = wanted[-1]
    if not (run_dir / entry["file"]).is_file():
        raise PolicyFileError(
            f"{run_dir}: run.json lists policy {entry['label']} ({entry['file']}) but the "
            f"file is not here: the committed records keep seed 0's policies only; train "
            f"the run (railbench study run ... --no-reuse) to get it")
    return entry


def recorded_success(run_dir: Path, env_steps: int) -> tuple[float | None, int | None]:
    """The success the run recorded at ``env_steps`` and over how many test episodes
    (None, None where it has no evaluation there)."""
    from benchmark.run.directory import read_curve

    for record in read_curve(run_dir):
        if record.env_steps == env_steps:
            return record.success_rate, record.episodes
    return None, None


def play_frames(env: Any, policy: LoadedPolicy, seeds: Sequence[int], caption: str
                ) -> list[np.ndarray]:
    """Rendered frames of one episode per seed, each captioned with ``caption`` and the
    episode's outcome so far (the env must render ``rgb_array``)."""
    frames: list[np.ndarray] = []
    for number, seed in enumerate(seeds, 1):
        obs, info = env.reset(seed=int(seed))
        done, step = False, 0
        outcome = "..."
        frames.append(captioned(env.render(), f"{caption}\nepisode {number}: {outcome}"))
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            done, step = terminated or truncated, step + 1
            if done:
                outcome = "success" if info["is_success"] else "failure"
            frames.append(captioned(env.render(),
                                    f"{caption}\nepisode {number}: step {step} {outcome}"))
    return frames


def evaluate_run(run_dir: Path | str, at: str | int = FINAL, episodes: int | None = None,
                 task: str | None = None, video: Path | str | None = None,
                 video_episodes: int = 2) -> Replay:
    """Re-evaluate the kept policy ``at`` of ``run_dir`` (see module doc); with ``video``,
    also render ``video_episodes`` of its test episodes there (GIF or MP4)."""
    run_dir = Path(run_dir)
    record = _run_record(run_dir)
    spec = record["spec"]
    entry = choose_policy(run_dir, record, at)
    if video is not None:
        check_video_path(video)
    target = task or spec["task"]
    tasks.get_spec(target)
    policy = load_policy(run_dir / entry["file"], task=spec["task"], sha256=entry["sha256"])
    same_task = target == spec["task"]
    recorded, recorded_episodes = recorded_success(run_dir, int(entry["env_steps"]))
    count = episodes or recorded_episodes or int(spec.get("eval_episodes", 20))
    seeds = evaluation_seeds(int(spec["seed"]), count)
    env = tasks.make(target)
    policy.check_env(env, target)
    summary = run_test_episodes(env, policy, seeds)
    env.close()
    replay = Replay(str(run_dir), entry["label"], int(entry["env_steps"]), spec["task"], target,
                    spec["method"], spec.get("demo_level"), int(spec["seed"]), summary, count,
                    recorded if same_task and count == recorded_episodes else None)
    if video is not None:
        render_env = tasks.make(target, render_mode="rgb_array")
        caption = (f"{target} | {spec['method']} | demos {spec.get('demo_level') or '-'} | "
                   f"{entry['env_steps']:,} env steps | success "
                   f"{summary.success_rate:.2f} ({count} ep.)")
        frames = play_frames(render_env, policy, seeds[:video_episodes], caption)
        render_env.close()
        write_video(video, frames)
    return replay
