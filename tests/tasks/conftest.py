"""Fixtures for the task tests."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import gymnasium as gym
import pytest

import tasks


@pytest.fixture
def make_env() -> Iterator[Callable[..., gym.Env]]:
    """``tasks.make`` that closes every environment it made at teardown."""
    made: list[gym.Env] = []

    def factory(name: str, **kwargs: object) -> gym.Env:
        env = tasks.make(name, **kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()
