"""One composer Task for every Fetch-like multi-goal task, parametrised by a TaskSpec.

The task owns the logic (goal, reward, success, how an action moves the
mocap target); the physics is MuJoCo's. Hot-path work (``apply_action``,
``flat_observation``) reads and writes the raw ``MjData`` arrays through
indices resolved once after compilation, so the Gymnasium adapter can step
the physics with one ``mj_step(nstep=20)`` call and pay almost nothing else.
"""

from __future__ import annotations

import numpy as np
from dm_control import composer, mjcf
from dm_control.composer.observation import observable

from tasks import initializers, rotations
from tasks import spec as task_spec
from tasks.arena import TableArena
from tasks.gripper import Gripper, add_mocap_weld
from tasks.props import Block, GoalMarker

ACTION_SIZE = 4
"""dx, dy, dz of the gripper target and the finger command."""


def goal_distance(achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
    """Euclidean distance over the last axis (works on one goal or a batch)."""
    return np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)


def sparse_reward(
    achieved_goal: np.ndarray, desired_goal: np.ndarray, threshold_m: float
) -> np.ndarray:
    """-1 where the goal is missed by more than the threshold, else 0 (float32)."""
    return -(goal_distance(achieved_goal, desired_goal) > threshold_m).astype(np.float32)


def validate_action(action: object) -> np.ndarray:
    """The action as float64 in [-1, 1]; wrong shape or non-finite values raise."""
    array = np.asarray(action, dtype=np.float64)
    if array.shape != (ACTION_SIZE,):
        raise ValueError(
            f"action must have shape ({ACTION_SIZE},) (dx, dy, dz, gripper); got shape {array.shape}"
        )
    if not np.isfinite(array).all():
        raise ValueError(f"action must be finite (no NaN or inf); got {array.tolist()}")
    return np.clip(array, -1.0, 1.0)


class _Indices:
    """Addresses in the compiled model, resolved once per compilation."""

    def __init__(self, task: FetchLikeTask, physics: mjcf.Physics) -> None:
        model = physics.model.ptr
        data = physics.data.ptr
        gripper = task.gripper
        self.data = data
        self.qpos = data.qpos
        self.qvel = data.qvel
        self.ctrl = data.ctrl
        self.mocap_pos = data.mocap_pos
        self.mocap_id = int(model.body_mocapid[model.body(task.mocap.full_identifier).id])
        slides = physics.bind(gripper.slide_joints)
        self.slide_qpos = int(slides.qposadr[0])
        self.slide_dof = int(slides.dofadr[0])
        if not (np.diff(slides.qposadr) == 1).all() or not (np.diff(slides.dofadr) == 1).all():
            raise RuntimeError("gripper slide joints must be consecutive in qpos/qvel")
        self.hand_origin = np.asarray(gripper.hand.pos, dtype=np.float64)
        site_offset = gripper.grip_site.pos
        if site_offset is not None and np.any(np.asarray(site_offset) != 0):
            raise RuntimeError("the grip site must sit at the hand's origin")
        fingers = physics.bind(gripper.finger_joints)
        self.finger_qpos = np.asarray(fingers.qposadr, dtype=np.intp)
        self.finger_dof = np.asarray(fingers.dofadr, dtype=np.intp)
        self.finger_ctrl = (
            np.asarray(physics.bind(gripper.finger_actuators).element_id, dtype=np.intp)
            if gripper.finger_actuators else None
        )
        if task.block is not None:
            joint = physics.bind(task.block_joint)
            self.object_qpos = int(joint.qposadr)
            self.object_dof = int(joint.dofadr)


class FetchLikeTask(composer.Task):
    """A gripper over a table, a goal, and (unless Reach) a cube to bring to it."""

    def __init__(self, spec: task_spec.TaskSpec) -> None:
        self._spec = spec
        self._arena = TableArena()
        self._gripper = Gripper(
            initial_pos=spec.initial_gripper_pos, fingers_blocked=spec.gripper_blocked
        )
        self._arena.attach(self._gripper)
        self._mocap = add_mocap_weld(self._arena, self._gripper)
        self._block: Block | None = None
        self._block_joint: mjcf.Element | None = None
        self._object_placer: initializers.ObjectStartPlacer | None = None
        if spec.has_object:
            self._block = Block()
            frame = self._arena.add_free_entity(self._block)
            frame.pos = [*task_spec.TABLE_CENTER_XY, task_spec.OBJECT_REST_Z]
            self._block_joint = frame.freejoint
            self._object_placer = initializers.ObjectStartPlacer(spec, self._block_joint)
        self._goal_marker = GoalMarker()
        self._arena.attach(self._goal_marker)
        self.set_timesteps(control_timestep=spec.control_dt_s, physics_timestep=spec.timestep_s)
        self._goal = np.asarray(spec.initial_gripper_pos, dtype=np.float64).copy()
        self._indices: _Indices | None = None
        self._dt = spec.control_dt_s
        self._flat = np.zeros(spec.observation_size)
        for entity in (self._gripper, self._block):
            if entity is not None:
                entity.observables.enable_all()
        self._task_observables = {
            "observation": observable.Generic(lambda physics: self.flat_observation()),
            "achieved_goal": observable.Generic(lambda physics: self.achieved_goal()),
            "desired_goal": observable.Generic(lambda physics: self._goal.copy()),
        }
        for obs in self._task_observables.values():
            obs.enabled = True

    # -- structure ---------------------------------------------------------
    @property
    def spec(self) -> task_spec.TaskSpec:
        return self._spec

    @property
    def root_entity(self) -> TableArena:
        return self._arena

    @property
    def gripper(self) -> Gripper:
        return self._gripper

    @property
    def block(self) -> Block | None:
        return self._block

    @property
    def block_joint(self) -> mjcf.Element | None:
        return self._block_joint

    @property
    def mocap(self) -> mjcf.Element:
        return self._mocap

    @property
    def task_observables(self) -> dict[str, observable.Observable]:
        return self._task_observables

    @property
    def goal(self) -> np.ndarray:
        """The current desired goal (a copy)."""
        return self._goal.copy()

    # -- composer hooks ----------------------------------------------------
    def after_compile(self, physics: mjcf.Physics, random_state: object) -> None:
        self._indices = _Indices(self, physics)

    def initialize_episode(self, physics: mjcf.Physics, random_state: object) -> None:
        """Gripper at its start (the physics was just reset to qpos0), cube, then goal."""
        if self._indices is None or self._indices.data is not physics.data.ptr:
            self._indices = _Indices(self, physics)
        if self._object_placer is not None:
            self._object_placer(physics, random_state)
        self._goal = initializers.sample_goal(self._spec, random_state)
        self._goal_marker.set_position(physics, self._goal)

    def before_step(self, physics: mjcf.Physics, action: np.ndarray, random_state: object) -> None:
        self.apply_action(validate_action(action))

    def get_reward(self, physics: mjcf.Physics) -> float:
        return float(sparse_reward(self.achieved_goal(), self._goal, self._spec.distance_threshold_m))

    def get_discount(self, physics: mjcf.Physics) -> float:
        return 1.0

    def should_terminate_episode(self, physics: mjcf.Physics) -> bool:
        return False  # Fetch tasks only ever truncate.

    def action_spec(self, physics: mjcf.Physics):  # noqa: ANN201 - dm_env spec type
        from dm_env import specs

        return specs.BoundedArray(
            shape=(ACTION_SIZE,), dtype=np.float32, minimum=-1.0, maximum=1.0,
            name="dx\tdy\tdz\tgripper",
        )

    # -- hot path ----------------------------------------------------------
    def apply_action(self, action: np.ndarray) -> None:
        """Move the mocap target to grip + scale * a[:3]; command fingers to qpos + a[3].

        ``action`` must already be validated and clipped (``validate_action``).
        """
        ix = self._indices
        grip = ix.hand_origin + ix.qpos[ix.slide_qpos:ix.slide_qpos + 3]
        ix.mocap_pos[ix.mocap_id] = grip + self._spec.action_scale_m * action[:3]
        if ix.finger_ctrl is not None:
            # Position actuators with an affine bias: the target is relative to
            # the current opening (as Fetch's ctrl_set_action), clipped by ctrlrange.
            ix.ctrl[ix.finger_ctrl] = ix.qpos[ix.finger_qpos] + action[3]

    def grip_position(self) -> np.ndarray:
        ix = self._indices
        return ix.hand_origin + ix.qpos[ix.slide_qpos:ix.slide_qpos + 3]

    def achieved_goal(self) -> np.ndarray:
        """Cube position (Push, PickAndPlace) or grip position (Reach)."""
        ix = self._indices
        if self._block is None:
            return self.grip_position()
        return ix.qpos[ix.object_qpos:ix.object_qpos + 3].copy()

    def flat_observation(self) -> np.ndarray:
        """The Fetch observation vector (25 values with a cube, 10 without).

        Read from qpos/qvel after the step, so every entry describes the same
        instant. Velocities are multiplied by the control dt, as in Fetch.
        """
        ix = self._indices
        qpos, qvel, dt, out = ix.qpos, ix.qvel, self._dt, self._flat
        s, sd = ix.slide_qpos, ix.slide_dof
        grip = ix.hand_origin + qpos[s:s + 3]
        grip_vel = qvel[sd:sd + 3] * dt
        fingers = qpos[ix.finger_qpos]
        finger_vel = qvel[ix.finger_dof] * dt
        if self._block is None:
            out[0:3] = grip
            out[3:5] = fingers
            out[5:8] = grip_vel
            out[8:10] = finger_vel
            return out.copy()
        o, od = ix.object_qpos, ix.object_dof
        w, x, y, z = qpos[o + 3:o + 7].tolist()
        out[0:3] = grip
        out[3:6] = qpos[o:o + 3]
        out[6:9] = out[3:6] - grip
        out[9:11] = fingers
        out[11:14] = rotations.quat_to_euler_xyz(w, x, y, z)
        out[14:17] = qvel[od:od + 3] * dt - grip_vel
        # A free joint's angular velocity is in the body frame; Fetch reports it
        # in the world frame.
        out[17:20] = rotations.rotate_by_quat(w, x, y, z, *qvel[od + 3:od + 6].tolist())
        out[17:20] *= dt
        out[20:23] = grip_vel
        out[23:25] = finger_vel
        return out.copy()
