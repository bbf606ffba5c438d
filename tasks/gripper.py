"""The gripper: a parallel-jaw hand moved by a mocap weld, as the Fetch robot's is.

The Fetch tasks drive the arm only through a mocap body welded to the gripper;
the arm's joints are never actuated. We keep just the welded hand, on three
world-aligned slide joints (its orientation is the fixed downward one), with
two slide-jointed fingers that are either position-controlled or held at 0.
"""

from __future__ import annotations

from dm_control import composer, mjcf
from dm_control.composer.observation import observable

FINGER_TRAVEL_M = 0.05
"""Opening range of each finger joint (m), as on Fetch."""
FINGER_KP = 30000.0
"""Position gain of each finger actuator (N/m)."""
FINGER_CTRL_MAX_M = 0.2
"""Upper end of the finger control range (m); commands are qpos + a[3], clipped."""


class Gripper(composer.Entity):
    """A mocap-driven hand with two fingers and a grip site between the fingertips."""

    def _build(  # type: ignore[override]
        self, initial_pos: tuple[float, float, float], fingers_blocked: bool, name: str = "gripper",
    ) -> None:
        self._fingers_blocked = fingers_blocked
        root = mjcf.RootElement(model=name)
        self._mjcf_root = root
        root.default.joint.damping = 0.0
        finger_class = root.default.add("default", dclass="finger")
        finger_class.joint.set_attributes(
            type="slide", limited=True, range=[0.0, FINGER_TRAVEL_M], armature=100.0,
            damping=1000.0,
            # A stiff joint limit, as Fetch's fingers have: with MuJoCo's default
            # solref/solimp the 30 kN/m actuator pushes the fingers ~1.2 cm past
            # the 5 cm limit (Fetch settles at 0.05).
            solreflimit=[0.01, 1.0], solimplimit=[0.99, 0.999, 0.01],
        )
        finger_class.geom.set_attributes(
            type="box", size=[0.0135, 0.007, 0.0385], condim=4, friction=[1.0, 0.05, 0.01],
            margin=0.001, rgba=[0.36, 0.36, 0.38, 1.0], mass=0.1,
        )
        # gravcomp: the Fetch arm does not sag under its own weight either.
        hand = root.worldbody.add("body", name="hand", pos=list(initial_pos), gravcomp=1)
        self._hand = hand
        self._slides = [
            hand.add("joint", name=f"slide_{axis}", type="slide", axis=vec, damping=0.0)
            for axis, vec in (("x", [1, 0, 0]), ("y", [0, 1, 0]), ("z", [0, 0, 1]))
        ]
        hand.add("geom", name="palm", type="box", size=[0.02, 0.06, 0.008], pos=[0, 0, 0.07],
                 mass=1.0, rgba=[0.2, 0.2, 0.25, 1.0])
        hand.add("geom", name="wrist", type="cylinder", size=[0.02, 0.05], pos=[0, 0, 0.13],
                 mass=0.5, rgba=[0.5, 0.5, 0.55, 1.0], contype=0, conaffinity=0)
        self._grip_site = hand.add("site", name="grip", size=[0.008], rgba=[1, 0, 0, 0.6])
        self._finger_joints = []
        for side, sign in (("left", 1.0), ("right", -1.0)):
            finger = hand.add("body", name=f"{side}_finger", pos=[0, sign * 0.0159, 0], gravcomp=1)
            joint = finger.add("joint", name=f"{side}_finger_joint", dclass="finger",
                               axis=[0, sign, 0])
            # The finger's bottom sits 1.5 cm below the grip site (Fetch's box ends
            # 1.85 cm below; ours is raised so the spec's start height 0.416 leaves
            # the fingertips 1 mm above the table), its inner face ~1 mm from the
            # centre line when closed, as on Fetch.
            finger.add("geom", name=f"{side}_finger_geom", dclass="finger",
                       pos=[0, -sign * 0.008, 0.0235])
            self._finger_joints.append(joint)
        self._finger_actuators = []
        if fingers_blocked:
            for joint in self._finger_joints:
                root.equality.add("joint", joint1=joint, polycoef=[0, 0, 0, 0, 0])
        else:
            for joint in self._finger_joints:
                self._finger_actuators.append(root.actuator.add(
                    "position", name=joint.name, joint=joint, kp=FINGER_KP, ctrllimited=True,
                    ctrlrange=[0.0, FINGER_CTRL_MAX_M],
                ))

    def _build_observables(self) -> GripperObservables:
        return GripperObservables(self)

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root

    @property
    def hand(self) -> mjcf.Element:
        """The body welded to the mocap target."""
        return self._hand

    @property
    def grip_site(self) -> mjcf.Element:
        """The point between the fingertips: the gripper position of the observation."""
        return self._grip_site

    @property
    def slide_joints(self) -> list[mjcf.Element]:
        return self._slides

    @property
    def finger_joints(self) -> list[mjcf.Element]:
        return self._finger_joints

    @property
    def finger_actuators(self) -> list[mjcf.Element]:
        """Position actuators of the fingers (empty when the fingers are blocked)."""
        return self._finger_actuators

    @property
    def fingers_blocked(self) -> bool:
        return self._fingers_blocked


class GripperObservables(composer.Observables):
    """Grip-site position and velocity, finger positions and velocities."""

    @composer.observable
    def grip_position(self) -> observable.MJCFFeature:
        return observable.MJCFFeature("xpos", self._entity.grip_site)

    @composer.observable
    def finger_positions(self) -> observable.MJCFFeature:
        return observable.MJCFFeature("qpos", self._entity.finger_joints)

    @composer.observable
    def finger_velocities(self) -> observable.MJCFFeature:
        return observable.MJCFFeature("qvel", self._entity.finger_joints)

    @composer.observable
    def grip_velocity(self) -> observable.MJCFFeature:
        return observable.MJCFFeature("qvel", self._entity.slide_joints)


def add_mocap_weld(arena: composer.Arena, gripper: Gripper) -> mjcf.Element:
    """Add a mocap body to the arena's world and weld the gripper's hand to it.

    A mocap body must be a direct child of the world body, so it belongs to the
    arena, not to the gripper entity (whose bodies are nested under an
    attachment frame). Returns the mocap body.
    """
    mocap = arena.mjcf_model.worldbody.add(
        "body", name="gripper_mocap", mocap=True, pos=list(gripper.hand.pos), quat=[1, 0, 0, 0],
    )
    mocap.add("geom", type="box", size=[0.005, 0.005, 0.005], rgba=[0, 0, 0, 0],
              contype=0, conaffinity=0)
    arena.mjcf_model.equality.add(
        "weld", name="gripper_weld", body1=mocap, body2=gripper.hand,
        solref=[0.02, 1.0], solimp=[0.9, 0.95, 0.001],
    )
    return mocap
