"""The study harness: spec validation, grid expansion, the runner's bookkeeping (skip,
resume, failures, time budget, claims), SIGKILL recovery, the results table."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from benchmark.report.results import build_results_table, collect_results, read_results_table
from benchmark.run.checkpoint import FileCheckpointer
from benchmark.run.directory import read_curve, read_run_record, read_status
from benchmark.study import claim_run, is_claimed, read_index, run_study, study_status
from benchmark.study.spec import (
    ABLATIONS_DIR,
    StudySpecError,
    expand_runs,
    load_study_spec,
    parse_study_spec,
    resolve_spec_path,
)

REPO = Path(__file__).resolve().parents[2]
PLUGIN = "tests.study.study_plugins"


def fake_spec(tmp_path: Path, name: str = "fake", seeds=(0, 1, 2), budget: int = 200,
              **overrides: object) -> Path:
    """A study of the ``fake-steps`` test double on Reach (no env is ever stepped)."""
    table = ", ".join(f"{key} = {json.dumps(value)}" for key, value in overrides.items())
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(f"""\
        schema_version = 1
        name = "{name}"
        plugins = ["{PLUGIN}"]
        tasks = ["Reach"]
        seeds = {list(seeds)}
        budget_env_steps = {budget}
        [evaluation]
        every_env_steps = 50
        episodes = 2
        [methods.fake-steps]
        overrides = {{{table}}}
        """))
    return path


def curves(out_dir: Path) -> dict[str, list[dict]]:
    index = read_index(out_dir)
    return {run["run_id"]: [{k: v for k, v in r.to_dict().items() if k != "wall_s"}
                            for r in read_curve(out_dir / run["directory"])]
            for run in index["runs"]}


# ----- specs --------------------------------------------------------------------------------
@pytest.mark.parametrize("profile", ["smoke", "reduced", "paper"])
def test_committed_profiles_load_and_expand(profile: str) -> None:
    spec = load_study_spec(resolve_spec_path(profile))
    runs = expand_runs(spec)
    assert spec.name == profile
    assert len({run.run_id for run in runs}) == len(runs)  # every cell is its own run
    methods = {run.spec.method for run in runs}
    assert {"rail", "rail-no-vr", "rail-no-hc", "rail-no-vr-no-hc", "ddpg-her"} <= methods


def test_grid_expansion_counts_levels_only_for_demo_methods(tmp_path: Path) -> None:
    spec = parse_study_spec({
        "name": "x", "tasks": ["Push"], "seeds": [0, 1], "budget_env_steps": 100,
        "demo_levels": ["expert", "poor"],
        "methods": {"ddpg-her": {}, "rail": {}, "bc": {"budget_env_steps": 0,
                                                      "demo_levels": ["good"]}}})
    runs = expand_runs(spec)
    cells = sorted((r.spec.method, r.spec.demo_level or "-", r.spec.seed,
                    r.spec.budget_env_steps) for r in runs)
    assert cells == [("bc", "good", 0, 0), ("bc", "good", 1, 0),
                     ("ddpg-her", "-", 0, 100), ("ddpg-her", "-", 1, 100),
                     ("rail", "expert", 0, 100), ("rail", "expert", 1, 100),
                     ("rail", "poor", 0, 100), ("rail", "poor", 1, 100)]


def test_methods_choose_their_tasks_and_levels_per_task(tmp_path: Path) -> None:
    from benchmark.report.cells import spec_cells
    from benchmark.study.spec import study_spec_toml

    spec = parse_study_spec({
        "name": "x", "tasks": ["Push", "PickAndPlace"], "seeds": [0],
        "budget_env_steps": {"Push": 200, "PickAndPlace": 100},
        "demo_levels": ["expert", "poor"],
        "methods": {"rail": {"demo_levels_per_task": {"PickAndPlace": ["poor"]}},
                    "gail": {"tasks": ["Push"], "demo_levels": ["poor"]}}})
    cells = [(r.spec.task, r.spec.method, r.spec.demo_level, r.spec.budget_env_steps)
             for r in expand_runs(spec)]
    assert cells == [("Push", "rail", "expert", 200), ("Push", "rail", "poor", 200),
                     ("Push", "gail", "poor", 200), ("PickAndPlace", "rail", "poor", 100)]
    assert spec_cells(spec) == [("Push", "rail", "expert"), ("Push", "rail", "poor"),
                                ("Push", "gail", "poor"), ("PickAndPlace", "rail", "poor")]
    written = tmp_path / "x.toml"
    written.write_text(study_spec_toml(spec))
    assert load_study_spec(written) == spec


def test_run_ids_change_only_with_the_run(tmp_path: Path) -> None:
    base = {"name": "x", "tasks": ["Push"], "seeds": [0], "budget_env_steps": 100,
            "methods": {"ddpg-her": {}, "ddpg-her-bc": {"demo_levels": ["expert"]}}}
    first = {r.spec.method: r.run_id for r in expand_runs(parse_study_spec(base))}
    changed = json.loads(json.dumps(base))
    changed["methods"]["ddpg-her"] = {"overrides": {"noise_std": 0.1}}
    second = {r.spec.method: r.run_id for r in expand_runs(parse_study_spec(changed))}
    assert first["ddpg-her-bc"] == second["ddpg-her-bc"]
    assert first["ddpg-her"] != second["ddpg-her"]
    assert first == {r.spec.method: r.run_id for r in expand_runs(parse_study_spec(base))}


@pytest.mark.parametrize(("change", "message"), [
    ({"tasks": ["Pusk"]}, "tasks: unknown task 'Pusk'"),
    ({"seeds": [0, 10_000]}, "seeds: seed 10000 outside [0, 10000)"),
    ({"seeds": [1, 1]}, "seeds: seeds repeat"),
    ({"budget_env_steps": -5}, "budget_env_steps.Push: expected an integer >= 0"),
    ({"budget_env_steps": {"Reach": 5}}, "budget_env_steps: expected an integer or a table"),
    ({"methods": {"no-such-method": {}}}, "methods.no-such-method"),
    ({"methods": {"ddpg-her": {"overides": {}}}}, "methods.ddpg-her: unknown config field"),
    ({"methods": {"ddpg-her": {"overrides": {"noise": 1}}}},
     "methods.ddpg-her.overrides: unknown config field(s) ['noise']"),
    ({"methods": {"rail": {}}}, "methods.rail.demo_levels: the method uses demonstrations"),
    ({"demo_levels": ["awful"], "methods": {"rail": {}}}, "demo_levels: unknown level"),
    ({"evaluation": {"episodes": 0}}, "evaluation: every_env_steps and episodes must be > 0"),
    ({"methods": {"ddpg-her": {"tasks": ["Reach"]}}},
     "methods.ddpg-her.tasks: expected some of the study's tasks ['Push']"),
    ({"demo_levels": ["poor"], "methods": {"rail": {"demo_levels_per_task": {"Reach": []}}}},
     "methods.rail.demo_levels_per_task.Reach: not a task this method runs on"),
    ({"demo_levels": ["poor"], "methods": {"rail": {"demo_levels_per_task": {"Push": "poor"}}}},
     "methods.rail.demo_levels_per_task.Push: expected a list of levels"),
    ({"demo_levels": ["poor"], "methods": {"rail": {"demo_levels_per_task": {"Push": []}}}},
     "methods.rail.demo_levels: the method uses demonstrations: give demo levels (on Push)"),
    ({"demo_levels": ["poor"], "methods": {"rail": {"demo_levels_per_task": {
        "Push": ["awful"]}}}}, "demo_levels: unknown level 'awful'"),
    ({"schema_version": 2}, "schema_version: expected 1"),
    ({"colour": "red"}, "unknown config field(s) ['colour']"),
])
def test_bad_specs_name_the_file_and_field(change: dict, message: str) -> None:
    data = {"name": "x", "tasks": ["Push"], "seeds": [0], "budget_env_steps": 100,
            "methods": {"ddpg-her": {}}, **change}
    with pytest.raises(StudySpecError) as error:
        expand_runs(parse_study_spec(data, "ablations/x.toml"))
    assert str(error.value).startswith("ablations/x.toml: ") or "methods." in str(error.value)
    assert message in str(error.value)


def test_tuned_parameters_join_the_overrides_which_win(tmp_path: Path, monkeypatch) -> None:
    from benchmark.study import spec as study_spec

    monkeypatch.setattr(study_spec, "TUNED_DIR", tmp_path)
    data = {"name": "x", "tasks": ["Push"], "seeds": [0], "budget_env_steps": 100,
            "methods": {"rail": {"tuned": True, "demo_levels": ["poor"],
                                 "overrides": {"actor_lr": 5e-4,
                                               "discriminator": {"batch_size": 64}}}}}
    with pytest.raises(FileNotFoundError, match=r"no tuned parameters for rail on Push "
                       r"\(no file .*Push/rail-poor\.toml or .*Push/rail\.toml\)"):
        expand_runs(parse_study_spec(data))
    (tmp_path / "Push").mkdir()
    (tmp_path / "Push" / "rail-poor.toml").write_text(textwrap.dedent("""\
        schema_version = 1
        [params]
        actor_lr = 2e-4
        critic_lr = 3e-4
        [params.discriminator]
        lr = 1e-4
        [tuning]
        method = "rail"
        task = "Push"
        demo_level = "poor"
        """))
    (run,) = expand_runs(parse_study_spec(data))
    assert run.spec.config_overrides == {"actor_lr": 5e-4, "critic_lr": 3e-4,
                                         "discriminator": {"lr": 1e-4, "batch_size": 64}}
    config = run.spec.method_config()
    assert (config.actor_lr, config.critic_lr) == (5e-4, 3e-4)
    # Nested tables merge field by field: the method's other D defaults stay.
    assert config.discriminator.lr == 1e-4 and config.discriminator.batch_size == 64
    assert config.discriminator.gradient_penalty_coef == 10.0


def test_missing_field_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(StudySpecError, match=r"x\.toml: seeds: missing"):
        parse_study_spec({"name": "x", "tasks": ["Push"], "methods": {"ddpg-her": {}},
                          "budget_env_steps": 1}, "x.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(StudySpecError, match=r"bad\.toml: not valid TOML"):
        load_study_spec(bad)
    with pytest.raises(FileNotFoundError, match=r"profiles: .*smoke"):
        resolve_spec_path("no-such-profile")
    assert resolve_spec_path("smoke") == ABLATIONS_DIR / "smoke.toml"


# ----- the runner ---------------------------------------------------------------------------
def test_a_new_study_directory_reuses_the_committed_runs_read_only(tmp_path: Path) -> None:
    log = tmp_path / "trains.log"
    record = tmp_path / "results" / "fake"
    run_study(fake_spec(tmp_path, seeds=(0, 1), log_file=str(log)), record, workers=1,
              progress=False)
    mark_committed(record)
    before = {p: p.read_bytes() for p in record.rglob("*") if p.is_file()}
    spec = fake_spec(tmp_path, seeds=(0, 1, 2), log_file=str(log))  # one seed more
    work = tmp_path / "runs" / "fake"
    report = run_study(spec, work, workers=1, progress=False, reuse=[record])
    assert [o.state for o in report.outcomes] == ["done"]  # only the new seed is trained
    assert len(log.read_text().splitlines()) == 3
    assert report.status.counts["done"] == 3
    assert set(curves(work)) >= set(curves(record))
    assert {p: p.read_bytes() for p in record.rglob("*") if p.is_file()} == before


def test_runs_once_then_skips_and_records_status(tmp_path: Path) -> None:
    log = tmp_path / "trains.log"
    spec = fake_spec(tmp_path, log_file=str(log))
    out = tmp_path / "study"
    report = run_study(spec, out, workers=2, progress=False)
    assert [o.state for o in report.outcomes] == ["done"] * 3
    assert report.status.counts["done"] == 3 and report.status.total == 3
    assert sorted(line.split()[0] for line in log.read_text().splitlines()) == ["0", "1", "2"]
    first = curves(out)
    assert all([r["env_steps"] for r in c] == [0, 50, 100, 150, 200] for c in first.values())
    again = run_study(spec, out, workers=2, progress=False)
    assert again.outcomes == []  # nothing attempted: all done
    assert len(log.read_text().splitlines()) == 3
    assert curves(out) == first


def test_methods_and_levels_choose_the_runs_of_this_time_in_the_order_given(
        tmp_path: Path) -> None:
    spec = fake_spec(tmp_path, seeds=(0, 1))
    spec.write_text(spec.read_text() + "[methods.fake-steps-b]\n")
    out = tmp_path / "study"
    report = run_study(spec, out, workers=1, progress=False,
                       methods=["fake-steps-b", "fake-steps"], demo_levels=["poor"])
    by_id = {run["run_id"]: run["method"] for run in read_index(out)["runs"]}
    # No demonstrations, so a level filter keeps them; one worker takes them in order.
    assert [by_id[o.run_id] for o in report.outcomes] == ["fake-steps-b"] * 2 + [
        "fake-steps"] * 2
    fresh = tmp_path / "fresh"
    report = run_study(spec, fresh, workers=1, progress=False, methods=["fake-steps-b"])
    assert report.status.counts == {"done": 2, "running": 0, "interrupted": 0, "failed": 0,
                                    "pending": 2}
    with pytest.raises(ValueError, match=r"--demo-levels \['great'\]: not demonstration"):
        run_study(spec, fresh, workers=1, progress=False, demo_levels=["great"])
    with pytest.raises(ValueError, match=r"--methods \['ddpg'\]: not methods"):
        run_study(spec, fresh, workers=1, progress=False, methods=["ddpg"])
    with pytest.raises(ValueError, match=r"--tasks \['Push'\]: not tasks of study 'fake'"):
        run_study(spec, fresh, workers=1, progress=False, tasks=["Push"])
    two_tasks = tmp_path / "two-tasks"
    spec.write_text(spec.read_text().replace('tasks = ["Reach"]', 'tasks = ["Reach", "Push"]'))
    report = run_study(spec, two_tasks, workers=1, progress=False, tasks=["Push"],
                       methods=["fake-steps"])
    run_tasks = {run["run_id"]: run["task"] for run in read_index(two_tasks)["runs"]}
    assert [run_tasks[o.run_id] for o in report.outcomes] == ["Push"] * 2
    assert report.status.counts["pending"] == 6


def test_a_failing_run_is_marked_and_the_rest_go_on(tmp_path: Path) -> None:
    # Seed 1 fails (exception), seed 2 gets a NaN loss; seed 0 is fine.
    out = tmp_path / "study"
    fail = fake_spec(tmp_path, name="fail", seeds=(1,), fail_at_env_steps=100)
    nan = fake_spec(tmp_path, name="nan", seeds=(2,), nan_at_env_steps=100)
    ok = fake_spec(tmp_path, name="ok", seeds=(0,))
    reports = {name: run_study(p, out / name, workers=1, progress=False)
               for name, p in (("fail", fail), ("nan", nan), ("ok", ok))}
    assert reports["ok"].status.counts["done"] == 1
    fail_status = reports["fail"].status
    assert fail_status.counts["failed"] == 1
    assert "planned failure at env step 100" in next(iter(fail_status.failed.values()))
    nan_reason = next(iter(reports["nan"].status.failed.values()))
    assert "NonFiniteLossError: non-finite critic_loss at env step 100" in nan_reason
    # Failed runs are left alone unless asked; asked, they run (and fail) again.
    assert run_study(fail, out / "fail", workers=1, progress=False).outcomes[0].state == "failed"
    log = tmp_path / "retry.log"
    retry = fake_spec(tmp_path, name="retry", seeds=(1,), fail_at_env_steps=100,
                      log_file=str(log))
    run_study(retry, out / "retry", workers=1, progress=False)
    run_study(retry, out / "retry", workers=1, progress=False, retry_failed=True)
    assert len(log.read_text().splitlines()) == 2


def checkpoint_env_steps(run_dir: Path) -> int:
    """Env steps of the run's checkpoint (read with the identity its run.json records)."""
    return int(FileCheckpointer.of_run(run_dir).load()["env_steps"])


def resumed_from(run_dir: Path) -> list[int | None]:
    """Where each segment of the run said it resumed (None: it started from env step 0)."""
    return [segment["resumed_from_env_steps"]
            for segment in read_run_record(run_dir)["segments"]]


def test_max_hours_stops_cleanly_and_the_rerun_completes(tmp_path: Path) -> None:
    log = tmp_path / "trains.log"
    slow = fake_spec(tmp_path, name="slow", seeds=(0, 1), budget=400, sleep_per_cycle_s=0.25,
                     log_file=str(log))
    out = tmp_path / "study"
    report = run_study(slow, out, workers=1, max_hours=0.8 / 3600, progress=False)
    assert report.stopped_by_time
    status = report.status.counts
    assert status["done"] == 0 and status["interrupted"] == 1 and status["pending"] == 1
    stopped = [o for o in report.outcomes if o.state == "stopped"]
    assert len(stopped) == 1
    (run_dir,) = [d for d in (out / "runs").iterdir() if read_status(d)["state"] == "running"]
    at = checkpoint_env_steps(run_dir)  # 0 on a loaded machine: the worker started late
    assert [r.env_steps for r in read_curve(run_dir)][-1] == at
    final = run_study(slow, out, workers=1, progress=False)
    assert final.status.counts["done"] == 2
    # The stopped run went on from its checkpoint, it did not start again.
    assert resumed_from(run_dir) == [None, at]
    seed = read_run_record(run_dir)["spec"]["seed"]
    assert [line.split()[1] for line in log.read_text().splitlines()
            if line.split()[0] == str(seed)] == ["0", str(at)]
    ref_out = tmp_path / "reference"
    run_study(slow, ref_out, workers=1, progress=False)  # the same study, never stopped
    assert curves(out) == curves(ref_out)


def test_a_rerun_says_what_it_resumes_and_from_where(tmp_path: Path, capfd) -> None:
    slow = fake_spec(tmp_path, name="slow", seeds=(0, 1), budget=400, sleep_per_cycle_s=0.25)
    out = tmp_path / "study"
    run_study(slow, out, workers=1, max_hours=0.8 / 3600, progress=False)
    assert "study slow: 0 of 2 runs done; resuming 0, starting 2" in capfd.readouterr().out
    (run_dir,) = [d for d in (out / "runs").iterdir() if read_status(d)["state"] == "running"]
    at = checkpoint_env_steps(run_dir)
    run_study(slow, out, workers=1, progress=False)
    printed = capfd.readouterr().out
    assert "study slow: 0 of 2 runs done; resuming 1, starting 1" in printed
    assert re.search(rf"resuming {run_dir.name}: segment 2, from env step {at}, checkpoint "
                     rf"written \d+ s ago", printed), printed


def test_claims_exclude_a_second_holder(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    with claim_run(run_dir) as first:
        assert first and is_claimed(run_dir)
        with claim_run(run_dir) as second:
            assert not second
    assert not is_claimed(run_dir)


def _study_command(spec: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "benchmark.cli", "study", "run", str(spec), "--out", str(out),
            "--quiet", *extra]


def mark_committed(root: Path) -> None:
    """Make the runs under ``root`` look trained from a commit, as real study runs are (the
    suite runs in whatever tree it finds, often a dirty one, and adoption skips those)."""
    for run_file in root.rglob("run.json"):
        record = json.loads(run_file.read_text())
        for provenance in [record["provenance"]] + [s["provenance"] for s in record["segments"]]:
            provenance["git"] = {"commit": "0" * 40, "dirty": False}
        run_file.write_text(json.dumps(record))


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "disable"}


def test_two_runners_on_one_study_train_each_run_once(tmp_path: Path) -> None:
    log = tmp_path / "trains.log"
    # 4 s a run: one runner alone would need 16 s for the four, so both get work even when
    # one starts seconds after the other (its imports and worker spawn on a busy machine).
    spec = fake_spec(tmp_path, seeds=(0, 1, 2, 3), sleep_per_cycle_s=1.0, log_file=str(log))
    out = tmp_path / "study"
    runners = [subprocess.Popen(_study_command(spec, out, "--workers", "1"), cwd=REPO,
                                env=_env(), stdout=subprocess.PIPE, text=True)
               for _ in range(2)]
    printed = [runner.communicate(timeout=120)[0] for runner in runners]
    assert [runner.returncode for runner in runners] == [0, 0]
    trained = sorted(line.split()[0] for line in log.read_text().splitlines())
    assert trained == ["0", "1", "2", "3"]  # each seed trained exactly once, by one runner
    assert len({line.split()[2] for line in log.read_text().splitlines()}) == 2  # both worked
    assert study_status(out).counts["done"] == 4
    # Each runner counts only what it trained, not the runs it waited on and found done.
    by_runner = [int(re.search(r"\((\d+) this time\)", text).group(1)) for text in printed]
    assert sum(by_runner) == 4 and min(by_runner) >= 1


def test_sigkill_mid_run_then_rerun_finishes_every_run_once(tmp_path: Path) -> None:
    """A real method (ddpg-her on Reach, tiny): kill -9 the study process during a run;
    the rerun resumes it from its checkpoint and the curves equal an unkilled study's."""
    spec = tmp_path / "kill.toml"
    spec.write_text(textwrap.dedent("""\
        name = "kill"
        tasks = ["Reach"]
        seeds = [0, 1]
        budget_env_steps = 1200
        [evaluation]
        every_env_steps = 300
        episodes = 2
        [methods.ddpg-her]
        overrides = {hidden_sizes = [32, 32], updates_per_cycle = 10, batch_size = 64}
        """))
    out = tmp_path / "killed"
    runner = subprocess.Popen(_study_command(spec, out, "--workers", "1"), cwd=REPO, env=_env())
    deadline = time.time() + 120
    while time.time() < deadline:
        started = [d for d in (out / "runs").glob("*")
                   if (d / "checkpoint.pt").exists() and read_status(d)["state"] == "running"
                   ] if out.exists() else []
        if started and checkpoint_env_steps(started[0]) >= 300:
            break
        time.sleep(0.05)
    else:
        runner.kill()
        pytest.fail("the study never got into a run")
    runner.send_signal(signal.SIGKILL)
    runner.wait(timeout=30)
    time.sleep(0.5)  # the worker dies with its parent (PR_SET_PDEATHSIG)
    status = study_status(out)
    assert status.counts["done"] < 2 and status.counts["running"] == 0
    killed_run = started[0]
    at = checkpoint_env_steps(killed_run)  # it may have checkpointed again before the kill
    assert at >= 300
    assert subprocess.run(_study_command(spec, out), cwd=REPO, env=_env(),
                          timeout=300).returncode == 0
    assert resumed_from(killed_run) == [None, at]  # went on from there, not from env step 0
    index = read_index(out)
    assert len(index["runs"]) == len({run["run_id"] for run in index["runs"]}) == 2
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(
        Path(run["directory"]).name for run in index["runs"])
    killed = curves(out)
    for records in killed.values():
        steps = [r["env_steps"] for r in records]
        assert steps == [0, 300, 600, 900, 1200]
    reference = tmp_path / "reference"
    assert subprocess.run(_study_command(spec, reference), cwd=REPO, env=_env(),
                          timeout=300).returncode == 0
    assert killed == curves(reference)


def test_a_local_worker_that_dies_has_its_run_resubmitted(tmp_path: Path) -> None:
    marker = tmp_path / "crashed"
    log = tmp_path / "trains.log"
    spec = fake_spec(tmp_path, seeds=(0,), crash_once_marker=str(marker), log_file=str(log))
    report = run_study(spec, tmp_path / "study", workers=1, progress=False)
    assert marker.exists()  # the first attempt died, just after its checkpoint at 50
    assert report.status.counts["done"] == 1
    records = next(iter(curves(tmp_path / "study").values()))
    assert [r["env_steps"] for r in records] == [0, 50, 100, 150, 200]
    # The resubmitted run went on from that checkpoint, in another process.
    (run_dir,) = (tmp_path / "study" / "runs").iterdir()
    assert resumed_from(run_dir) == [None, 50]
    attempts = [line.split() for line in log.read_text().splitlines()]
    assert [a[1] for a in attempts] == ["0", "50"] and attempts[0][2] != attempts[1][2]


def test_study_directory_refuses_another_study_and_grows_with_its_own(tmp_path: Path) -> None:
    out = tmp_path / "study"
    log = tmp_path / "trains.log"
    run_study(fake_spec(tmp_path, seeds=(0,), log_file=str(log)), out, workers=1,
              progress=False)
    with pytest.raises(ValueError, match="holds another study"):
        run_study(fake_spec(tmp_path, name="other", seeds=(0,)), out, workers=1,
                  progress=False)
    grown = run_study(fake_spec(tmp_path, seeds=(0, 1), log_file=str(log)), out, workers=1,
                      progress=False)
    assert [o.state for o in grown.outcomes] == ["done"]  # only the new seed ran
    assert grown.status.total == 2 and len(log.read_text().splitlines()) == 2


# ----- the results table --------------------------------------------------------------------
def test_results_table_is_tidy_and_rebuilt_identically(tmp_path: Path) -> None:
    spec = fake_spec(tmp_path, seeds=(1, 0))
    out = tmp_path / "study"
    run_study(spec, out, workers=2, progress=False)
    path = build_results_table(out)
    table = read_results_table(path)
    assert len(table) == 2 * 5
    for column in ("study", "task", "method", "demo_level", "demo_success_rate", "seed",
                   "env_steps", "success_rate", "mean_return", "wall_s", "run_id",
                   "git_commit", "packages", "host", "diag_critic_loss"):
        assert column in table.columns, column
    assert set(table["study"]) == {"fake"}
    assert table["seed"].tolist() == [0] * 5 + [1] * 5  # sorted, whatever the disk order
    assert table["env_steps"].tolist()[:5] == [0, 50, 100, 150, 200]
    seed1_run = next(run for run in read_index(out)["runs"] if run["seed"] == 1)
    curve = read_curve(out / seed1_run["directory"])
    seed1 = table[table["seed"] == 1]
    assert seed1["success_rate"].tolist() == [r.success_rate for r in curve]
    assert collect_results(out).equals(table)
    broken = tmp_path / "loose" / "broken"
    broken.mkdir(parents=True)
    (broken / "run.json").write_text("{}")
    with pytest.raises(ValueError, match=r"broken/run\.json: not a run record"):
        collect_results(tmp_path / "loose")


def test_cli_study_status_and_results(tmp_path: Path) -> None:
    spec = fake_spec(tmp_path, seeds=(0,))
    out = tmp_path / "study"
    ran = subprocess.run(_study_command(spec, out), cwd=REPO, env=_env(), capture_output=True,
                         text=True, timeout=120)
    assert ran.returncode == 0, ran.stderr
    assert "1 runs: 1 done, 0 running, 0 interrupted, 0 failed, 0 pending" in ran.stdout
    status = subprocess.run([sys.executable, "-m", "benchmark.cli", "study", "status", str(out)],
                            cwd=REPO, env=_env(), capture_output=True, text=True, timeout=60)
    assert "1 done" in status.stdout
    built = subprocess.run([sys.executable, "-m", "benchmark.cli", "results", "build", str(out)],
                           cwd=REPO, env=_env(), capture_output=True, text=True, timeout=60)
    assert "5 rows from 1 runs" in built.stdout, built.stderr
    bad = subprocess.run([sys.executable, "-m", "benchmark.cli", "study", "run",
                          str(tmp_path / "nope.toml"), "--out", str(out)], cwd=REPO,
                         env=_env(), capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "nope.toml" in bad.stderr


def test_adopted_runs_are_not_trained_again(tmp_path: Path) -> None:
    from benchmark.run.train import train_run
    from benchmark.study import adopt_runs

    log = tmp_path / "trains.log"
    spec = fake_spec(tmp_path, seeds=(0, 1), log_file=str(log))
    (seed0,) = [p.spec for p in expand_runs(load_study_spec(spec)) if p.spec.seed == 0]
    train_run(seed0, tmp_path / "elsewhere" / "seed0", progress=False)
    mark_committed(tmp_path / "elsewhere")
    out = tmp_path / "study"
    adopted = adopt_runs(spec, out, tmp_path / "elsewhere")
    assert [p.name for p in adopted] == [f"Reach-fake-steps-s0-{seed0.run_id}"]
    assert not (adopted[0] / "checkpoint.pt").exists()
    assert adopt_runs(spec, out, tmp_path / "elsewhere") == []  # already there
    report = run_study(spec, out, workers=1, progress=False)
    assert [o.state for o in report.outcomes] == ["done"]  # seed 1 only
    assert [line.split()[0] for line in log.read_text().splitlines()] == ["0", "1"]
    assert report.status.counts["done"] == 2


def test_a_run_whose_override_equals_the_default_is_adopted(tmp_path: Path) -> None:
    import dataclasses

    from benchmark.run.directory import read_status
    from benchmark.run.spec import recorded_run_id
    from benchmark.run.train import train_run
    from benchmark.study import adopt_runs

    spec = fake_spec(tmp_path, seeds=(0,))
    (planned,) = [p.spec for p in expand_runs(load_study_spec(spec))]
    # The same run, its default written out as an override (as a comparison study does).
    explicit = dataclasses.replace(planned, config_overrides={
        **planned.config_overrides, "steps_per_cycle": 50})
    assert explicit.run_id != planned.run_id
    train_run(explicit, tmp_path / "elsewhere" / "run", progress=False)
    changed = dataclasses.replace(planned, config_overrides={
        **planned.config_overrides, "steps_per_cycle": 25})
    train_run(changed, tmp_path / "other" / "run", progress=False)
    mark_committed(tmp_path)
    out = tmp_path / "study"
    assert adopt_runs(spec, out, tmp_path / "other") == []  # another config: not this run
    (adopted,) = adopt_runs(spec, out, tmp_path / "elsewhere")
    record = json.loads((adopted / "run.json").read_text())
    assert recorded_run_id(record) == planned.run_id == record["run_id"]
    assert record["adopted_from"]["run_id"] == explicit.run_id
    assert record["adopted_from"]["spec"]["config_overrides"]["steps_per_cycle"] == 50
    assert read_status(adopted)["state"] == "done"


def test_runs_from_uncommitted_code_are_not_adopted_and_status_names_them(
        tmp_path: Path) -> None:
    from benchmark.run.directory import read_run_record, uncommitted_segments
    from benchmark.run.train import train_run
    from benchmark.study import adopt_runs
    from benchmark.study.runner import run_directory

    spec = fake_spec(tmp_path, seeds=(0, 1))
    seed0, seed1 = [p.spec for p in expand_runs(load_study_spec(spec))]
    train_run(seed0, tmp_path / "elsewhere" / "seed0", progress=False)
    train_run(seed1, tmp_path / "elsewhere" / "seed1", progress=False)
    mark_committed(tmp_path / "elsewhere")
    dirty_file = tmp_path / "elsewhere" / "seed1" / "run.json"
    record = json.loads(dirty_file.read_text())
    record["segments"].append({"provenance": {"git": {"commit": "1" * 40, "dirty": True}},
                               "from_env_steps": 100, "from_wall_s": 1.0})
    dirty_file.write_text(json.dumps(record))
    assert uncommitted_segments(read_run_record(dirty_file.parent)) == 1
    assert uncommitted_segments(read_run_record(tmp_path / "elsewhere" / "seed0")) == 0
    out = tmp_path / "study"
    (adopted,) = adopt_runs(spec, out, tmp_path / "elsewhere")  # the resumed-dirty one is not
    assert adopted.name.endswith(seed0.run_id)
    assert study_status(out).uncommitted == ()
    # A dirty run that is already in the study is kept, but named as not evidence.
    target = run_directory(out, expand_runs(load_study_spec(spec))[1])
    target.mkdir()
    for name in ("run.json", "curve.jsonl", "status.json"):
        (target / name).write_bytes((dirty_file.parent / name).read_bytes())
    status = study_status(out)
    assert status.counts["done"] == 2 and status.uncommitted == (f"runs/{target.name}",)


def test_remaining_time_is_priced_at_the_measured_speed(tmp_path: Path) -> None:
    from benchmark.study import adopt_runs, estimate_remaining

    out = tmp_path / "study"
    run_study(fake_spec(tmp_path, seeds=(0, 1)), out, workers=1, progress=False)
    assert estimate_remaining(out).core_hours == 0.0
    # Two more seeds join the study (index only): 2 x 200 steps at the fake 10 ms a step.
    (tmp_path / "none").mkdir()
    adopt_runs(fake_spec(tmp_path, seeds=(0, 1, 2, 3)), out, tmp_path / "none")
    estimate = estimate_remaining(out)
    assert estimate.core_hours == pytest.approx(2 * 200 * 0.01 / 3600)
    assert estimate.wall_hours(2) == pytest.approx(estimate.core_hours / 2)
    assert estimate.unmeasured == {}
    assert estimate.done_core_hours == pytest.approx(2 * 200 * 0.01 / 3600)
    assert estimate.grid_core_hours == pytest.approx(4 * 200 * 0.01 / 3600)

    # A new study with nothing finished is priced by finished runs elsewhere, if asked.
    fresh = tmp_path / "fresh"
    adopt_runs(fake_spec(tmp_path, seeds=(5, 6, 7)), fresh, tmp_path / "none")
    alone = estimate_remaining(fresh)
    assert alone.core_hours == 0.0 and sum(alone.unmeasured.values()) == 3
    priced = estimate_remaining(fresh, [out])
    assert priced.core_hours == pytest.approx(3 * 200 * 0.01 / 3600)
    assert priced.unmeasured == {} and set(priced.priced_from.values()) == {str(out)}
    (label, price), = priced.by_method.items()
    assert label == "Reach/fake-steps" and price.runs == 3 and price.unpriced == 0
    assert price.remaining_core_hours == pytest.approx(priced.core_hours)
    assert estimate.by_method[label].done_core_hours == pytest.approx(estimate.done_core_hours)
    assert alone.by_method[label].unpriced == 3


def test_fit_starts_only_the_runs_whose_price_fits_in_the_time_left(tmp_path: Path) -> None:
    spec = fake_spec(tmp_path, seeds=(0, 1, 2))
    spec.write_text(spec.read_text() + "[methods.fake-steps-b]\n")
    reference = tmp_path / "reference"
    run_study(spec, reference, workers=1, progress=False, seeds=[0])
    for run in read_index(reference)["runs"]:  # measured: fake-steps 2 h a run, -b 10 min
        status_file = reference / run["directory"] / "status.json"
        if run["seed"] == 0:
            status = json.loads(status_file.read_text())
            status["wall_s"] = 7200.0 if run["method"] == "fake-steps" else 600.0
            status_file.write_text(json.dumps(status))
    out = tmp_path / "study"
    report = run_study(spec, out, workers=1, progress=False, seeds=[1, 2], max_hours=0.5,
                       fit=True, speeds_from=[reference], methods=["fake-steps", "fake-steps-b"])
    methods = {run["run_id"]: run["method"] for run in read_index(out)["runs"]}
    # fake-steps (priced 2 h) is first in order but does not fit in 30 minutes: skipped.
    assert [methods[o.run_id] for o in report.outcomes] == ["fake-steps-b"] * 2
    assert all(o.state == "done" for o in report.outcomes)
    assert sorted(name.rsplit("-", 1)[0] for name in report.not_fitting) == [
        "Reach-fake-steps-s1", "Reach-fake-steps-s2"]
    assert report.status.counts["pending"] == 4  # seed 0 of both, seeds 1-2 of fake-steps
    assert not report.stopped_by_time
    # With the time it needs, the rest runs; a method nothing measured is started unpriced.
    report = run_study(spec, out, workers=1, progress=False, seeds=[1, 2], max_hours=4.5,
                       fit=True, speeds_from=[reference])
    assert report.not_fitting == () and len(report.outcomes) == 2
    report = run_study(spec, tmp_path / "unpriced", workers=1, progress=False, seeds=[1],
                       max_hours=0.01, fit=True)
    assert report.not_fitting == () and [o.state for o in report.outcomes] == ["done"] * 2
    with pytest.raises(ValueError, match="fit needs max_hours"):
        run_study(spec, out, workers=1, progress=False, fit=True)


def test_a_method_measured_on_another_task_is_priced_by_the_tasks_speed_ratio() -> None:
    from benchmark.study.pricing import MeasuredSpeeds

    speeds = MeasuredSpeeds()
    speeds.add("Push", "rail", 100, 100.0)        # 1.0 s a step
    speeds.add("PickAndPlace", "rail", 100, 150.0)  # 1.5 s a step: PickAndPlace 1.5x slower
    speeds.add("Push", "gail", 1000, 200.0)       # 0.2 s a step, never run on PickAndPlace
    assert speeds.price("PickAndPlace", "gail", 1000, 0) is None
    seconds, how = speeds.price_by_analogy("PickAndPlace", "gail", 1000, 400)
    assert seconds == pytest.approx(600 * 0.2 * 1.5)
    assert how == "gail on Push, scaled by PickAndPlace/Push of rail"
    assert speeds.price_by_analogy("Reach", "gail", 1000, 0) is None  # no shared method
    speeds.add("Push", "bc", 0, 12.0)
    assert speeds.price_by_analogy("PickAndPlace", "bc", 0, 0) == (12.0, "bc on Push, per run")


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_stops_the_study_and_the_rerun_completes(
        tmp_path: Path, stop_signal: signal.Signals) -> None:
    spec = fake_spec(tmp_path, seeds=(0, 1), budget=5000, sleep_per_cycle_s=0.2)
    out = tmp_path / "study"
    # A shell that starts jobs in the background hands them SIGINT ignored (so would
    # nohup'd CI); the runner should meet Ctrl-C as a terminal delivers it.
    runner = subprocess.Popen(_study_command(spec, out, "--workers", "2"), cwd=REPO, env=_env(),
                              stderr=subprocess.PIPE, text=True,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while time.time() < deadline:
        states = [read_status(d) for d in (out / "runs").glob("*")] if out.exists() else []
        if len(states) == 2 and all(s.get("env_steps", 0) >= 100 for s in states):
            break
        time.sleep(0.05)
    runner.send_signal(stop_signal)  # the runner only, as `kill -INT` / `kill -TERM`
    assert runner.wait(timeout=30) == 130
    assert "interrupted; rerun the same command" in runner.stderr.read()
    status = study_status(out)
    assert status.counts["running"] == 0 and status.counts["done"] == 0
    run_dirs = list((out / "runs").glob("*"))
    assert [read_status(d)["state"] for d in run_dirs] == ["interrupted"] * 2
    assert not [p for d in run_dirs for p in d.glob(".*")]  # no temp file left behind
    at = [checkpoint_env_steps(d) for d in run_dirs]
    assert all(steps >= 50 for steps in at)
    assert subprocess.run(_study_command(spec, out), cwd=REPO, env=_env(),
                          timeout=120).returncode == 0
    for records in curves(out).values():
        assert [r["env_steps"] for r in records] == list(range(0, 5001, 50))
    assert [resumed_from(d) for d in run_dirs] == [[None, steps] for steps in at]
