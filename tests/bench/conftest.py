"""Fixtures of the benchmarks: envs built once per session, shared actions.

Provenance (package versions, the command line, git state) is added to the
pytest-benchmark JSON's ``machine_info`` so ``benchmark.measure.env_bench_report`` and
``benchmark.measure.training_bench_report`` can cite it.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Callable, Iterator

import gymnasium as gym
import pytest

import tasks
from benchmark.common import provenance

BENCH_PACKAGES: tuple[str, ...] = ("stable-baselines3",)
"""Distributions the benchmarks compare with, beyond ``provenance.PACKAGES``."""

FETCH_IDS: dict[str, str] = {"Push": "FetchPush-v4", "PickAndPlace": "FetchPickAndPlace-v4"}
"""The Gymnasium-Robotics counterpart of each of our tasks."""


def pytest_benchmark_update_machine_info(config: pytest.Config, machine_info: dict) -> None:
    """Record what decides the numbers beside pytest-benchmark's own machine facts."""
    machine_info["railbench"] = {
        "command": shlex.join(["pytest", *sys.argv[1:]]),
        "packages": provenance.package_versions((*provenance.PACKAGES, *BENCH_PACKAGES)),
        "git": provenance.git_state(),
        "cpu": provenance.cpu_model(),
        "host": provenance.host_info(),
    }


@pytest.fixture(scope="session")
def bench_envs() -> Iterator[Callable[[str], gym.Env]]:
    """``get(name)``: our task by name or a Fetch id, made once through ``gymnasium.make``.

    A Fetch id skips the test when gymnasium-robotics is not installed.
    """
    made: dict[str, gym.Env] = {}

    def get(name: str) -> gym.Env:
        if name not in made:
            if name.startswith("Fetch"):
                robotics = pytest.importorskip("gymnasium_robotics")
                gym.register_envs(robotics)
                made[name] = gym.make(name)
            else:
                made[name] = tasks.make(name)
        return made[name]

    yield get
    for env in made.values():
        env.close()
