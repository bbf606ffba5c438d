"""The cube and the goal marker."""

from __future__ import annotations

import numpy as np
from dm_control import composer, mjcf
from dm_control.composer.observation import observable

from tasks import spec as task_spec


class Block(composer.Entity):
    """A 5 cm, 2 kg cube; its free joint is added when attached to the arena."""

    def _build(self, name: str = "block") -> None:  # type: ignore[override]
        self._mjcf_root = mjcf.RootElement(model=name)
        half = task_spec.OBJECT_HALF_SIZE
        self._body = self._mjcf_root.worldbody.add("body", name="body")
        self._geom = self._body.add(
            "geom", name="geom", type="box", size=[half, half, half], mass=task_spec.OBJECT_MASS,
            rgba=[0.8, 0.2, 0.2, 1.0], condim=3,
        )
        self._site = self._body.add("site", name="center", size=[0.005], rgba=[0, 0, 0, 0])

    def _build_observables(self) -> BlockObservables:
        return BlockObservables(self)

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root

    @property
    def body(self) -> mjcf.Element:
        return self._body

    @property
    def geom(self) -> mjcf.Element:
        return self._geom

    @property
    def site(self) -> mjcf.Element:
        """The site at the cube's centre: its position is the achieved goal."""
        return self._site


class BlockObservables(composer.Observables):
    """The cube's pose and velocity in the world frame."""

    @composer.observable
    def position(self) -> observable.MJCFFeature:
        return observable.MJCFFeature("xpos", self._entity.site)

    @composer.observable
    def orientation_quat(self) -> observable.MJCFFeature:
        return observable.MJCFFeature("xquat", self._entity.body)


class GoalMarker(composer.Entity):
    """A translucent sphere drawn at the goal; it never collides."""

    def _build(self, name: str = "goal", rgba: tuple[float, ...] = (0.1, 0.8, 0.1, 0.5)) -> None:  # type: ignore[override]
        self._mjcf_root = mjcf.RootElement(model=name)
        self._site = self._mjcf_root.worldbody.add(
            "site", name="site", type="sphere", size=[0.02], rgba=list(rgba),
        )

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root

    @property
    def site(self) -> mjcf.Element:
        return self._site

    def set_position(self, physics: mjcf.Physics, position: np.ndarray) -> None:
        """Move the marker (a model field: purely visual, no physics effect)."""
        physics.bind(self._site).pos = position
