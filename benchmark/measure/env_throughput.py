"""Step-rate measurement helpers shared by the parity report and the benchmarks.

The interesting number is not an env's steps/s alone but its ratio to the
raw physics rate of its own model under the same state distribution: the
difference is what the Python layer costs. "Raw" here is ``mj_step(nstep=20)``
with the control inputs (mocap target, actuator controls) that the env wrote
replayed from a recorded episode, one array write each per step, so the
physics sees the same states (contacts, constraint counts) as the env did.

Works for our ``tasks.gym_adapter.GoalEnv`` and for Gymnasium-Robotics'
Mujoco Fetch envs alike (only their raw ``MjModel``/``MjData`` are needed).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Sequence

import gymnasium as gym
import mujoco
import numpy as np


def raw_model_data(env: gym.Env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The ``MjModel`` and ``MjData`` an env steps (ours or Gymnasium-Robotics')."""
    inner = env.unwrapped
    if hasattr(inner, "_model") and hasattr(inner, "_data"):  # tasks.gym_adapter.GoalEnv
        return inner._model, inner._data
    if hasattr(inner, "model") and hasattr(inner, "data"):  # gymnasium_robotics MujocoRobotEnv
        return inner.model, inner.data
    raise TypeError(f"{type(inner).__name__} exposes no MuJoCo model/data")


def n_substeps(env: gym.Env) -> int:
    """Physics steps per env step."""
    inner = env.unwrapped
    for name in ("n_substeps", "_n_substeps"):
        if hasattr(inner, name):
            return int(getattr(inner, name))
    raise TypeError(f"{type(inner).__name__} does not say its number of substeps")


def random_actions(seed: int, episodes: int, steps: int) -> np.ndarray:
    """Uniform actions in [-1, 1]^4, shape (episodes, steps, 4), float32."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, size=(episodes, steps, 4)).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class ControlTrace:
    """The control inputs an env gave the physics at each step of one episode."""

    seed: int
    """Reset seed of the episode (replay starts from the same reset)."""
    mocap_pos: np.ndarray
    """(steps, nmocap, 3) mocap target positions."""
    mocap_quat: np.ndarray
    """(steps, nmocap, 4) mocap target orientations."""
    ctrl: np.ndarray
    """(steps, nu) actuator controls."""
    final_qpos: np.ndarray
    """qpos after the env's last step (to check that a replay reproduces it)."""


def record_controls(env: gym.Env, actions: np.ndarray, seed: int) -> ControlTrace:
    """Run one episode of ``actions`` from ``reset(seed)`` and record what reached the physics.

    ``mj_step`` never changes ``mocap_pos``/``mocap_quat``/``ctrl``, so reading
    them after each step gives the inputs of that step.
    """
    model, data = raw_model_data(env)
    env.reset(seed=seed)
    mocap_pos, mocap_quat, ctrl = [], [], []
    for action in actions:
        env.step(action)
        mocap_pos.append(data.mocap_pos.copy())
        mocap_quat.append(data.mocap_quat.copy())
        ctrl.append(data.ctrl.copy())
    return ControlTrace(seed, np.asarray(mocap_pos), np.asarray(mocap_quat),
                        np.asarray(ctrl).reshape(len(actions), model.nu), data.qpos.copy())


def replay_controls(model: mujoco.MjModel, data: mujoco.MjData, trace: ControlTrace,
                    substeps: int) -> None:
    """Step the physics through a trace: per step, write the recorded controls (up to
    three small array copies, ~1 us) and call ``mj_step(model, data, nstep=substeps)``.

    The mocap orientation is written only when it changes along the trace (Fetch
    rewrites it every step; ours never does). The first step's quaternion must
    already be in ``data`` (it is after the reset the trace started from).
    """
    # Views fetched once: each attribute access on MjData builds a new array object.
    data_mocap_pos, data_mocap_quat, data_ctrl = data.mocap_pos, data.mocap_quat, data.ctrl
    write_quat = bool(np.any(trace.mocap_quat != trace.mocap_quat[:1]))
    write_ctrl = model.nu > 0
    step = mujoco.mj_step
    for i in range(len(trace.mocap_pos)):
        data_mocap_pos[:] = trace.mocap_pos[i]
        if write_quat:
            data_mocap_quat[:] = trace.mocap_quat[i]
        if write_ctrl:
            data_ctrl[:] = trace.ctrl[i]
        step(model, data, nstep=substeps)


def replay_raw(env: gym.Env, trace: ControlTrace, substeps: int) -> float:
    """Reset to the trace's start, replay it with bare ``mj_step``; seconds spent stepping
    (the reset is not timed)."""
    model, data = raw_model_data(env)
    env.reset(seed=trace.seed)
    start = time.perf_counter()
    replay_controls(model, data, trace, substeps)
    return time.perf_counter() - start


def run_actions(env: gym.Env, actions: np.ndarray) -> None:
    """``env.step`` each action in turn (no reset, no bookkeeping)."""
    step = env.step
    for action in actions:
        step(action)


def time_env_episode(env: gym.Env, actions: np.ndarray, seed: int) -> tuple[float, float]:
    """(reset seconds, stepping seconds) of one episode of ``actions`` from ``reset(seed)``."""
    start = time.perf_counter()
    env.reset(seed=seed)
    reset_s = time.perf_counter() - start
    start = time.perf_counter()
    run_actions(env, actions)
    return reset_s, time.perf_counter() - start


def pin_to_one_cpu() -> int | None:
    """Pin this process to the CPU it runs on now (Linux); the CPU, or None if unsupported.

    Interleaved timings of two envs are only comparable when both ran on the
    same core; pinning also keeps the scheduler from migrating mid-measurement.
    """
    if not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[0]
    try:
        with open("/proc/self/stat") as stat:
            current = int(stat.read().rsplit(")", 1)[1].split()[36])
        if current in allowed:
            cpu = current
    except (OSError, ValueError, IndexError):
        pass
    os.sched_setaffinity(0, {cpu})
    return cpu


def median(values: Sequence[float]) -> float:
    """The median (NaN for an empty sequence)."""
    if not values:
        return math.nan
    return float(np.median(np.asarray(values, dtype=np.float64)))
