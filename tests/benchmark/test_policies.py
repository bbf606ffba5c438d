"""Kept policies: every kind of test policy is saved at the steps asked for and at the end,
listed with its checksum in run.json, loads with ``weights_only=True``, plays the recorded
test episodes action for action (the same success, return and final distance), and is
refused where it cannot act: another task, another observation layout, a changed file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import tasks
from benchmark.common.seeding import evaluation_seeds
from benchmark.core.evaluation import run_test_episodes
from benchmark.core.policy import PolicyFileError, file_sha256, load_policy
from benchmark.run import train as run_train
from benchmark.run.directory import PROGRESS_FILE, read_curve, read_progress
from benchmark.run.spec import RunSpec
from benchmark.run.train import train_run

TINY_DDPG = {"hidden_sizes": (8,), "batch_size": 8, "updates_per_cycle": 1}
TINY_GAIL = {"hidden_sizes": (16,), "num_envs": 2, "episodes_per_env": 1, "update_epochs": 1,
             "minibatch_size": 100, "discriminator_updates_per_rollout": 1,
             "discriminator": {"hidden_sizes": (16,), "batch_size": 16}}
SPECS = {
    # ddpg-her: the DDPG actor acting through numpy; 3 evaluations (0, 100, 200).
    "ddpg-her": dict(method="ddpg-her", task="Reach", budget_env_steps=200,
                     config_overrides=TINY_DDPG),
    # gail: the Gaussian mean in torch, clipped.
    "gail": dict(method="gail", task="Push", budget_env_steps=200, demo_level="expert",
                 demo_episodes=2, config_overrides=TINY_GAIL),
    # bc: the torch actor, one evaluation at env step 0, which is its final one.
    "bc": dict(method="bc", task="Push", budget_env_steps=0, demo_level="expert",
               demo_episodes=4, config_overrides={"hidden_sizes": (8,), "max_epochs": 2}),
}


def _train(tmp_path: Path, monkeypatch, name: str, keep=(100,)) -> tuple[RunSpec, Path]:
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    spec = RunSpec(seed=3, eval_every_env_steps=100, eval_episodes=4, **SPECS[name])
    directory = tmp_path / name
    train_run(spec, directory, progress=False, keep_policies_at=keep)
    return spec, directory


@pytest.mark.parametrize("name", sorted(SPECS))
def test_a_kept_policy_replays_its_recorded_evaluation(tmp_path, monkeypatch, name) -> None:
    spec, directory = _train(tmp_path, monkeypatch, name)
    record = json.loads((directory / "run.json").read_text())
    kept = {entry["label"]: entry for entry in record["policies"]}
    expected = {"100", "final"} if spec.budget_env_steps else {"final"}
    assert set(kept) == expected
    curve = {r.env_steps: r for r in read_curve(directory)}
    for entry in kept.values():
        path = directory / entry["file"]
        assert entry["sha256"] == file_sha256(path) and entry["bytes"] == path.stat().st_size
        policy = load_policy(path, task=spec.task, sha256=entry["sha256"])
        assert (policy.method, policy.env_steps) == (spec.method, entry["env_steps"])
        env = tasks.make(spec.task)
        policy.check_env(env, spec.task)
        replay = run_test_episodes(env, policy, evaluation_seeds(spec.seed, 4))
        recorded = curve[entry["env_steps"]]
        # Action for action: the mean final distance of four episodes is equal to the bit.
        assert (replay.success_rate, replay.mean_return, replay.mean_final_distance) == (
            recorded.success_rate, recorded.mean_return, recorded.mean_final_distance)


def test_policies_are_not_part_of_the_run_identity() -> None:
    spec = RunSpec(seed=3, eval_every_env_steps=100, eval_episodes=4, **SPECS["ddpg-her"])
    assert "keep_policies_at" not in spec.to_dict()


def test_a_policy_of_another_task_or_layout_is_refused(tmp_path, monkeypatch) -> None:
    _, directory = _train(tmp_path, monkeypatch, "ddpg-her")
    path = directory / "policies" / "final.pt"
    with pytest.raises(PolicyFileError, match=r"a policy of task 'Reach', not of 'Push'"):
        load_policy(path, task="Push")
    policy = load_policy(path)
    with pytest.raises(PolicyFileError, match=r"a policy of Reach \(observation 10, "
                                              r"desired_goal 3, action 4.*cannot act in Push "
                                              r"\(observation 25, desired_goal 3, action 4"):
        policy.check_env(tasks.make("Push"), "Push")


def test_a_changed_or_foreign_file_is_refused(tmp_path, monkeypatch) -> None:
    _, directory = _train(tmp_path, monkeypatch, "ddpg-her")
    path = directory / "policies" / "final.pt"
    sha256 = file_sha256(path)
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(PolicyFileError, match="differs from the run record's"):
        load_policy(path, sha256=sha256)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(PolicyFileError, match="not a railbench-policy file"):
        load_policy(other)
    with pytest.raises(PolicyFileError, match="no such policy file"):
        load_policy(tmp_path / "missing.pt")


def test_a_resumed_run_keeps_each_policy_once(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    spec = RunSpec(seed=3, eval_every_env_steps=100, eval_episodes=4, **SPECS["ddpg-her"])
    whole = tmp_path / "whole"
    train_run(spec, whole, progress=False, keep_policies_at=(100,))
    split = tmp_path / "split"
    train_run(spec, split, progress=False, keep_policies_at=(100,),
                   on_record=lambda record: record.env_steps >= 100)  # stop at 100: resumable
    train_run(spec, split, progress=False, keep_policies_at=(100,))
    listed = [json.loads((d / "run.json").read_text())["policies"] for d in (whole, split)]
    assert [e["label"] for e in listed[1]] == ["100", "final"]
    assert [(e["label"], e["sha256"]) for e in listed[0]] == [
        (e["label"], e["sha256"]) for e in listed[1]]


# --- railbench evaluate ---------------------------------------------------------------------


def test_evaluate_gives_the_recorded_success_and_names_what_is_missing(
        tmp_path, monkeypatch, capsys) -> None:
    from benchmark.cli import main

    _, directory = _train(tmp_path, monkeypatch, "ddpg-her")
    curve = {r.env_steps: r for r in read_curve(directory)}
    assert main(["evaluate", str(directory), "--at", "100"]) == 0
    out = capsys.readouterr().out
    assert (f"policy 100 (100 env steps) on Reach: success {curve[100].success_rate:.2f} over 4 "
            f"episodes; recorded {curve[100].success_rate:.2f}") in out
    written = tmp_path / "replay.json"
    assert main(["evaluate", str(directory), "--at", "100", "--out", str(written)]) == 0
    document = json.loads(written.read_text())
    assert document["replay"]["summary"]["success_rate"] == curve[100].success_rate
    assert (document["replay"]["env_steps"], document["replay"]["episodes"]) == (100, 4)
    assert document["described"] in capsys.readouterr().out
    assert {"command", "git", "packages", "host"} <= set(document["provenance"])
    assert main(["evaluate", str(directory), "--out", str(tmp_path / "replay.txt")]) == 2
    assert "--out " + str(tmp_path / "replay.txt") + ": the result is written as JSON" in \
        capsys.readouterr().err
    assert main(["evaluate", str(directory), "--at", "50k"]) == 2
    assert "no kept policy at 50000; the run kept 100 (100 env steps), final (200 env steps)" \
        in capsys.readouterr().err
    (directory / "policies" / "final.pt").unlink()
    assert main(["evaluate", str(directory)]) == 2
    assert "the committed records keep seed 0's policies only" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "nope")]) == 2
    assert f"{tmp_path / 'nope'}: no such run directory" in capsys.readouterr().err
    assert main(["evaluate", str(directory), "--at", "100", "--task", "Push"]) == 2
    assert "cannot act in Push" in capsys.readouterr().err


def test_a_run_of_before_policies_says_so(tmp_path, monkeypatch) -> None:
    from benchmark.run.replay import choose_policy

    with pytest.raises(PolicyFileError, match="trained before runs kept policies"):
        choose_policy(tmp_path, {"spec": {}}, "final")


VIDEO_CHILD = """
import json, sys
import mujoco
try:
    context = mujoco.GLContext(64, 64); context.make_current(); context.free()
except Exception as error:
    print(json.dumps({"no_gl": repr(error)})); raise SystemExit(0)
from PIL import Image
from benchmark.run.replay import evaluate_run
replay = evaluate_run(sys.argv[1], "final", video=sys.argv[2], video_episodes=2)
gif = Image.open(sys.argv[2])
print(json.dumps({"frames": gif.n_frames, "size": list(gif.size),
                  "success": replay.summary.success_rate}))
"""


def test_a_video_is_written_with_its_frames_and_caption_band(tmp_path, monkeypatch) -> None:
    import os
    import subprocess
    import sys

    from benchmark.run.video import CAPTION_HEIGHT
    from tasks.gym_adapter import RENDER_SIZE

    _, directory = _train(tmp_path, monkeypatch, "ddpg-her")
    video = tmp_path / "final.gif"
    env = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    result = subprocess.run([sys.executable, "-c", VIDEO_CHILD, str(directory), str(video)],
                            env=env, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    got = json.loads(result.stdout.strip().splitlines()[-1])
    if "no_gl" in got:
        pytest.skip(f"no EGL context here: {got['no_gl']}")
    # Two episodes of Reach's 50 steps: the reset frame and one per step, each.
    assert got["frames"] == 2 * 51
    assert got["size"] == [RENDER_SIZE[1], RENDER_SIZE[0] + CAPTION_HEIGHT]


def test_a_video_of_an_unknown_format_is_refused_before_anything_runs(tmp_path) -> None:
    from benchmark.run.video import VideoError, check_video_path

    with pytest.raises(VideoError, match=r"written as \.gif or \.mp4; got suffix '\.avi'"):
        check_video_path(tmp_path / "x.avi")


def test_the_progress_file_moves_between_evaluations(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(run_train, "PROGRESS_EVERY_S", 0.0)
    progress = []
    original = run_train.atomic_write_json

    def spy(path, data):
        if Path(path).name == PROGRESS_FILE:
            progress.append(data["env_steps"])
        original(path, data)

    monkeypatch.setattr(run_train, "atomic_write_json", spy)
    spec = RunSpec(method="ddpg-her", task="Reach", seed=0, budget_env_steps=400,
                        config_overrides=TINY_DDPG, eval_every_env_steps=200, eval_episodes=1)
    train_run(spec, tmp_path / "run", progress=False)
    # Reach: 2 episodes of 50 steps a cycle, evaluations every 200 env steps: the file
    # heard of every cycle, evaluations (0, 200, 400) or not (100, 300).
    assert progress == [0, 100, 200, 300, 400]
    assert [r.env_steps for r in read_curve(tmp_path / "run")] == [0, 200, 400]
    assert read_progress(tmp_path / "run") == 400


def test_an_mp4_is_written_whole(tmp_path) -> None:
    pytest.importorskip("imageio_ffmpeg")
    import imageio_ffmpeg
    import numpy as np

    from benchmark.run.video import captioned, write_video

    frames = [captioned(np.full((64, 48, 3), 20 * i, np.uint8), f"frame {i}") for i in range(7)]
    path = write_video(tmp_path / "v.mp4", frames, fps=5)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert tuple(meta["size"]) == (48, 64 + 36) and sum(1 for _ in reader) == 7
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]  # no temp file left


SHOWCASE_SPEC = """\
schema_version = 1
name = "show"
tasks = ["Push"]
demo_levels = ["expert"]
seeds = [0]
budget_env_steps = 200
demo_episodes = 4
[evaluation]
every_env_steps = 100
episodes = 2
keep_policies_at = [100]
[methods.ddpg-her]
overrides = {hidden_sizes = [8], batch_size = 8, updates_per_cycle = 1}
[methods.ddpg-her-bc]
overrides = {hidden_sizes = [8], batch_size = 8, updates_per_cycle = 1}
"""

SHOWCASE_CHILD = """
import json, sys
import mujoco
try:
    context = mujoco.GLContext(64, 64); context.make_current(); context.free()
except Exception as error:
    print(json.dumps({"no_gl": repr(error)})); raise SystemExit(0)
from PIL import Image
from benchmark.run.showcase import render_grid
video, still = render_grid(sys.argv[1], "Push", sys.argv[2], at=(100, "final"), size=32)
gif = Image.open(video)
print(json.dumps({"frames": gif.n_frames, "size": list(gif.size),
                  "still": list(Image.open(still).size)}))
"""


def test_the_showcase_grid_has_a_row_per_method_and_a_column_per_policy(
        tmp_path, monkeypatch) -> None:
    import os
    import subprocess
    import sys

    from benchmark.run.showcase import plan_tiles
    from benchmark.run.video import CAPTION_HEIGHT
    from benchmark.study import run_study

    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    spec = tmp_path / "show.toml"
    spec.write_text(SHOWCASE_SPEC)
    study = tmp_path / "study"
    run_study(spec, study, workers=1, progress=False)
    rows = plan_tiles(study, "Push", (100, "final"))
    assert [[(t.method, t.label, t.env_steps) for t in row] for row in rows] == [
        [("ddpg-her", "100", 100), ("ddpg-her", "final", 200)],
        [("ddpg-her-bc", "100", 100), ("ddpg-her-bc", "final", 200)]]
    assert rows[0][1].episodes == 2 and rows[0][1].success is not None
    env = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl",
           "RAILBENCH_CACHE": str(tmp_path / "cache")}
    result = subprocess.run([sys.executable, "-c", SHOWCASE_CHILD, str(study),
                             str(tmp_path / "Push.gif")], env=env, capture_output=True,
                            text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    got = json.loads(result.stdout.strip().splitlines()[-1])
    if "no_gl" in got:
        pytest.skip(f"no EGL context here: {got['no_gl']}")
    assert got["frames"] == 51  # the reset frame and Push's 50 steps
    assert got["size"] == got["still"] == [2 * 32, 2 * (32 + CAPTION_HEIGHT)]


def test_adopt_with_policies_takes_only_runs_that_can_be_watched(tmp_path, monkeypatch) -> None:
    import shutil

    from benchmark.study import run_study
    from benchmark.study.runner import adopt_from
    from tests.study.test_study import mark_committed

    monkeypatch.setenv("RAILBENCH_CACHE", str(tmp_path / "cache"))
    spec = tmp_path / "show.toml"
    spec.write_text(SHOWCASE_SPEC)
    study = tmp_path / "study"
    run_study(spec, study, workers=1, progress=False)
    mark_committed(study)  # as the record's runs are (this tree may be dirty)
    watched, bare = sorted((study / "runs").iterdir())
    shutil.rmtree(bare / "policies")  # as a run of the record trained before policies
    adoption = adopt_from(spec, tmp_path / "videos", study, with_policies=True)
    assert [d.name for d in adoption.adopted] == [watched.name]
    assert adoption.skipped["no_policies"] == 1
    assert (tmp_path / "videos" / "runs" / watched.name / "policies" / "final.pt").is_file()


def test_the_showcase_refuses_a_task_its_study_has_no_runs_of(tmp_path, capsys) -> None:
    from benchmark.run.showcase import main

    (tmp_path / "study" / "runs").mkdir(parents=True)
    (tmp_path / "study" / "study.json").write_text(json.dumps({"runs": []}))
    with pytest.raises(SystemExit):
        main([str(tmp_path / "study"), "--tasks", "PickAndPlace", "--out", str(tmp_path)])
    assert "--tasks: no runs of PickAndPlace in" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.gif"))
