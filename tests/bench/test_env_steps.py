"""Step and reset rates of our envs, of their raw physics, and of Gymnasium-Robotics Fetch.

One benchmark round is one 50-step episode of uniform random actions from a
seeded reset (the reset itself untimed), so every case sees the same state
distribution; 'raw' replays the controls our env wrote in that episode with
bare ``mj_step(nstep=20)`` (``benchmark.measure.env_throughput``). The cases of a repetition
run back to back and repetitions are interleaved, so ratios are taken between
neighbours in time. ``nox -s bench`` runs them and ``benchmark.measure.env_bench_report``
turns the JSON into ``results/bench/env_bench.md``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from benchmark.measure import env_throughput
from tests.bench.conftest import FETCH_IDS

EPISODE_STEPS = 50
ROUNDS = 20
"""Episodes timed per case and repetition (round i is always episode i)."""
REPETITIONS = 5
"""Interleaved repetitions of the whole set of step cases."""
ACTION_SEED = 20240601
ACTIONS = env_throughput.random_actions(ACTION_SEED, ROUNDS, EPISODE_STEPS)
SEEDS = list(range(1000, 1000 + ROUNDS))

STEP_CASES: list[tuple[str, str]] = [
    ("Push", "env"), ("Push", "unwrapped"), ("Push", "raw"),
    ("PickAndPlace", "env"), ("PickAndPlace", "unwrapped"), ("PickAndPlace", "raw"),
    (FETCH_IDS["Push"], "env"), (FETCH_IDS["Push"], "raw"),
    (FETCH_IDS["PickAndPlace"], "env"), (FETCH_IDS["PickAndPlace"], "raw"),
]
"""(env, mode): 'env' steps through ``gymnasium.make``'s wrappers, 'unwrapped'
calls the bare env's step, 'raw' replays the episode's controls with mj_step."""


def _episode_rounds(env, mode: str):
    """(setup, target) for pedantic: setup resets to the next seed, target runs 50 steps."""
    rounds = itertools.count()
    substeps = env_throughput.n_substeps(env)
    model, data = env_throughput.raw_model_data(env)
    if mode == "raw":
        traces = [env_throughput.record_controls(env, ACTIONS[i], SEEDS[i]) for i in range(ROUNDS)]
    # One untimed episode instead of pytest-benchmark's warm-up rounds, which
    # would shift the round -> episode mapping the report relies on.
    env_throughput.time_env_episode(env, ACTIONS[0], SEEDS[0])

    def setup():
        i = next(rounds) % ROUNDS
        env.reset(seed=SEEDS[i])
        if mode == "raw":
            return (traces[i],), {}
        return (ACTIONS[i],), {}

    if mode == "raw":
        def target(trace: env_throughput.ControlTrace) -> None:
            env_throughput.replay_controls(model, data, trace, substeps)
    elif mode == "unwrapped":
        def target(actions: np.ndarray) -> None:
            env_throughput.run_actions(env.unwrapped, actions)
    else:
        def target(actions: np.ndarray) -> None:
            env_throughput.run_actions(env, actions)
    return setup, target


@pytest.mark.parametrize(
    ("repetition", "name", "mode"),
    [(rep, name, mode) for rep in range(REPETITIONS) for name, mode in STEP_CASES],
    ids=[f"{name}-{mode}-rep{rep}" for rep in range(REPETITIONS) for name, mode in STEP_CASES],
)
def test_step_rate(benchmark, bench_envs, repetition: int, name: str, mode: str) -> None:
    """Env steps per second of one (env, mode), one repetition."""
    env = bench_envs(name)
    setup, target = _episode_rounds(env, mode)
    benchmark.group = f"{name}-{mode}"
    benchmark.extra_info.update({
        "env": name, "mode": mode, "repetition": repetition, "steps_per_round": EPISODE_STEPS,
        "substeps": env_throughput.n_substeps(env), "kind": "step",
    })
    benchmark.pedantic(target, setup=setup, rounds=ROUNDS, iterations=1, warmup_rounds=0)


@pytest.mark.parametrize("name", ["Push", "PickAndPlace", FETCH_IDS["Push"]])
def test_reset_rate(benchmark, bench_envs, name: str) -> None:
    """Seconds per ``env.reset(seed=...)`` after an episode, as in training (through
    ``gymnasium.make``'s wrappers). Back-to-back resets measure several times faster:
    after an episode every part of the reset (seeding included) runs slower, its code
    and data no longer in the CPU caches."""
    env = bench_envs(name)
    rounds = itertools.count()

    def setup() -> None:
        env_throughput.run_actions(env, ACTIONS[next(rounds) % ROUNDS])

    seeds = itertools.count()
    benchmark.group = f"{name}-reset"
    benchmark.extra_info.update({"env": name, "mode": "reset", "repetition": 0,
                                 "steps_per_round": 0, "kind": "reset"})
    env.reset(seed=0)
    benchmark.pedantic(lambda: env.reset(seed=next(seeds)), setup=setup, rounds=60,
                       iterations=1)


@pytest.mark.parametrize("name", ["Push", "PickAndPlace"])
def test_raw_replay_reproduces_the_env(bench_envs, name: str) -> None:
    """The 'raw' case simulates exactly the env's episode (so the ratio compares like with like)."""
    env = bench_envs(name)
    model, data = env_throughput.raw_model_data(env)
    trace = env_throughput.record_controls(env, ACTIONS[0], SEEDS[0])
    env.reset(seed=SEEDS[0])
    env_throughput.replay_controls(model, data, trace, env_throughput.n_substeps(env))
    np.testing.assert_array_equal(data.qpos, trace.final_qpos)
