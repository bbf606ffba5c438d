"""Suite-wide set-up and fixtures.

No test renders in this process, so MuJoCo and dm_control are told not to
look for an OpenGL back-end (which would fail or be slow on a headless
machine). The one render test runs in a subprocess with MUJOCO_GL=egl.
This must happen before anything imports mujoco or dm_control.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Any

import pytest

os.environ.setdefault("MUJOCO_GL", "disable")
# Tests record runs from whatever tree they run in; the refusal itself has its own test.
os.environ.setdefault("RAILBENCH_ALLOW_DIRTY", "1")


STARTS_FIRST = (
    "tests/study/test_executors.py::",
    "tests/benchmark/test_gail.py::test_gail_improves_over_its_initial_policy_on_reach",
    "tests/benchmark/test_rail.py::test_rail_learns_reach_from_ten_expert_demos",
    "tests/study/test_study.py::test_sigkill_mid_run_then_rerun_finishes_every_run_once",
    "tests/study/test_study.py::test_ctrl_c_or_sigterm_stops_the_study_and_the_rerun_completes",
    "tests/benchmark/test_learning.py::",
    "tests/test_readme_commands.py::test_every_readme_command_runs_in_a_fresh_clone",
    "tests/benchmark/test_paper.py::test_same_results_give_byte_identical_outputs",
    "tests/benchmark/test_verify.py::test_a_run_of_the_commit_reproduces",
    "tests/study/test_study.py::test_cli_study_status_and_results",
    "tests/study/test_study.py::test_a_failing_run_is_marked_and_the_rest_go_on",
    "tests/benchmark/test_tune_workers.py::test_a_killed_worker_trial",
    "tests/benchmark/test_leaderboard_entry.py::test_a_method_from_another_package_joins",
    "tests/benchmark/test_leaderboard_entry.py::test_a_small_profile_ranks_the_entry",
    "tests/benchmark/test_policies.py::test_a_video_is_written",
    "tests/study/test_study.py::test_two_runners_on_one_study_train_each_run_once",
    "tests/benchmark/test_tune_workers.py::test_two_workers_finish_one_study",
)
"""Node-id prefixes of the longest tests (minutes each on a loaded 2-core machine), longest
first. Under pytest-xdist they are handed out first, so that no worker is left with one
of them at the end while the other idles. Only the order depends on this list: a test
missing from it, or a stale entry, changes no result."""


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--cluster", action="store_true",
                     help="also run the tests marked 'cluster' (a two-node Ray cluster started "
                          "on this machine; minutes; `nox -s cluster`)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip the tests marked ``cluster`` unless ``--cluster`` is given (they start Ray nodes
    for minutes: not CI's). Under xdist (in each worker, which all collect alike), move
    STARTS_FIRST to the front; a run in one process keeps the files' order."""
    if not config.getoption("--cluster"):
        skip = pytest.mark.skip(reason="a two-node Ray cluster: run with --cluster "
                                       "(nox -s cluster)")
        for item in items:
            if item.get_closest_marker("cluster") is not None:
                item.add_marker(skip)
    if not hasattr(config, "workerinput"):
        return

    def rank(item: pytest.Item) -> int:
        return next((i for i, prefix in enumerate(STARTS_FIRST)
                     if item.nodeid.startswith(prefix)), len(STARTS_FIRST))

    items.sort(key=rank)  # stable: the rest keep their order


@pytest.fixture
def make_env() -> Iterator[Callable[..., Any]]:
    """``tasks.make`` that closes every environment it made at teardown."""
    import tasks  # here, not above: after the GL back-end is chosen

    made: list[Any] = []

    def factory(name: str, **kwargs: object) -> Any:
        env = tasks.make(name, **kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()
