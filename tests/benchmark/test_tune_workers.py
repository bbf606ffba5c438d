"""The tuning protocol's workers: two processes on one study, and a worker killed mid-trial."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmark import runs, tune, tune_protocol

pytestmark = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                reason="needs the 'tune' extra (optuna)")

GRID = """schema_version = 1
name = "tiny"
tasks = ["Reach"]
seeds = [0]
budget_env_steps = 300
[evaluation]
every_env_steps = 100
episodes = 2
[methods.ddpg-her]
"""

PROTOCOL = """schema_version = 1
task = "Reach"
demo_levels = []
seeds = [10000, 10001]
trials = {trials}
objective = "auc"
budget_fraction = {fraction}
grid = "{grid}"
[sampler]
kind = "tpe"
seed = 5
n_startup_trials = 2
multivariate = true
constant_liar = true
[pruner]
kind = "median"
n_startup_trials = 10
warmup_fraction = 0.0
[methods.ddpg-her]
base_overrides = {{hidden_sizes = [32, 32], updates_per_cycle = 5}}
"""


def _protocol(tmp_path: Path, trials: int, fraction: float = 1.0) -> Path:
    (tmp_path / "grid.toml").write_text(GRID)
    path = tmp_path / "tuning.toml"
    path.write_text(PROTOCOL.format(trials=trials, fraction=fraction,
                                    grid=tmp_path / "grid.toml"))
    return path


def _worker(protocol: Path, storage: str, out: Path, index: int,
            *extra: str) -> subprocess.Popen:
    env = {**os.environ, "MUJOCO_GL": "disable", "RAILBENCH_ALLOW_DIRTY": "1"}
    log = (out.parent / f"worker-{index}.log").open("w")
    return subprocess.Popen(
        [sys.executable, "-m", "benchmark.tune", "work", "--protocol", str(protocol),
         "--storage", storage, "--out", str(out), "--worker", str(index), *extra],
        stdout=log, stderr=subprocess.STDOUT, env=env)


def _study(protocol: Path, storage: str):
    import optuna

    config = tune_protocol.tune_config(tune_protocol.load_protocol(protocol), "ddpg-her",
                                       storage=storage)
    return optuna.load_study(study_name=config.resolved_study_name,
                             storage=tune.open_storage(storage))


def _log(out: Path, index: int) -> str:
    return (out.parent / f"worker-{index}.log").read_text()


def test_the_protocol_derives_each_method_budget_from_its_grid(tmp_path: Path) -> None:
    protocol = tune_protocol.load_protocol(_protocol(tmp_path, trials=3, fraction=0.5))
    config = tune_protocol.tune_config(protocol, "ddpg-her", worker=2)
    # 0.5 of the grid's 300 env steps, rounded to whole evaluation periods (100): 200.
    assert (config.budget_env_steps, config.eval_every_env_steps) == (200, 100)
    assert config.runs == [(None, 10000), (None, 10001)]  # no demonstrations: levels unused
    assert config.sampler_seed == 7 and config.enqueue_reference  # seed 5 + worker 2
    assert config.objective == "auc" and config.trials == 3
    bad = tmp_path / "tuning.toml"
    bad.write_text(bad.read_text().replace("seeds = [10000, 10001]", "seeds = [3]"))
    with pytest.raises(tune_protocol.ProtocolError, match=r"tuning\.toml\.seeds.*>= 10000"):
        tune_protocol.load_protocol(bad)


def test_two_workers_finish_one_study_at_its_trial_count(tmp_path: Path) -> None:
    from optuna.trial import TrialState

    protocol = _protocol(tmp_path, trials=4)
    storage = f"sqlite:///{tmp_path / 'tuning.db'}"
    out = tmp_path / "out"
    workers = [_worker(protocol, storage, out, index) for index in (0, 1)]
    for worker in workers:
        assert worker.wait(timeout=240) == 0, _log(out, 0) + _log(out, 1)
    study = _study(protocol, storage)
    finished = [t for t in study.trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert len(finished) == 4
    # Surplus trials (a worker that lost the race for the last slot) are the only others.
    assert all(t.user_attrs.get("surplus") for t in study.trials if t not in finished)
    params = [tuple(sorted(t.params.items())) for t in finished]
    assert len(set(params)) == 4  # no configuration ran twice
    assert study.trials[0].user_attrs["reference"]  # trial 0: the reference parameters
    assert study.trials[0].params == tune.reference_params("ddpg-her")
    directories = [t.user_attrs["directory"] for t in finished]
    assert len(set(directories)) == 4
    for trial in finished:
        for seed in (10000, 10001):
            curve = runs.read_curve(out / "ddpg-her-Reach" / trial.user_attrs["directory"]
                                    / f"seed{seed}")
            assert [r.env_steps for r in curve] == [0, 100, 200, 300]
        by_run = trial.user_attrs["value_by_run"]
        assert trial.value == pytest.approx((by_run["seed10000"] + by_run["seed10001"]) / 2)


def test_a_killed_worker_trial_is_failed_and_retried_and_nothing_finished_is_lost(
        tmp_path: Path) -> None:
    from optuna.trial import TrialState

    protocol = _protocol(tmp_path, trials=2)
    storage = f"sqlite:///{tmp_path / 'tuning.db'}"
    out = tmp_path / "out"
    beat = ("--heartbeat-interval", "1", "--heartbeat-grace", "3")
    first = _worker(protocol, storage, out, 0, *beat)
    victim_run = out / "ddpg-her-Reach" / "trial-0001" / "seed10000"
    deadline = time.monotonic() + 180
    while not runs.read_curve(victim_run):  # trial 1 has begun training: kill mid-trial
        assert first.poll() is None and time.monotonic() < deadline, _log(out, 0)
        time.sleep(0.2)
    first.send_signal(signal.SIGKILL)
    first.wait()
    study = _study(protocol, storage)
    done_before = {t.number: (t.value, t.params) for t in study.trials
                   if t.state == TrialState.COMPLETE}
    assert list(done_before) == [0]
    assert study.trials[1].state == TrialState.RUNNING  # left behind by the dead worker
    time.sleep(4)  # past the heartbeat grace
    second = _worker(protocol, storage, out, 1, *beat)
    assert second.wait(timeout=240) == 0, _log(out, 1)

    trials = _study(protocol, storage).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL,
                                         TrialState.COMPLETE]
    assert (trials[0].value, trials[0].params) == done_before[0]  # kept as it was
    retry = trials[2]
    assert retry.system_attrs["failed_trial"] == 1 and retry.params == trials[1].params
    # The retry continued the killed trial's runs in its directory.
    assert retry.user_attrs["directory"] == "trial-0001"
    assert not (out / "ddpg-her-Reach" / "trial-0002").exists()
    for seed in (10000, 10001):
        curve = runs.read_curve(out / "ddpg-her-Reach" / "trial-0001" / f"seed{seed}")
        assert sorted({r.env_steps for r in curve}) == [0, 100, 200, 300]
    assert "nothing left to run" in _log(out, 1)
