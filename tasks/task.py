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
    """The action as a new float64 array in [-1, 1]; wrong shape or non-finite values raise."""
    array = np.array(action, dtype=np.float64)
    if array.shape != (ACTION_SIZE,):
        raise ValueError(
            f"action must have shape ({ACTION_SIZE},) (dx, dy, dz, gripper); "
            f"got shape {array.shape}"
        )
    # Hot path: scalar comparisons on four floats cost a fraction of numpy's
    # isfinite/clip on a tiny array; NaN fails every comparison, so it falls
    # through to the checks below.
    a0, a1, a2, a3 = array.tolist()
    if -1.0 <= a0 <= 1.0 and -1.0 <= a1 <= 1.0 and -1.0 <= a2 <= 1.0 and -1.0 <= a3 <= 1.0:
        return array
    if not np.isfinite(array).all():
        raise ValueError(f"action must be finite (no NaN or inf); got {array.tolist()}")
    return np.clip(array, -1.0, 1.0, out=array)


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
        # Plain-Python copies for the hot path (apply_action, flat_observation),
        # which works on Python floats: for a handful of numbers that is several
        # times cheaper than numpy's per-call overhead, and bit-identical.
        self.hand_origin_xyz = tuple(float(v) for v in self.hand_origin)
        self.mocap_row = data.mocap_pos[self.mocap_id]  # a view into MjData
        self.finger_qpos_list = [int(i) for i in self.finger_qpos]
        self.finger_dof_list = [int(i) for i in self.finger_dof]
        self.finger_ctrl_list = (
            None if self.finger_ctrl is None else [int(i) for i in self.finger_ctrl]
        )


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
        # composer's (legacy) physics step begins with mj_step2, which would use
        # the kinematics of the last mj_step1, i.e. the old mocap target, for the
        # first substep; recompute them so that the new target acts from the first
        # substep, as in the Gymnasium adapter's (and Fetch's) mj_step.
        physics.forward()

    def get_reward(self, physics: mjcf.Physics) -> float:
        return float(
            sparse_reward(self.achieved_goal(), self._goal, self._spec.distance_threshold_m)
        )

    def get_discount(self, physics: mjcf.Physics) -> float:
        return 1.0

    def should_terminate_episode(self, physics: mjcf.Physics) -> bool:
        return False  # Fetch tasks only ever truncate.

    def action_spec(self, physics: mjcf.Physics):  # -> dm_env.specs.BoundedArray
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
        qpos = ix.qpos.tolist()
        s = ix.slide_qpos
        scale = self._spec.action_scale_m
        dx, dy, dz, grip_command = action.tolist()
        hx, hy, hz = ix.hand_origin_xyz
        row = ix.mocap_row
        row[0] = hx + qpos[s] + scale * dx
        row[1] = hy + qpos[s + 1] + scale * dy
        row[2] = hz + qpos[s + 2] + scale * dz
        if ix.finger_ctrl_list is not None:
            # Position actuators with an affine bias: the target is relative to
            # the current opening (as Fetch's ctrl_set_action), clipped by ctrlrange.
            ctrl = ix.ctrl
            for actuator, address in zip(ix.finger_ctrl_list, ix.finger_qpos_list, strict=True):
                ctrl[actuator] = qpos[address] + grip_command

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
        Computed on Python floats (see ``_Indices``), in the same operation order
        as the numpy expressions in the comments, so the values are identical.
        """
        ix = self._indices
        qpos, qvel, dt = ix.qpos.tolist(), ix.qvel.tolist(), self._dt
        s, sd = ix.slide_qpos, ix.slide_dof
        hx, hy, hz = ix.hand_origin_xyz
        f0, f1 = ix.finger_qpos_list
        v0, v1 = ix.finger_dof_list
        gx, gy, gz = hx + qpos[s], hy + qpos[s + 1], hz + qpos[s + 2]  # hand origin + slides
        gvx, gvy, gvz = qvel[sd] * dt, qvel[sd + 1] * dt, qvel[sd + 2] * dt
        if self._block is None:
            return np.array([gx, gy, gz, qpos[f0], qpos[f1], gvx, gvy, gvz,
                             qvel[v0] * dt, qvel[v1] * dt])
        o, od = ix.object_qpos, ix.object_dof
        ox, oy, oz, w, x, y, z = qpos[o:o + 7]
        rot_a, rot_b, rot_c = rotations.quat_to_euler_xyz(w, x, y, z)
        # A free joint's angular velocity is in the body frame; Fetch reports it
        # in the world frame.
        wx, wy, wz = rotations.rotate_by_quat(w, x, y, z, qvel[od + 3], qvel[od + 4], qvel[od + 5])
        return np.array([
            gx, gy, gz,
            ox, oy, oz,
            ox - gx, oy - gy, oz - gz,
            qpos[f0], qpos[f1],
            rot_a, rot_b, rot_c,
            qvel[od] * dt - gvx, qvel[od + 1] * dt - gvy, qvel[od + 2] * dt - gvz,
            wx * dt, wy * dt, wz * dt,
            gvx, gvy, gvz,
            qvel[v0] * dt, qvel[v1] * dt,
        ])
