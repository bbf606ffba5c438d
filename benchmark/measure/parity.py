"""Numerical parity of our tasks with Gymnasium-Robotics FetchPush-v4 / FetchPickAndPlace-v4.

Both envs are run side by side in one process and compared on what a policy
sees: the observation layout and the per-dimension ranges under one scripted
demonstrator (``tasks.demonstrator.expert_policy`` only reads the Dict
observation, so it drives Fetch too), the success of that demonstrator and of
random actions, the reset distributions (cube start, goal, gripper), the
response to actions, when the observation is taken, and the env step rate.
Every difference found is listed with whether it is intended.

Run ``python -m benchmark.measure.parity --out results/parity`` (or ``nox -s parity``);
it writes ``report.md`` and ``parity.json`` (the raw numbers). It needs the
``fetch`` extra (gymnasium-robotics 1.4.2, which runs with MuJoCo 3.11).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

import tasks
from benchmark.common import provenance
from benchmark.common.extras import require_extra
from benchmark.common.fileio import atomic_write_text
from benchmark.measure import env_throughput
from tasks import spec as task_spec
from tasks.demonstrator import expert_policy

FETCH_IDS: dict[str, str] = {"Push": "FetchPush-v4", "PickAndPlace": "FetchPickAndPlace-v4"}
"""The Gymnasium-Robotics env each of our tasks reimplements."""

OBSERVATION_NAMES: tuple[str, ...] = (
    "grip_x", "grip_y", "grip_z",
    "object_x", "object_y", "object_z",
    "object_rel_x", "object_rel_y", "object_rel_z",
    "finger_0", "finger_1",
    "object_rot_a", "object_rot_b", "object_rot_c",
    "object_velp_rel_x", "object_velp_rel_y", "object_velp_rel_z",
    "object_velr_x", "object_velr_y", "object_velr_z",
    "grip_velp_x", "grip_velp_y", "grip_velp_z",
    "finger_vel_0", "finger_vel_1",
)
"""Names of the 25 observation entries, in order (docs/design.md section 2).

finger_0/1 are our left/right finger joints and Fetch's r/l finger joints
(its joint order); the gripper is symmetric so the two read alike.
"""

OBSERVATION_GROUPS: tuple[tuple[str, slice, str], ...] = (
    ("grip position", slice(0, 3), "grip site, world frame (m)"),
    ("object position", slice(3, 6), "cube centre, world frame (m)"),
    ("object - grip", slice(6, 9), "relative position (m)"),
    ("finger positions", slice(9, 11), "finger joint qpos (m)"),
    ("object orientation", slice(11, 14), "Euler angles, Fetch's mat2euler convention (rad)"),
    ("object vel - grip vel", slice(14, 17), "linear velocity difference x dt (m per step)"),
    ("object angular vel", slice(17, 20), "world frame, x dt (rad per step)"),
    ("grip velocity", slice(20, 23), "x dt (m per step)"),
    ("finger velocities", slice(23, 25), "finger joint qvel x dt (m per step)"),
)
"""The observation's blocks: name, slice, meaning and unit."""

SITE_NAMES: dict[str, tuple[str, str]] = {
    "ours": ("gripper/grip", "block/center"),
    "fetch": ("robot0:grip", "object0"),
}
"""Grip and cube-centre site names in each model."""

GEOM_NAMES: dict[str, dict[str, str]] = {
    "ours": {"finger": "gripper/left_finger_geom", "cube": "block/geom"},
    "fetch": {"finger": "robot0:l_gripper_finger_link", "cube": "object0"},
}
"""A finger geom and the cube geom in each model (for their contact parameters)."""

FINGER_GEOMS: dict[str, tuple[str, str]] = {
    "ours": ("gripper/left_finger_geom", "gripper/right_finger_geom"),
    "fetch": ("robot0:l_gripper_finger_link", "robot0:r_gripper_finger_link"),
}
"""Both finger geoms of each model."""

FINGER_JOINTS: dict[str, tuple[str, str]] = {
    "ours": ("gripper/left_finger_joint", "gripper/right_finger_joint"),
    "fetch": ("robot0:l_gripper_finger_joint", "robot0:r_gripper_finger_joint"),
}
"""Both finger joints of each model."""


@dataclasses.dataclass(frozen=True)
class ParityConfig:
    """How much of each comparison to run (the defaults take a few minutes on one core)."""

    demo_episodes: int = 200
    """Episodes of the scripted demonstrator per env."""
    random_episodes: int = 200
    """Episodes of uniform random actions per env."""
    zero_episodes: int = 100
    """Episodes of the zero action per env (the 'do nothing' success rate)."""
    resets: int = 1000
    """Resets per env for the start and goal distributions."""
    speed_repetitions: int = 7
    """Interleaved repetitions of the step-rate measurement."""
    speed_episodes: int = 10
    """Episodes (of 50 random-action steps) per env per repetition."""
    seed: int = 0
    """Root seed: episode seeds and random actions derive from it."""
    pin_cpu: bool = True
    """Pin the process to one CPU while timing (both envs then share that core)."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.type == "int" and field.name != "seed" and value < 1:
                raise ValueError(f"ParityConfig.{field.name} must be >= 1; got {value}")


QUICK = ParityConfig(demo_episodes=10, random_episodes=10, zero_episodes=5, resets=50,
                     speed_repetitions=2, speed_episodes=2)
"""A seconds-long configuration for smoke tests."""


# -- envs -------------------------------------------------------------------
def register_fetch() -> None:
    """Register the Gymnasium-Robotics envs; ``MissingExtraError`` (one line naming the
    ``fetch`` extra) if it is not installed."""
    gym.register_envs(require_extra("gymnasium_robotics", "fetch", "the parity check"))


def make_env(task: str, kind: str) -> gym.Env:
    """Our env (``kind='ours'``) or Fetch's for a task, through ``gymnasium.make``."""
    if kind == "ours":
        return tasks.make(task)
    register_fetch()
    return gym.make(FETCH_IDS[task])


def make_pair(task: str) -> dict[str, gym.Env]:
    """Our env and Fetch's for a task, both through ``gymnasium.make`` (50-step limit)."""
    return {kind: make_env(task, kind) for kind in ("ours", "fetch")}


def episode_seeds(config: ParityConfig, purpose: str, count: int) -> list[int]:
    """``count`` reset seeds for one purpose, derived from the root seed (same for both envs)."""
    purposes = ("demo", "random", "zero", "reset", "speed", "actions")
    sequence = np.random.SeedSequence([config.seed, purposes.index(purpose)])
    return [int(s) for s in sequence.generate_state(count, dtype=np.uint32)]


# -- statistics -------------------------------------------------------------
def summary(values: np.ndarray) -> dict[str, list[float] | float]:
    """min, max, mean, std over the first axis (lists for vectors, floats for scalars)."""
    values = np.asarray(values, dtype=np.float64)
    out = {
        "min": values.min(axis=0), "max": values.max(axis=0),
        "mean": values.mean(axis=0), "std": values.std(axis=0),
    }
    return {key: (value.tolist() if np.ndim(value) else float(value)) for key, value in out.items()}


def ks_statistic(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample Kolmogorov-Smirnov statistic: the largest gap between the empirical CDFs."""
    a, b = np.sort(np.asarray(a, dtype=np.float64)), np.sort(np.asarray(b, dtype=np.float64))
    grid = np.concatenate([a, b])
    cdf_a = np.searchsorted(a, grid, side="right") / a.size
    cdf_b = np.searchsorted(b, grid, side="right") / b.size
    return float(np.abs(cdf_a - cdf_b).max())


def ks_critical_value(n: int, m: int, alpha: float = 0.01) -> float:
    """Asymptotic critical value of the two-sample KS statistic at level ``alpha``."""
    return math.sqrt(-0.5 * math.log(alpha / 2.0)) * math.sqrt((n + m) / (n * m))


def dimension_agreement(ours: dict[str, list[float]], fetch: dict[str, list[float]],
                        index: int) -> tuple[float, str]:
    """(standardised mean difference, verdict) of one observation dimension.

    The difference of means is divided by the larger standard deviation; a
    dimension 'agrees' when that is below 0.25 and the standard deviations are
    within a factor 2 (both near zero counts as agreeing).
    """
    mean_o, mean_f = ours["mean"][index], fetch["mean"][index]
    std_o, std_f = ours["std"][index], fetch["std"][index]
    scale = max(std_o, std_f)
    if scale < 1e-9:
        return 0.0, "agrees" if abs(mean_o - mean_f) < 1e-6 else "differs"
    smd = (mean_o - mean_f) / scale
    ratio_ok = min(std_o, std_f) >= 0.5 * scale
    return float(smd), "agrees" if abs(smd) < 0.25 and ratio_ok else "differs"


# -- rollouts -----------------------------------------------------------------
Policy = Callable[[dict[str, np.ndarray]], np.ndarray]


class _EndOfStepProbe:
    """Where the grip site and cube really are at the end of a step.

    Recomputes positions from the current qpos into a scratch ``MjData`` (the
    env's own data is left untouched), so the lag of an observation taken from
    values computed earlier in the step can be measured.
    """

    def __init__(self, env: gym.Env, kind: str) -> None:
        self.model, self.data = env_throughput.raw_model_data(env)
        self.scratch = mujoco.MjData(self.model)
        grip, cube = SITE_NAMES[kind]
        self.grip_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, grip)
        self.cube_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, cube)
        if self.grip_id < 0 or self.cube_id < 0:
            raise RuntimeError(f"sites {grip!r}/{cube!r} not found in the {kind} model")

    def lag_m(self, observation: np.ndarray) -> tuple[float, float]:
        """(grip, cube) distance between the observation and the end-of-step positions (m)."""
        self.scratch.qpos[:] = self.data.qpos
        self.scratch.mocap_pos[:] = self.data.mocap_pos
        self.scratch.mocap_quat[:] = self.data.mocap_quat
        mujoco.mj_kinematics(self.model, self.scratch)
        sites = self.scratch.site_xpos
        return (float(np.linalg.norm(observation[0:3] - sites[self.grip_id])),
                float(np.linalg.norm(observation[3:6] - sites[self.cube_id])))


TIPPED_TILT_RAD = 0.5
"""A cube whose top face tilts more than this from vertical counts as tipped over."""


def cube_tilt_rad(observations: np.ndarray) -> np.ndarray:
    """Tilt of the cube's z axis from vertical, from the observation's Euler angles.

    With R = Rx(a) Ry(b) Rz(c), the z component of the cube's z axis is cos(a) cos(b).
    """
    rot_a, rot_b = observations[:, 11], observations[:, 12]
    return np.arccos(np.clip(np.cos(rot_a) * np.cos(rot_b), -1.0, 1.0))


class _CubeContacts:
    """Counts which geoms touch the cube, step by step."""

    def __init__(self, env: gym.Env, kind: str) -> None:
        self.model, self.data = env_throughput.raw_model_data(env)
        self.cube = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM,
                                      GEOM_NAMES[kind]["cube"])

    def _name(self, geom: int) -> str:
        name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, geom)
        if name:
            return name
        body = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY,
                                 self.model.geom_bodyid[geom])
        return f"{body} (body)"

    def add(self, counts: dict[str, int]) -> None:
        """Add the current contacts with the cube to ``counts`` (by partner geom name)."""
        contact = self.data.contact
        for i in range(self.data.ncon):
            g1, g2 = int(contact.geom1[i]), int(contact.geom2[i])
            if self.cube in (g1, g2):
                name = self._name(g2 if g1 == self.cube else g1)
                counts[name] = counts.get(name, 0) + 1


def rollouts(env: gym.Env, kind: str, policy_factory: Callable[[int], Policy],
             seeds: Sequence[int], max_failures_listed: int = 20) -> dict[str, Any]:
    """Episodes from ``reset(seed)`` for each seed; observation statistics and outcomes.

    ``policy_factory(seed)`` gives the policy of one episode (so random actions
    can be seeded per episode and be the same on both envs). Failed episodes
    are described (cube tipped over? off the table? what touched it?) so a
    difference in success can be explained.
    """
    model, data = env_throughput.raw_model_data(env)
    probe = _EndOfStepProbe(env, kind)
    contacts = _CubeContacts(env, kind)
    observations, successes, returns, final_distances, first_success = [], [], [], [], []
    grip_lag, cube_lag, ncon, nefc, tipped, off_table, failures = [], [], [], [], [], [], []
    for seed in seeds:
        policy = policy_factory(seed)
        obs, _ = env.reset(seed=seed)
        episode_return, first, info = 0.0, None, {}
        episode = [obs["observation"].copy()]
        touches: dict[str, int] = {}
        for step in range(task_spec.PUSH.episode_steps):
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            episode_return += float(reward)
            episode.append(obs["observation"].copy())
            lag = probe.lag_m(obs["observation"])
            grip_lag.append(lag[0])
            cube_lag.append(lag[1])
            ncon.append(data.ncon)
            nefc.append(data.nefc)
            contacts.add(touches)
            if first is None and bool(info["is_success"]):
                first = step + 1
            if terminated or truncated:
                break
        episode_obs = np.asarray(episode)
        observations.append(episode_obs)
        max_tilt = float(cube_tilt_rad(episode_obs).max())
        min_cube_z = float(episode_obs[:, 5].min())
        tipped.append(max_tilt > TIPPED_TILT_RAD)
        off_table.append(min_cube_z < task_spec.TABLE_TOP_Z)
        success = bool(info["is_success"])
        distance = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        successes.append(success)
        returns.append(episode_return)
        final_distances.append(distance)
        first_success.append(first)
        if not success and len(failures) < max_failures_listed:
            failures.append({
                "seed": int(seed), "final_distance_m": distance, "max_cube_tilt_rad": max_tilt,
                "min_cube_z_m": min_cube_z, "cube_contacts": touches,
            })
    reached = [f for f in first_success if f is not None]
    failed = [not s for s in successes]
    return {
        "episodes": len(seeds),
        "success_rate": float(np.mean(successes)),
        "ever_success_rate": len(reached) / len(seeds),
        "mean_return": float(np.mean(returns)),
        "mean_final_distance_m": float(np.mean(final_distances)),
        "mean_first_success_step": float(np.mean(reached)) if reached else None,
        "cube_tipped_fraction": float(np.mean(tipped)),
        "cube_off_table_fraction": float(np.mean(off_table)),
        "failed_episodes": int(sum(failed)),
        "failed_with_cube_tipped": int(sum(f and t for f, t in zip(failed, tipped, strict=True))),
        "failed_with_cube_off_table": int(sum(f and o for f, o in zip(failed, off_table,
                                                                       strict=True))),
        "failures": failures,
        "observation": summary(np.concatenate(observations)),
        "observation_count": int(sum(len(o) for o in observations)),
        "grip_lag_m": {"mean": float(np.mean(grip_lag)), "max": float(np.max(grip_lag))},
        "cube_lag_m": {"mean": float(np.mean(cube_lag)), "max": float(np.max(cube_lag))},
        "contacts_per_step": float(np.mean(ncon)),
        "constraint_rows_per_step": float(np.mean(nefc)),
        "model_nv": int(model.nv),
    }


def expert_factory(task: str) -> Callable[[int], Policy]:
    """The scripted demonstrator, the same for every episode."""
    policy = expert_policy(task)
    return lambda seed: policy


def random_factory(seed: int) -> Policy:
    """Uniform random actions seeded by the episode seed (identical on both envs)."""
    rng = np.random.default_rng(seed)
    return lambda obs: rng.uniform(-1.0, 1.0, size=4).astype(np.float32)


def zero_factory(seed: int) -> Policy:
    """The zero action: the gripper holds still."""
    action = np.zeros(4, dtype=np.float32)
    return lambda obs: action


# -- reset distributions ------------------------------------------------------
def reset_samples(env: gym.Env, seeds: Sequence[int]) -> dict[str, np.ndarray]:
    """Gripper position, cube start, goal and initial velocities over resets."""
    grip, cube, goal, velocity, fingers, infos = [], [], [], [], [], []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        flat = obs["observation"]
        grip.append(flat[0:3].copy())
        cube.append(flat[3:6].copy())
        goal.append(obs["desired_goal"].copy())
        velocity.append(np.abs(flat[14:25]).max())
        fingers.append(flat[9:11].copy())
        infos.append(sorted(info))
    return {
        "grip": np.asarray(grip), "cube": np.asarray(cube), "goal": np.asarray(goal),
        "max_abs_velocity_obs": np.asarray(velocity), "fingers": np.asarray(fingers),
        "info_keys": infos[0],
    }


def reset_distribution(samples: dict[str, np.ndarray], rest_z: float) -> dict[str, Any]:
    """Summary statistics of one env's reset samples (``rest_z``: its table-resting height)."""
    cube_xy_offset = samples["cube"][:, :2] - samples["grip"][:, :2]
    return {
        "resets": len(samples["goal"]),
        "initial_grip": summary(samples["grip"]),
        "initial_fingers": summary(samples["fingers"]),
        "cube_start": summary(samples["cube"]),
        "goal": summary(samples["goal"]),
        "goal_in_air_fraction": float(np.mean(samples["goal"][:, 2] > rest_z + 1e-6)),
        "goal_height_above_rest": summary(samples["goal"][:, 2] - rest_z),
        "min_cube_grip_xy_m": float(np.linalg.norm(cube_xy_offset, axis=1).min()),
        "initial_max_abs_velocity_obs": float(samples["max_abs_velocity_obs"].max()),
        "reset_info_keys": samples["info_keys"],
    }


def reset_comparison(ours: dict[str, np.ndarray], fetch: dict[str, np.ndarray],
                     centres: dict[str, np.ndarray]) -> dict[str, Any]:
    """KS statistics per coordinate, and the seed-for-seed differences (same seeds on both).

    ``centres`` holds each env's sampling centre (the gripper position its samplers
    draw around); offsets from it should agree to rounding when both envs draw
    the same random numbers in the same order.
    """
    n = len(ours["goal"])
    out: dict[str, Any] = {"ks_critical_1pct": ks_critical_value(n, n)}
    for key in ("cube", "goal"):
        out[f"ks_{key}"] = [ks_statistic(ours[key][:, i], fetch[key][:, i]) for i in range(3)]
        diff = np.abs(ours[key] - fetch[key]).max(axis=0)
        out[f"seed_for_seed_max_abs_diff_{key}"] = diff.tolist()
        offset_o = ours[key][:, :2] - centres["ours"][:2]
        offset_f = fetch[key][:, :2] - centres["fetch"][:2]
        out[f"seed_for_seed_max_abs_diff_{key}_xy_offset"] = (
            np.abs(offset_o - offset_f).max(axis=0).tolist())
    return out


def sampling_centre(env: gym.Env, kind: str, task: str) -> np.ndarray:
    """The gripper position an env's cube and goal samplers draw around."""
    if kind == "fetch":
        return np.asarray(env.unwrapped.initial_gripper_xpos, dtype=np.float64)
    return np.asarray(task_spec.get_spec(task).initial_gripper_pos, dtype=np.float64)


def fetch_rest_height(env: gym.Env) -> float:
    """Gymnasium-Robotics' goal height for table goals: the cube's settled z at set-up."""
    return float(env.unwrapped.height_offset)


# -- action response --------------------------------------------------------
def action_response(env: gym.Env, seed: int, grasping: bool) -> dict[str, Any]:
    """How far the grip moves per step under constant unit actions, and how fingers respond.

    From ``reset(seed)``: 10 zero steps (drift while holding), 4 steps of +z,
    4 steps of -x; on PickAndPlace then 3 steps opening and 3 closing.
    """
    obs, _ = env.reset(seed=seed)
    start = obs["observation"][0:3].copy()

    def run(action: Sequence[float], steps: int) -> list[np.ndarray]:
        nonlocal obs
        out = []
        for _ in range(steps):
            obs, *_ = env.step(np.asarray(action, dtype=np.float32))
            out.append(obs["observation"].copy())
        return out

    hold = run([0, 0, 0, 0], 10)
    hold_drift = float(np.linalg.norm(hold[-1][0:3] - start))
    cube_settled_z = float(hold[-1][5])
    before = hold[-1][0:3]
    up = run([0, 0, 1, 0], 4)
    z_steps = np.diff([before[2], *[o[2] for o in up]]).tolist()
    back = run([-1, 0, 0, 0], 4)
    x_steps = np.diff([up[-1][0], *[o[0] for o in back]]).tolist()
    result: dict[str, Any] = {
        "hold_drift_10_steps_m": hold_drift,
        "cube_settled_z_m": cube_settled_z,
        "dz_per_step_m": z_steps,
        "dx_per_step_m": x_steps,
    }
    if grasping:
        opening = run([0, 0, 0, 1], 3)
        closing = run([0, 0, 0, -1], 3)
        result["finger_sum_opening_m"] = [float(o[9] + o[10]) for o in opening]
        result["finger_sum_closing_m"] = [float(o[9] + o[10]) for o in closing]
    return result


# -- model facts ------------------------------------------------------------
def model_facts(env: gym.Env) -> dict[str, Any]:
    """Sizes and solver options of the compiled model, and the env's spaces and limits."""
    model, _ = env_throughput.raw_model_data(env)
    option = model.opt
    return {
        "nq": int(model.nq), "nv": int(model.nv), "nu": int(model.nu),
        "nbody": int(model.nbody), "ngeom": int(model.ngeom), "neq": int(model.neq),
        "nmocap": int(model.nmocap),
        "timestep_s": float(option.timestep), "substeps": env_throughput.n_substeps(env),
        "integrator": mujoco.mjtIntegrator(option.integrator).name,
        "cone": mujoco.mjtCone(option.cone).name,
        "solver": mujoco.mjtSolver(option.solver).name,
        "iterations": int(option.iterations), "noslip_iterations": int(option.noslip_iterations),
        "max_episode_steps": env.spec.max_episode_steps if env.spec else None,
        "action_space": repr(env.action_space),
        "observation_shape": list(env.observation_space["observation"].shape),
        "observation_dtype": str(env.observation_space["observation"].dtype),
    }


def contact_facts(env: gym.Env, kind: str) -> dict[str, dict[str, Any]]:
    """Contact parameters and body mass of a finger geom and of the cube geom."""
    model, _ = env_throughput.raw_model_data(env)
    out = {}
    for part, name in GEOM_NAMES[kind].items():
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if geom < 0:
            raise RuntimeError(f"geom {name!r} not found in the {kind} model")
        out[part] = {
            "half_sizes_sorted_m": sorted(float(v) for v in model.geom_size[geom]),
            "friction": model.geom_friction[geom].tolist(),
            "condim": int(model.geom_condim[geom]),
            "solref": model.geom_solref[geom].tolist(),
            "solimp": model.geom_solimp[geom][:3].tolist(),
            "margin": float(model.geom_margin[geom]),
            "body_mass_kg": float(model.body_mass[model.geom_bodyid[geom]]),
        }
    return out


def finger_geometry(env: gym.Env, kind: str, seed: int) -> dict[str, float]:
    """Where the closed fingers' boxes are relative to the grip site, just after a reset.

    ``below_grip_m``: how far the fingertips reach below the grip site (m);
    ``inner_gap_m``: the gap between the two fingers' inner faces (m);
    ``hand_tilt_deg``: tilt of the grip frame from its nominal downward pose.
    """
    model, data = env_throughput.raw_model_data(env)
    env.reset(seed=seed)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, SITE_NAMES[kind][0])
    lows, faces = [], []
    for name in FINGER_GEOMS[kind]:
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        half = np.abs(data.geom_xmat[geom].reshape(3, 3)) @ model.geom_size[geom]
        low = data.geom_xpos[geom] - half - data.site_xpos[site]
        high = data.geom_xpos[geom] + half - data.site_xpos[site]
        lows.append(float(low[2]))
        faces.append((float(low[1]), float(high[1])))
    faces.sort()
    # The finger box's long axis is the hand's vertical axis (site frames differ
    # between the models, the finger boxes do not).
    geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, FINGER_GEOMS[kind][0])
    long_axis = data.geom_xmat[geom].reshape(3, 3)[:, int(np.argmax(model.geom_size[geom]))]
    tilt = math.degrees(math.acos(min(1.0, abs(float(long_axis[2])))))
    return {"below_grip_m": -min(lows), "inner_gap_m": faces[1][0] - faces[0][1],
            "hand_tilt_deg": tilt}


def step_types(env: gym.Env, seed: int) -> dict[str, str]:
    """Python types of the reward and ``info['is_success']`` a step returns."""
    env.reset(seed=seed)
    _, reward, _, _, info = env.step(np.zeros(4, dtype=np.float32))
    return {"reward": type(reward).__name__, "is_success": type(info["is_success"]).__name__}


def layout_checks(env: gym.Env, seeds: Sequence[int], policy: Policy) -> dict[str, float]:
    """Largest violations of the layout's identities along demonstrator episodes.

    object_rel = object - grip; achieved_goal = object position; the compute_reward of
    a batch matches the per-step reward.
    """
    rel_error, ag_error, reward_error = 0.0, 0.0, 0.0
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        achieved, desired, rewards = [], [], []
        for _ in range(task_spec.PUSH.episode_steps):
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            flat = obs["observation"]
            rel_error = max(rel_error, float(np.abs(flat[6:9] - (flat[3:6] - flat[0:3])).max()))
            ag_error = max(ag_error, float(np.abs(obs["achieved_goal"] - flat[3:6]).max()))
            achieved.append(obs["achieved_goal"])
            desired.append(obs["desired_goal"])
            rewards.append(float(reward))
            if terminated or truncated:
                break
        batch = env.unwrapped.compute_reward(np.asarray(achieved), np.asarray(desired), None)
        reward_error = max(reward_error, float(np.abs(np.asarray(batch) - rewards).max()))
    return {"object_rel_identity": rel_error, "achieved_goal_identity": ag_error,
            "compute_reward_vs_step_reward": reward_error}


# -- cause checks for the Push demonstrator gap ------------------------------
def _set_finger_contacts(env: gym.Env, kind: str, solref: Sequence[float],
                         solimp: Sequence[float]) -> None:
    model, _ = env_throughput.raw_model_data(env)
    for name in FINGER_GEOMS[kind]:
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        model.geom_solref[geom] = solref
        model.geom_solimp[geom][:3] = solimp


def _hold_fingers_by_limit(env: gym.Env, kind: str) -> None:
    model, _ = env_throughput.raw_model_data(env)
    for name in FINGER_JOINTS[kind]:
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        model.jnt_range[joint] = [0.0, 1e-5]


def _lower_fingers(env: gym.Env, kind: str, depth_m: float) -> None:
    model, _ = env_throughput.raw_model_data(env)
    for name in FINGER_GEOMS[kind]:
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        model.geom_pos[geom][2] -= depth_m


def tipping_checks(task: str, seeds: Sequence[int]) -> list[dict[str, Any]]:
    """The demonstrator on variants of each model, each changing one suspected cause.

    Each variant edits a freshly made env's compiled model in memory (nothing
    is written back): Fetch's fingers given our contact softness; Fetch's
    fingers held at 0 by their joint limit during the step (as our equality
    does) instead of only being reset after it; our fingers lowered to reach as
    far below the grip site as Fetch's do. Returns success and cube-tipped rates.
    """
    pair = make_pair(task)
    ours_contact = contact_facts(pair["ours"], "ours")["finger"]
    geometry = {kind: finger_geometry(env, kind, 0) for kind, env in pair.items()}
    for env in pair.values():
        env.close()
    extra_depth = geometry["fetch"]["below_grip_m"] - geometry["ours"]["below_grip_m"]
    variants: list[tuple[str, str, Callable[[gym.Env], None]]] = [
        ("Fetch, fingers with our contact solref/solimp", "fetch",
         lambda env: _set_finger_contacts(env, "fetch", ours_contact["solref"],
                                          ours_contact["solimp"])),
        ("Fetch, fingers held at 0 by their joint limit", "fetch",
         lambda env: _hold_fingers_by_limit(env, "fetch")),
        (f"ours, fingers lowered {extra_depth * 1e3:.1f} mm (Fetch's fingertip depth)", "ours",
         lambda env: _lower_fingers(env, "ours", extra_depth)),
    ]
    out = []
    for label, kind, edit in variants:
        env = make_env(task, kind)
        edit(env)
        outcome = rollouts(env, kind, expert_factory(task), seeds, max_failures_listed=0)
        env.close()
        out.append({"variant": label, "env": kind,
                    "success_rate": outcome["success_rate"],
                    "cube_tipped_fraction": outcome["cube_tipped_fraction"],
                    "cube_off_table_fraction": outcome["cube_off_table_fraction"]})
    return out


# -- step rate --------------------------------------------------------------
def step_rates(pair: dict[str, gym.Env], config: ParityConfig) -> dict[str, Any]:
    """Env and raw-physics steps/s of both envs, measured side by side.

    The same random-action episodes from the same reset seeds are timed
    through ``env.step`` and as a bare ``mj_step`` replay of the controls that
    env wrote (``benchmark.measure.env_throughput``). Timing is interleaved per episode (env
    order alternating between repetitions), so the four timings of an episode
    lie milliseconds apart. On a shared machine interference only adds time,
    so the headline rate takes, per episode, the fastest repetition and sums
    over episodes; per-repetition rates are kept to show the spread.
    """
    seeds = episode_seeds(config, "speed", config.speed_episodes)
    actions = env_throughput.random_actions(
        episode_seeds(config, "actions", 1)[0], config.speed_episodes,
        task_spec.PUSH.episode_steps,
    )
    traces = {kind: [env_throughput.record_controls(env, actions[i], seed)
                     for i, seed in enumerate(seeds)] for kind, env in pair.items()}
    kinds = list(pair)
    shape = (config.speed_repetitions, len(seeds))
    timings = {f"{kind}_{mode}": np.zeros(shape) for kind in kinds
               for mode in ("env", "raw", "reset")}
    for rep in range(config.speed_repetitions):
        order = kinds if rep % 2 == 0 else kinds[::-1]
        for i, seed in enumerate(seeds):
            for kind in order:
                env = pair[kind]
                reset_s, step_s = env_throughput.time_env_episode(env, actions[i], seed)
                raw_s = env_throughput.replay_raw(env, traces[kind][i],
                                                  env_throughput.n_substeps(env))
                timings[f"{kind}_env"][rep, i] = step_s
                timings[f"{kind}_raw"][rep, i] = raw_s
                timings[f"{kind}_reset"][rep, i] = reset_s
    steps = actions.shape[1] * len(seeds)

    def rates(per_rep_episode_s: np.ndarray) -> dict[str, Any]:
        return {"best": steps / float(per_rep_episode_s.min(axis=0).sum()),
                "per_rep": (steps / per_rep_episode_s.sum(axis=1)).tolist()}

    out: dict[str, Any] = {"steps_per_repetition_per_env": steps,
                           "repetitions": config.speed_repetitions}
    for kind in kinds:
        out[f"{kind}_env_steps_per_s"] = rates(timings[f"{kind}_env"])
        out[f"{kind}_raw_steps_per_s"] = rates(timings[f"{kind}_raw"])
        out[f"{kind}_reset_ms"] = {
            "best": 1e3 * float(timings[f"{kind}_reset"].min(axis=0).mean()),
            "per_rep": (1e3 * timings[f"{kind}_reset"].mean(axis=1)).tolist()}

    def ratio(num: str, den: str) -> dict[str, Any]:
        return {"best": out[num]["best"] / out[den]["best"],
                "per_rep": [a / b for a, b in zip(out[num]["per_rep"], out[den]["per_rep"],
                                                  strict=True)]}

    out["ours_env_over_fetch_env"] = ratio("ours_env_steps_per_s", "fetch_env_steps_per_s")
    out["ours_env_over_raw"] = ratio("ours_env_steps_per_s", "ours_raw_steps_per_s")
    out["fetch_env_over_raw"] = ratio("fetch_env_steps_per_s", "fetch_raw_steps_per_s")
    out["ours_raw_over_fetch_raw"] = ratio("ours_raw_steps_per_s", "fetch_raw_steps_per_s")
    return out


# -- the whole comparison ---------------------------------------------------
def compare_task(task: str, config: ParityConfig,
                 log: Callable[[str], None] = print) -> dict[str, Any]:
    """Every comparison for one task; the raw numbers as plain data."""
    pair = make_pair(task)
    result: dict[str, Any] = {"task": task, "fetch_id": FETCH_IDS[task]}
    result["model"] = {kind: model_facts(env) for kind, env in pair.items()}
    result["contact"] = {kind: contact_facts(env, kind) for kind, env in pair.items()}
    result["finger_geometry"] = {
        kind: finger_geometry(env, kind, config.seed) for kind, env in pair.items()
    }
    result["step_types"] = {kind: step_types(env, config.seed) for kind, env in pair.items()}
    demo_seeds = episode_seeds(config, "demo", config.demo_episodes)
    expert = expert_policy(task)
    result["layout_checks"] = {
        kind: layout_checks(env, demo_seeds[:5], expert) for kind, env in pair.items()
    }
    log(f"{task}: demonstrator, {config.demo_episodes} episodes per env")
    result["demonstrator"] = {
        kind: rollouts(env, kind, expert_factory(task), demo_seeds) for kind, env in pair.items()
    }
    log(f"{task}: random and zero actions")
    random_seeds = episode_seeds(config, "random", config.random_episodes)
    result["random"] = {
        kind: rollouts(env, kind, random_factory, random_seeds) for kind, env in pair.items()
    }
    zero_seeds = episode_seeds(config, "zero", config.zero_episodes)
    result["zero_action"] = {
        kind: rollouts(env, kind, zero_factory, zero_seeds) for kind, env in pair.items()
    }
    log(f"{task}: {config.resets} resets per env")
    reset_seeds = episode_seeds(config, "reset", config.resets)
    samples = {kind: reset_samples(env, reset_seeds) for kind, env in pair.items()}
    rest_z = {"ours": task_spec.OBJECT_REST_Z, "fetch": fetch_rest_height(pair["fetch"])}
    result["goal_rest_z_m"] = rest_z
    result["resets"] = {kind: reset_distribution(samples[kind], rest_z[kind]) for kind in pair}
    centres = {kind: sampling_centre(env, kind, task) for kind, env in pair.items()}
    result["sampling_centre"] = {kind: centre.tolist() for kind, centre in centres.items()}
    result["reset_comparison"] = reset_comparison(samples["ours"], samples["fetch"], centres)
    grasping = not task_spec.get_spec(task).gripper_blocked
    result["action_response"] = {
        kind: action_response(env, config.seed, grasping) for kind, env in pair.items()
    }
    if task_spec.get_spec(task).gripper_blocked:
        log(f"{task}: cube-tipping cause checks")
        result["tipping_checks"] = tipping_checks(task, demo_seeds)
    log(f"{task}: step rates, {config.speed_repetitions} interleaved repetitions")
    result["step_rate"] = step_rates(pair, config)
    for env in pair.values():
        env.close()
    return result


def run_parity(config: ParityConfig, task_names: Sequence[str] = tuple(FETCH_IDS),
               command: Sequence[str] | None = None,
               log: Callable[[str], None] = print) -> dict[str, Any]:
    """The parity comparison of each task with its Fetch counterpart, with provenance."""
    register_fetch()
    started = time.perf_counter()
    pinned = env_throughput.pin_to_one_cpu() if config.pin_cpu else None
    facts = provenance.collect(command)
    results = {
        "schema_version": 1,
        "provenance": facts,
        "config": dataclasses.asdict(config),
        "pinned_cpu": pinned,
        "tasks": {task: compare_task(task, config, log) for task in task_names},
    }
    results["wall_s"] = time.perf_counter() - started
    results["differences"] = differences(results)
    return results


# -- differences ------------------------------------------------------------
def _fmt_vec(values: Sequence[float], fmt: str = ".4f") -> str:
    return "(" + ", ".join(format(v, fmt) for v in values) + ")"


def _max_abs_diff(a: Sequence[float], b: Sequence[float]) -> float:
    return max(abs(x - y) for x, y in zip(a, b, strict=True))


def differences(results: dict[str, Any]) -> list[dict[str, str]]:
    """Every difference found, with the measured numbers, and whether it is intended."""
    rows: list[dict[str, str]] = []
    by_task = results["tasks"]

    def add(what: str, ours: str, fetch: str, intended: str, why: str) -> None:
        rows.append({"what": what, "ours": ours, "fetch": fetch, "intended": intended, "why": why})

    any_task = next(iter(by_task.values()))
    mo, mf = any_task["model"]["ours"], any_task["model"]["fetch"]
    add("robot model",
        f"free hand on 3 world-aligned slide joints + 2 finger slides (nq {mo['nq']}, "
        f"nv {mo['nv']}, {mo['nbody']} bodies, {mo['ngeom']} geoms)",
        f"Fetch robot: base slides, torso, head, 7-DoF arm, 2 fingers (nq {mf['nq']}, "
        f"nv {mf['nv']}, {mf['nbody']} bodies, {mf['ngeom']} geoms)",
        "yes",
        "Fetch drives its arm only through the mocap weld, its joints are never actuated; "
        "the hand alone reproduces the controlled motion (docs/design.md section 2)")
    add("gripper orientation",
        "no rotational DoF: always pointing down", "mocap quaternion fixed to (1, 0, 1, 0) "
        "each step, held by the weld", "yes", "same downward orientation; ours cannot tilt")
    for task, r in by_task.items():
        rate = {key: value["best"] for key, value in r["step_rate"].items()
                if isinstance(value, dict)}
        add(f"{task}: physics cost per env step",
            f"raw {rate['ours_raw_steps_per_s']:.0f} env steps/s, "
            f"{r['demonstrator']['ours']['contacts_per_step']:.1f} contacts, "
            f"{r['demonstrator']['ours']['constraint_rows_per_step']:.0f} constraint rows "
            "(demonstrator)",
            f"raw {rate['fetch_raw_steps_per_s']:.0f} env steps/s, "
            f"{r['demonstrator']['fetch']['contacts_per_step']:.1f} contacts, "
            f"{r['demonstrator']['fetch']['constraint_rows_per_step']:.0f} constraint rows",
            "yes (consequence of the robot model)",
            f"ours/Fetch raw physics rate {rate['ours_raw_over_fetch_raw']:.2f}x")
        ro, rf = r["resets"]["ours"], r["resets"]["fetch"]
        add(f"{task}: initial gripper position",
            _fmt_vec(ro["initial_grip"]["mean"]), _fmt_vec(rf["initial_grip"]["mean"]),
            "yes",
            "the spec rounds Fetch's settled start to 0.1 mm; max difference "
            f"{_max_abs_diff(ro['initial_grip']['mean'], rf['initial_grip']['mean']) * 1e3:.2f} mm")
        add(f"{task}: velocities at reset",
            f"at rest (max |velocity entry| {ro['initial_max_abs_velocity_obs']:.1e})",
            f"still moving from its set-up steps (max |velocity entry| "
            f"{rf['initial_max_abs_velocity_obs']:.1e} per step)",
            "yes", "Fetch restores the state after its 10 set-up steps, velocities included; "
            "ours starts at rest. Gone after a step or two")
        zo, zf = r["goal_rest_z_m"]["ours"], r["goal_rest_z_m"]["fetch"]
        ao, af = r["action_response"]["ours"], r["action_response"]["fetch"]
        add(f"{task}: table goal height",
            f"{zo:.5f} m (spec: table top + half cube); cube settles at "
            f"{ao['cube_settled_z_m']:.5f}",
            f"{zf:.5f} m (the cube's settled z at set-up); cube settles at "
            f"{af['cube_settled_z_m']:.5f}",
            "yes", f"{(zo - zf) * 1e3:.2f} mm, far inside the 5 cm success radius")
        lo, lf = r["demonstrator"]["ours"], r["demonstrator"]["fetch"]
        add(f"{task}: when the observation is taken",
            f"end of step, from qpos/qvel (grip lag mean {lo['grip_lag_m']['mean'] * 1e3:.3f} mm)",
            "site positions/Jacobians from the last substep's forward pass"
            + (", refreshed by the blocked-gripper callback's mj_forward" if task == "Push" else "")
            + f" (grip lag mean {lf['grip_lag_m']['mean'] * 1e3:.3f} mm, "
            f"max {lf['grip_lag_m']['max'] * 1e3:.2f} mm)",
            "yes", "every entry of ours describes one instant; Fetch's positions lag one 2 ms "
            "substep where nothing re-forwards")
        if task_spec.get_spec(task).gripper_blocked:
            fo = r["demonstrator"]["ours"]["observation"]
            ff = r["demonstrator"]["fetch"]["observation"]
            add(f"{task}: blocked fingers",
                f"joint equality holds them at 0 (|qpos| <= "
                f"{max(abs(fo['min'][9]), abs(fo['max'][9])):.1e})",
                f"qpos overwritten with 0 after every step (|qpos| <= "
                f"{max(abs(ff['min'][9]), abs(ff['max'][9])):.1e}); velocities not reset "
                f"(finger vel std {ff['std'][23]:.1e} vs ours {fo['std'][23]:.1e})",
                "yes", "a constraint instead of teleporting the joints")
        else:
            add(f"{task}: finger response (sum of both fingers after 1..3 opening steps)",
                _fmt_vec(ao["finger_sum_opening_m"]), _fmt_vec(af["finger_sum_opening_m"]),
                "yes (same actuator: kp 30000, ctrlrange [0, 0.2], qpos-relative target)",
                "finger bodies differ (ours 0.1 kg boxes with gravity compensation; Fetch's links "
                "are heavier); closing: ours " + _fmt_vec(ao["finger_sum_closing_m"])
                + ", Fetch " + _fmt_vec(af["finger_sum_closing_m"]))
        add(f"{task}: gripper tracking (dz per step under a = +z, steps 1..4)",
            _fmt_vec(ao["dz_per_step_m"]), _fmt_vec(af["dz_per_step_m"]),
            "yes (same weld solref 0.02/1, same 5 cm action scale)",
            "ours: a light hand on the weld; Fetch: the weld drags the passive arm. "
            f"dx under a = -x: ours {_fmt_vec(ao['dx_per_step_m'])}, Fetch "
            f"{_fmt_vec(af['dx_per_step_m'])}")
        to, tf = r["step_types"]["ours"], r["step_types"]["fetch"]
        add(f"{task}: reset info and step return types",
            f"reset info keys {ro['reset_info_keys']}; reward {to['reward']}, "
            f"is_success {to['is_success']}",
            f"reset info keys {rf['reset_info_keys']}; reward {tf['reward']}, "
            f"is_success {tf['is_success']}",
            "yes (a superset; types are incidental)",
            "values agree (0/-1 reward, success 1/0); HER libraries read is_success as a number")
    co, cf = any_task["contact"]["ours"], any_task["contact"]["fetch"]
    add("finger contact parameters",
        f"solref {co['finger']['solref']}, solimp {co['finger']['solimp']}, finger body "
        f"{co['finger']['body_mass_kg']:.2f} kg (gravity-compensated)",
        f"solref {cf['finger']['solref']}, solimp {cf['finger']['solimp']}, finger body "
        f"{cf['finger']['body_mass_kg']:.2f} kg",
        "no (not a spec fact)",
        "same box size, friction, condim and margin; Fetch's robot geoms are stiffer "
        "(solref 0.01, solimp 0.99). Cube geoms agree: "
        + ("yes" if co["cube"] == cf["cube"] else "no")
        + ". Shows in how the cube turns under pushes and grasps (next rows)")
    for task, r in by_task.items():
        obs_o = r["demonstrator"]["ours"]["observation"]
        obs_f = r["demonstrator"]["fetch"]["observation"]
        differing = [i for i in range(len(OBSERVATION_NAMES))
                     if dimension_agreement(obs_o, obs_f, i)[1] == "differs"]
        if not differing:
            continue
        cells = "; ".join(f"{OBSERVATION_NAMES[i]} std {obs_o['std'][i]:.2g} vs "
                          f"{obs_f['std'][i]:.2g}" for i in differing)
        explained = [OBSERVATION_NAMES[i] for i in differing]
        why, intended = [], []
        if any(n.startswith("finger") for n in explained):
            why.append("fingers: the blocked-finger mechanism (row above)")
            intended.append("fingers: yes")
        if any(n.startswith(("object_rot", "object_velr")) for n in explained):
            why.append("cube orientation/spin: contact details of the fingers (row above); "
                       "the positions and linear velocities that decide success agree")
            intended.append("cube turning: no, incidental")
        others = [n for n in explained
                  if not n.startswith(("finger", "object_rot", "object_velr"))]
        if others:
            why.append(f"{', '.join(others)}: the cube tipped or left the table in some "
                       "episodes (demonstrator outcome row)")
            intended.append(f"{', '.join(others)}: no, follows from the cube tipping")
        add(f"{task}: observation dimensions whose demonstrator ranges differ",
            cells, "(ours std vs Fetch std)", "; ".join(intended) or "to check",
            "; ".join(why) or "see the per-dimension table")
    for task, r in by_task.items():
        go, gf = r["finger_geometry"]["ours"], r["finger_geometry"]["fetch"]
        add(f"{task}: finger geometry at reset (closed, relative to the grip site)",
            f"fingertips {go['below_grip_m'] * 1e3:.1f} mm below the grip site, inner faces "
            f"{go['inner_gap_m'] * 1e3:.1f} mm apart, hand tilt {go['hand_tilt_deg']:.1f} deg",
            f"fingertips {gf['below_grip_m'] * 1e3:.1f} mm below, inner faces "
            f"{gf['inner_gap_m'] * 1e3:.1f} mm apart, hand tilt {gf['hand_tilt_deg']:.1f} deg",
            "no (not a spec fact; tasks/gripper.py approximates Fetch's finger)",
            f"our fingertips end {(gf['below_grip_m'] - go['below_grip_m']) * 1e3:.1f} mm "
            "higher than Fetch's (part of it Fetch's tilt, where there is one); Fetch's hand "
            "can also tilt under load, ours cannot")
    for task, r in by_task.items():
        do, df = r["demonstrator"]["ours"], r["demonstrator"]["fetch"]
        if abs(do["success_rate"] - df["success_rate"]) > 0.01 or abs(
                do["cube_tipped_fraction"] - df["cube_tipped_fraction"]) > 0.01:
            add(f"{task}: scripted demonstrator outcome",
                f"success {_pct(do['success_rate'])}, cube tipped in "
                f"{_pct(do['cube_tipped_fraction'])} of episodes, off the table in "
                f"{_pct(do['cube_off_table_fraction'])}",
                f"success {_pct(df['success_rate'])}, cube tipped in "
                f"{_pct(df['cube_tipped_fraction'])}, off the table in "
                f"{_pct(df['cube_off_table_fraction'])}",
                "no (follows from the hand/finger differences)",
                f"{df['failed_with_cube_tipped']} of Fetch's {df['failed_episodes']} failed "
                "episodes tip the cube; the script was tuned on ours")
    add("invalid actions", "wrong shape, NaN or inf raise ValueError; values clipped to [-1, 1]",
        "wrong shape raises; NaN passes into the simulation; values clipped", "yes",
        "a NaN action would silently corrupt the physics state")
    return rows


# -- report -----------------------------------------------------------------
def _stats_cell(stats: dict[str, list[float]], i: int) -> str:
    return (f"{stats['min'][i]:.4g} / {stats['max'][i]:.4g} / {stats['mean'][i]:.4g} / "
            f"{stats['std'][i]:.3g}")


def _span(values: Sequence[float], digits: int = 2) -> str:
    return f"{min(values):.{digits}f}-{max(values):.{digits}f}"


def _num(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _pct(value: float) -> str:
    return f"{100 * value:.1f}%"


def render_report(results: dict[str, Any]) -> str:
    """The Markdown parity report."""
    config = results["config"]
    lines = [
        "# Parity: railbench tasks vs Gymnasium-Robotics Fetch",
        "",
        "Generated by `benchmark/measure/parity.py` (`nox -s parity`); the raw numbers are in "
        "`parity.json` beside this file. Our `railbench/Push-v0` and `railbench/PickAndPlace-v0` "
        "are compared with `FetchPush-v4` and `FetchPickAndPlace-v4`, in one process, "
        "with the same reset seeds and the same action sequences on both.",
        "",
        "## Provenance",
        "",
        provenance.to_markdown(results["provenance"]),
        f"- whole run: {results['wall_s']:.0f} s"
        + (f", pinned to CPU {results['pinned_cpu']}" if results["pinned_cpu"] is not None else ""),
        f"- configuration: {config}",
        "",
        "## Summary",
        "",
        "| | Push: ours | Push: Fetch | PickAndPlace: ours | PickAndPlace: Fetch |",
        "|---|---|---|---|---|",
    ]
    task_results = results["tasks"]

    def row(label: str, getter: Callable[[dict[str, Any], str], str]) -> str:
        cells = [getter(task_results[t], k) for t in task_results for k in ("ours", "fetch")]
        return f"| {label} | " + " | ".join(cells) + " |"

    lines += [
        row("scripted demonstrator success",
            lambda r, k: _pct(r["demonstrator"][k]["success_rate"])),
        row("random-action success", lambda r, k: _pct(r["random"][k]["success_rate"])),
        row("zero-action success", lambda r, k: _pct(r["zero_action"][k]["success_rate"])),
        row("env steps/s (best of repetitions)",
            lambda r, k: f"{r['step_rate'][f'{k}_env_steps_per_s']['best']:.0f}"),
        row("raw mj_step rate (env steps/s)",
            lambda r, k: f"{r['step_rate'][f'{k}_raw_steps_per_s']['best']:.0f}"),
        row("env / raw", lambda r, k: f"{r['step_rate'][f'{k}_env_over_raw']['best']:.3f}"),
        row("reset (ms)", lambda r, k: f"{r['step_rate'][f'{k}_reset_ms']['best']:.3f}"),
        "",
    ]
    for task, r in task_results.items():
        rate = r["step_rate"]
        lines.append(
            f"- {task}: ours runs at {rate['ours_env_over_fetch_env']['best']:.2f}x the env "
            f"steps/s of {r['fetch_id']} (per repetition "
            f"{_span(rate['ours_env_over_fetch_env']['per_rep'])}); our env reaches "
            f"{100 * rate['ours_env_over_raw']['best']:.1f}% of its own raw physics rate "
            f"(per repetition {_span(rate['ours_env_over_raw']['per_rep'], 3)}; Fetch: "
            f"{100 * rate['fetch_env_over_raw']['best']:.0f}%)."
        )
    lines += ["", "## Differences found", "",
              "| what | ours | Fetch | intended | why / effect |", "|---|---|---|---|---|"]
    for d in results["differences"]:
        lines.append(f"| {d['what']} | {d['ours']} | {d['fetch']} | {d['intended']} | {d['why']} |")
    lines += ["", "Checked and equal: physics timestep, substeps, integrator, cone, solver and "
              "iterations (table below); episode length 50; action space; observation shape "
              "and dtype; the layout identities (object_rel = object - grip, achieved_goal = "
              "object position, batched compute_reward = step reward); the reset samplers "
              "(the same draws in the same order: with equal seeds the cube starts and goals "
              "agree seed for seed, see below).", ""]
    for task, r in task_results.items():
        lines += _task_section(task, r)
    return "\n".join(lines) + "\n"


def _task_section(task: str, r: dict[str, Any]) -> list[str]:
    ours_model, fetch_model = r["model"]["ours"], r["model"]["fetch"]
    lines = [f"## {task} vs {r['fetch_id']}", "", "### Model and spaces", "",
             "| | ours | Fetch |", "|---|---|---|"]
    for key in ours_model:
        lines.append(f"| {key} | {ours_model[key]} | {fetch_model[key]} |")
    lines += ["", "Layout identities (largest violation over 5 demonstrator episodes):", ""]
    for kind in ("ours", "fetch"):
        checks = ", ".join(f"{k} {v:.1e}" for k, v in r["layout_checks"][kind].items())
        lines.append(f"- {kind}: {checks}")

    lines += ["", "### Observation layout", "", "| index | block | meaning |", "|---|---|---|"]
    for name, part, meaning in OBSERVATION_GROUPS:
        lines.append(f"| {part.start}-{part.stop - 1} | {name} | {meaning} |")

    demo_o, demo_f = r["demonstrator"]["ours"], r["demonstrator"]["fetch"]
    lines += [
        "", "### Scripted demonstrator (`tasks.demonstrator.expert_policy`)", "",
        "| | ours | Fetch |", "|---|---|---|",
        f"| episodes | {demo_o['episodes']} | {demo_f['episodes']} |",
        f"| success (last step) | {_pct(demo_o['success_rate'])} | "
        f"{_pct(demo_f['success_rate'])} |",
        f"| success at any step | {_pct(demo_o['ever_success_rate'])} | "
        f"{_pct(demo_f['ever_success_rate'])} |",
        f"| mean return | {demo_o['mean_return']:.2f} | {demo_f['mean_return']:.2f} |",
        f"| mean final distance (m) | {demo_o['mean_final_distance_m']:.4f} | "
        f"{demo_f['mean_final_distance_m']:.4f} |",
        f"| mean first success step | {_num(demo_o['mean_first_success_step'])} | "
        f"{_num(demo_f['mean_first_success_step'])} |",
        f"| episodes with the cube tipped over (tilt > {TIPPED_TILT_RAD} rad) | "
        f"{_pct(demo_o['cube_tipped_fraction'])} | {_pct(demo_f['cube_tipped_fraction'])} |",
        f"| episodes with the cube off the table | {_pct(demo_o['cube_off_table_fraction'])} | "
        f"{_pct(demo_f['cube_off_table_fraction'])} |",
        f"| failed episodes: all / cube tipped / cube off the table | "
        f"{demo_o['failed_episodes']} / {demo_o['failed_with_cube_tipped']} / "
        f"{demo_o['failed_with_cube_off_table']} | {demo_f['failed_episodes']} / "
        f"{demo_f['failed_with_cube_tipped']} / {demo_f['failed_with_cube_off_table']} |",
        "",
    ]
    for kind, label in (("ours", "ours"), ("fetch", r["fetch_id"])):
        failures = r["demonstrator"][kind]["failures"]
        if not failures:
            continue
        lines += [f"Failed demonstrator episodes on {label} (contacts counted at the end of "
                  "each step):", "",
                  "| seed | final distance (m) | max cube tilt (rad) | min cube z (m) | "
                  "what touched the cube (contact-steps) |", "|---|---|---|---|---|"]
        for f in failures:
            touches = ", ".join(f"{k} {v}" for k, v in sorted(f["cube_contacts"].items()))
            lines.append(f"| {f['seed']} | {f['final_distance_m']:.3f} | "
                         f"{f['max_cube_tilt_rad']:.2f} | {f['min_cube_z_m']:.3f} | {touches} |")
        lines.append("")
    gap = demo_o["success_rate"] - demo_f["success_rate"]
    if gap > 0.01:
        tipped = demo_f["failed_with_cube_tipped"]
        lines += [
            f"The demonstrator (tuned on our env) succeeds {100 * gap:.1f} points less on "
            f"{r['fetch_id']}: {tipped} of its {demo_f['failed_episodes']} failures tip the "
            f"cube over ({demo_f['failed_with_cube_off_table']} then off the table), against "
            f"{_pct(demo_o['cube_tipped_fraction'])} of our episodes with a tipped cube. The "
            "cube's own parameters agree; at the ends of steps only the fingers, the table and "
            "the floor touch it. Checks, one suspected cause at a time (same seeds, models "
            "edited in memory):", ""]
    if r.get("tipping_checks"):
        lines += ["| variant | success | cube tipped | cube off the table |", "|---|---|---|---|",
                  f"| ours as is | {_pct(demo_o['success_rate'])} | "
                  f"{_pct(demo_o['cube_tipped_fraction'])} | "
                  f"{_pct(demo_o['cube_off_table_fraction'])} |",
                  f"| Fetch as is | {_pct(demo_f['success_rate'])} | "
                  f"{_pct(demo_f['cube_tipped_fraction'])} | "
                  f"{_pct(demo_f['cube_off_table_fraction'])} |"]
        for check in r["tipping_checks"]:
            lines.append(f"| {check['variant']} | {_pct(check['success_rate'])} | "
                         f"{_pct(check['cube_tipped_fraction'])} | "
                         f"{_pct(check['cube_off_table_fraction'])} |")
        closing = [c["variant"] for c in r["tipping_checks"] if c["env"] == "fetch"
                   and c["success_rate"] >= demo_o["success_rate"] - 0.01]
        lines += ["", ("The gap closes with: " + "; ".join(closing) + ".") if closing else (
            "No single change closes the gap: neither the finger contact softness nor the "
            "blocked-finger mechanism explains it alone. Untested candidates: the arm's "
            "dynamics (passive links dragged by the weld, a hand that can tilt under load) and "
            "the finger shape together. The cause is not isolated; the gap is small."), ""]
    lines += [
        f"Per-dimension ranges over every observation of those episodes "
        f"({demo_o['observation_count']} per env): min / max / mean / std. 'agrees' when the "
        "difference of means is under 0.25 of the larger std and the stds are within 2x.",
        "", "| # | name | ours | Fetch | (mean diff)/std | |", "|---|---|---|---|---|---|",
    ]
    for i, name in enumerate(OBSERVATION_NAMES):
        smd, verdict = dimension_agreement(demo_o["observation"], demo_f["observation"], i)
        lines.append(f"| {i} | {name} | {_stats_cell(demo_o['observation'], i)} | "
                     f"{_stats_cell(demo_f['observation'], i)} | {smd:+.2f} | {verdict} |")

    rand_o, rand_f = r["random"]["ours"], r["random"]["fetch"]
    zero_o, zero_f = r["zero_action"]["ours"], r["zero_action"]["fetch"]
    lines += [
        "", "### Random and zero actions", "",
        "| policy | episodes | ours success | Fetch success | ours mean final distance (m) | "
        "Fetch mean final distance (m) |", "|---|---|---|---|---|---|",
        f"| uniform random | {rand_o['episodes']} | {_pct(rand_o['success_rate'])} | "
        f"{_pct(rand_f['success_rate'])} | {rand_o['mean_final_distance_m']:.4f} | "
        f"{rand_f['mean_final_distance_m']:.4f} |",
        f"| zero action | {zero_o['episodes']} | {_pct(zero_o['success_rate'])} | "
        f"{_pct(zero_f['success_rate'])} | {zero_o['mean_final_distance_m']:.4f} | "
        f"{zero_f['mean_final_distance_m']:.4f} |",
    ]

    res_o, res_f, cmp_ = r["resets"]["ours"], r["resets"]["fetch"], r["reset_comparison"]
    lines += [
        "", f"### Reset distributions ({res_o['resets']} resets each, the same seeds)", "",
        "| quantity | coord | ours mean / std / min / max | Fetch mean / std / min / max | KS D |",
        "|---|---|---|---|---|",
    ]
    for label, key, ks_key in (("cube start", "cube_start", "ks_cube"), ("goal", "goal", "ks_goal"),
                               ("initial grip", "initial_grip", None)):
        for c, axis in enumerate("xyz"):
            so, sf = res_o[key], res_f[key]
            ks = f"{cmp_[ks_key][c]:.3f}" if ks_key else "-"
            lines.append(
                f"| {label} | {axis} | {so['mean'][c]:.4f} / {so['std'][c]:.4f} / "
                f"{so['min'][c]:.4f} / {so['max'][c]:.4f} | {sf['mean'][c]:.4f} / "
                f"{sf['std'][c]:.4f} / {sf['min'][c]:.4f} / {sf['max'][c]:.4f} | {ks} |")
    lines += [
        "",
        f"- KS critical value at 1%: {cmp_['ks_critical_1pct']:.3f} (a constant coordinate "
        "that differs by any amount, like the cube's resting z, gives D = 1).",
        f"- goals in the air: ours {_pct(res_o['goal_in_air_fraction'])}, Fetch "
        f"{_pct(res_f['goal_in_air_fraction'])}; height above the resting height: ours max "
        f"{res_o['goal_height_above_rest']['max']:.3f} m, Fetch max "
        f"{res_f['goal_height_above_rest']['max']:.3f} m.",
        f"- smallest cube-gripper xy distance at reset: ours {res_o['min_cube_grip_xy_m']:.4f} m, "
        f"Fetch {res_f['min_cube_grip_xy_m']:.4f} m (spec: >= 0.1).",
        "- seed for seed (same reset seed on both): largest |ours - Fetch| of the cube start "
        f"{_fmt_vec(cmp_['seed_for_seed_max_abs_diff_cube'], '.5f')} m, of the goal "
        f"{_fmt_vec(cmp_['seed_for_seed_max_abs_diff_goal'], '.5f')} m; of the xy offsets from "
        "each env's sampling centre (its initial gripper position): cube "
        f"{_fmt_vec(cmp_['seed_for_seed_max_abs_diff_cube_xy_offset'], '.1e')} m, goal "
        f"{_fmt_vec(cmp_['seed_for_seed_max_abs_diff_goal_xy_offset'], '.1e')} m: both draw the "
        "same random numbers in the same order.",
    ]
    rate = r["step_rate"]
    lines += [
        "", "### Step rate (interleaved, same actions and seeds)", "",
        f"{rate['repetitions']} repetitions x {rate['steps_per_repetition_per_env']} "
        "random-action steps per env, interleaved episode by episode (env order alternating "
        "between repetitions); 'raw' replays the controls the env wrote with bare "
        "`mj_step(nstep=20)`. 'best': per episode the fastest repetition, summed "
        "(interference on a shared machine only adds time).", "",
        "| | ours env | ours raw | Fetch env | Fetch raw | ours/Fetch | ours env/raw | "
        "Fetch env/raw |", "|---|---|---|---|---|---|---|---|",
    ]
    keys = ("ours_env_steps_per_s", "ours_raw_steps_per_s", "fetch_env_steps_per_s",
            "fetch_raw_steps_per_s")
    ratio_keys = ("ours_env_over_fetch_env", "ours_env_over_raw", "fetch_env_over_raw")
    for i in range(rate["repetitions"]):
        cells = [f"{rate[k]['per_rep'][i]:.0f}" for k in keys]
        cells += [f"{rate[k]['per_rep'][i]:.3f}" for k in ratio_keys]
        lines.append(f"| rep {i} | " + " | ".join(cells) + " |")
    cells = [f"{rate[k]['best']:.0f}" for k in keys]
    cells += [f"{rate[k]['best']:.3f}" for k in ratio_keys]
    lines += ["| best | " + " | ".join(cells) + " |", ""]
    return lines


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_report(results: dict[str, Any], out_dir: Path) -> tuple[Path, Path]:
    """Write ``report.md`` and ``parity.json`` into ``out_dir`` (atomically); their paths."""
    out_dir = Path(out_dir)
    report, raw = out_dir / "report.md", out_dir / "parity.json"
    atomic_write_text(raw, json.dumps(_jsonable(results), indent=1) + "\n")
    atomic_write_text(report, render_report(results))
    return report, raw


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the parity run (``railbench report parity``, ``python -m``)."""
    parser.add_argument("--out", type=Path, default=Path("runs/parity"),
                        help="folder of report.md and parity.json (default: runs/parity; the "
                             "committed report: results/parity, as `nox -s parity` writes)")
    parser.add_argument("--quick", action="store_true", help="a seconds-long smoke run")
    parser.add_argument("--task", action="append", choices=tuple(FETCH_IDS),
                        help="only this task (repeatable); default: all")
    parser.add_argument("--seed", type=int, default=0,
                        help="root seed of the episodes compared (default: 0)")
    parser.add_argument("--no-pin", action="store_true", help="do not pin to one CPU")


def run(args: argparse.Namespace) -> int:
    """Run the comparison of ``args`` (:func:`add_arguments`) and write the report;
    ``args.command_line`` is the command recorded in its provenance."""
    register_fetch()  # before anything is measured
    base = QUICK if args.quick else ParityConfig()
    config = dataclasses.replace(base, seed=args.seed, pin_cpu=not args.no_pin)
    results = run_parity(config, tuple(args.task or FETCH_IDS), command=args.command_line)
    report, raw = write_report(results, args.out)
    print(f"wrote {report} and {raw} ({results['wall_s']:.0f} s)")
    return 0


PROG = "python -m benchmark.measure.parity"
"""The module's own command line (``railbench report parity`` is the same parser)."""


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The parity command's parser, under the name it is called by."""
    parser = argparse.ArgumentParser(prog=prog,
                                     description=__doc__.split("\n")[0].replace("``", ""))
    add_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = PROG) -> int:
    """``python -m benchmark.measure.parity``: run the comparison and write the report."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(prog).parse_args(argv)
    args.command_line = [*prog.split(), *argv]
    return run(args)

if __name__ == "__main__":
    raise SystemExit(main())
