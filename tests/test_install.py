"""A non-editable install carries its data: specs, the quality ladder, tuned parameters."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

# Build with this environment's setuptools where it has one (fast, offline); otherwise in
# pip's isolated build environment (fetches setuptools from the index).
BUILD_FLAGS = ("--no-build-isolation",) if importlib.util.find_spec("setuptools") else ()
REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_a_non_editable_install_generates_a_dataset(tmp_path: Path) -> None:
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    *BUILD_FLAGS, "--target", str(site), str(REPO)],
                   check=True, capture_output=True, timeout=600)
    assert (site / "ablations" / "demo_levels.toml").is_file()
    assert (site / "ablations" / "reduced.toml").is_file()
    env = {**os.environ, "PYTHONPATH": str(site), "MUJOCO_GL": "disable",
           "RAILBENCH_CACHE": str(tmp_path / "cache")}
    where = subprocess.run([sys.executable, "-c", "import tasks, ablations; "
                            "print(tasks.__file__); print(ablations.ABLATIONS_DIR)"],
                           cwd=tmp_path, env=env, check=True, capture_output=True, text=True)
    assert all(line.startswith(str(site)) for line in where.stdout.split())
    out = tmp_path / "poor.npz"
    subprocess.run([sys.executable, "-m", "benchmark.cli", "demos", "generate", "--task",
                    "Push", "--level", "poor", "--episodes", "3", "--seed", "0", "--out",
                    str(out), "--quiet"], cwd=tmp_path, env=env, check=True, timeout=300)
    assert out.stat().st_size > 0
    profile = subprocess.run([sys.executable, "-c", "from benchmark.study.spec import "
                              "load_study_spec, resolve_spec_path; "
                              "path = resolve_spec_path('reduced'); "
                              "print(path); print(load_study_spec(path).name)"],
                             cwd=tmp_path, env=env, check=True, capture_output=True, text=True)
    path, name = profile.stdout.split()
    assert path.startswith(str(site)) and name == "reduced"  # profiles resolve by name
