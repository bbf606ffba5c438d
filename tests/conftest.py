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
