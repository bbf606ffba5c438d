"""The table arena: floor, table, lights and the cameras that render the tasks."""

from __future__ import annotations

from dm_control import composer, mjcf

from tasks import spec as task_spec


class TableArena(composer.Arena):
    """A floor and a fixed table whose top matches the Fetch tasks' table."""

    def _build(self, name: str = "table_arena") -> None:  # type: ignore[override]
        super()._build(name=name)
        root = self.mjcf_model
        # composer's default arena asks for elliptic cones and noslip iterations;
        # the Fetch tasks use MuJoCo's defaults (pyramidal cones, no noslip), which
        # are also several times cheaper per physics step.
        root.option.cone = "pyramidal"
        root.option.noslip_iterations = 0
        root.option.timestep = task_spec.PUSH.timestep_s
        root.visual.__getattr__("global").offwidth = 640
        root.visual.__getattr__("global").offheight = 480
        root.asset.add(
            "texture", name="sky", type="skybox", builtin="gradient", width=256, height=256,
            rgb1=[0.4, 0.6, 0.8], rgb2=[0.0, 0.0, 0.0],
        )
        root.asset.add(
            "texture", name="grid", type="2d", builtin="checker", width=256, height=256,
            rgb1=[0.2, 0.3, 0.4], rgb2=[0.1, 0.2, 0.3],
        )
        root.asset.add("material", name="grid", texture="grid", texrepeat=[8, 8], reflectance=0.1)
        root.asset.add("material", name="table", rgba=[0.6, 0.55, 0.45, 1.0])
        root.worldbody.add("light", pos=[1.3, 0.75, 2.5], dir=[0, 0, -1], diffuse=[0.7, 0.7, 0.7])
        root.worldbody.add(
            "geom", name="floor", type="plane", size=[3, 3, 0.1], pos=[1.3, 0.75, 0.0],
            material="grid", contype=1, conaffinity=1,
        )
        half_height = task_spec.TABLE_TOP_Z / 2
        cx, cy = task_spec.TABLE_CENTER_XY
        hx, hy = task_spec.TABLE_HALF_SIZE_XY
        table = root.worldbody.add("body", name="table", pos=[cx, cy, half_height])
        self._table_top = table.add(
            "geom", name="table_top", type="box", size=[hx, hy, half_height], material="table",
        )
        root.worldbody.add(
            "camera", name="overview", mode="fixed", pos=[2.15, 0.75, 1.05],
            xyaxes=[0, 1, 0, -0.55, 0, 0.85], fovy=45,
        )
        root.worldbody.add(
            "camera", name="top", mode="fixed", pos=[1.3, 0.75, 1.6], xyaxes=[0, 1, 0, -1, 0, 0],
        )

    @property
    def table_top(self) -> mjcf.Element:
        """The table's box geom."""
        return self._table_top
