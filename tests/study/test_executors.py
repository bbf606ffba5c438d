"""The smoke profile through the local and the Ray executor (its default: workers ship
their runs to the driver) gives the same results table; a Ray worker that dies mid-run has
its run retried from its last checkpoint, shipped or on a shared study directory. Two real
Ray nodes: tests/study/test_cluster.py (``nox -s cluster``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from benchmark.report.results import collect_results
from benchmark.run.directory import find_run_directories, read_run_record
from benchmark.study import run_study
from tests.study.test_study import curves, fake_spec

ray = pytest.importorskip("ray")

# One worker runs both tests, so they share the module's Ray instance (about 15 s to start).
pytestmark = pytest.mark.xdist_group("ray")

TIMING_COLUMNS = ("wall_s", "run_directory", "host", "cpu")
"""Columns that differ between executions by nature (time, place)."""


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance (2 CPUs) for the module; workers import this checkout."""
    paths = os.pathsep.join(p for p in sys.path if p and os.path.isdir(p))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": paths, "MUJOCO_GL": "disable",
                                       "OMP_NUM_THREADS": "1"}})
    yield
    ray.shutdown()


def comparable(table):
    drop = [c for c in table.columns if c in TIMING_COLUMNS or "wall" in c]
    return table.drop(columns=drop)


def test_smoke_profile_local_and_ray_give_identical_tables(tmp_path: Path, local_ray) -> None:
    local = run_study("smoke", tmp_path / "local", executor="local", workers=2, progress=False)
    on_ray = run_study("smoke", tmp_path / "ray", executor="ray", workers=2, progress=False)
    assert local.status.counts["done"] == on_ray.status.counts["done"] == local.status.total
    assert local.status.total == 19  # 9 methods with demos x 2 levels, and ddpg-her
    local_table = collect_results(tmp_path / "local")
    ray_table = collect_results(tmp_path / "ray")
    assert len(local_table) == len(ray_table) > 19
    assert set(local_table["method"]) == {"rail", "rail-no-vr", "rail-no-hc",
                                          "rail-no-vr-no-hc", "rail-fixed-w", "rail-no-disc",
                                          "ddpg-her", "ddpg-her-bc", "gail", "bc"}
    assert comparable(local_table).equals(comparable(ray_table))


@pytest.mark.parametrize("shared_storage", [False, True], ids=["shipped", "shared-dir"])
def test_a_ray_worker_that_dies_is_retried(tmp_path: Path, local_ray,
                                           shared_storage: bool) -> None:
    marker = tmp_path / "crashed"
    spec = fake_spec(tmp_path, seeds=(0, 1), crash_once_marker=str(marker))
    report = run_study(spec, tmp_path / "study", executor="ray", workers=2, progress=False,
                       shared_storage=shared_storage)
    assert marker.exists()  # one attempt died (os._exit in the worker, after a checkpoint)
    assert report.status.counts["done"] == 2
    for records in curves(tmp_path / "study").values():
        assert [r["env_steps"] for r in records] == [0, 50, 100, 150, 200]
    # The retry resumed from the checkpoint at 50 (shipped to the driver, or on the shared
    # directory), not from env step 0.
    resumes = sorted(str([s["resumed_from_env_steps"] for s in read_run_record(d)["segments"]])
                     for d in find_run_directories(tmp_path / "study"))
    assert resumes == ["[None, 50]", "[None]"]
