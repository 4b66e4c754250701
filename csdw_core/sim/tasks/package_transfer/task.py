"""Package transfer (:class:`Task`): the package's segments from the config, pickup and placement."""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from csdw_core.sim.config import COMMAND_HZ, SimConfig
from csdw_core.sim.scene import mjcf_float, mjcf_floats
from csdw_core.sim.task_base import SimEnv, SimTask
from csdw_core.sim.tasks.package_transfer.stages import lifted, placed

TRAY_POS = (0.2, 0.12, 0.0)
"""Tray centre on the table (m) (as in ``scene.xml``)."""
TRAY_INNER_HALF = (0.12, 0.1)
"""Tray inner half extents (m) in x and y."""
TRAY_WALL_HEIGHT = 0.04
"""Tray wall height (m) above the table."""
TRAY_FLOOR = 0.005
"""Tray floor top height (m)."""
SEGMENTS = ("pkg_0", "pkg_1", "pkg_2")
"""The package's three segments (bodies and geoms of the same name), pkg_0 the free root."""
SEGMENT_GAP = 0.004
"""Gap (m) between neighbouring segments; the soft hinges sit in its middle."""
HINGES = ("pkg_bend_1", "pkg_twist_1", "pkg_bend_2", "pkg_twist_2")
"""The soft hinges (bend about y, twist about x) of segments 1 and 2."""


class Task(SimTask):
    """Hand the soft package from the left to the right arm and place it in the tray."""

    objects = (*SEGMENTS, "tray")
    grasp_widths: ClassVar[dict[str, float | None]] = dict.fromkeys(
        SEGMENTS
    )  # the package's width, from the config

    def grasp_width(self, name: str, cfg: SimConfig) -> float:
        return 2 * cfg.package.segment_half_size[1]

    def configure_scene(self, spec: mujoco.MjSpec, cfg: SimConfig) -> None:
        pk = cfg.package
        hx, hy, hz = pk.segment_half_size
        for name in SEGMENTS:
            geom = spec.geom(name)
            geom.size = mjcf_floats(hx, hy, hz)
            geom.mass = mjcf_float(pk.segment_mass)
            geom.friction[0] = mjcf_float(cfg.object_friction)
        spec.body("pkg_0").pos = [-0.2, 0.05, mjcf_float(hz)]
        for name in SEGMENTS[1:]:
            spec.body(name).pos = mjcf_floats(2 * hx + SEGMENT_GAP, 0, 0)
        for name in HINGES:
            hinge = spec.joint(name)
            hinge.pos = mjcf_floats(-hx - SEGMENT_GAP / 2, 0, 0)
            hinge.stiffness[0] = mjcf_float(pk.bend_stiffness)
            hinge.damping[0] = mjcf_float(pk.bend_damping)

    def bind(self, env: SimEnv) -> None:
        super().bind(env)
        self.pkg_geoms = np.array([env.model_id(mujoco.mjtObj.mjOBJ_GEOM, n) for n in SEGMENTS])
        self.pkg_bodies = np.array([env.model_id(mujoco.mjtObj.mjOBJ_BODY, n) for n in SEGMENTS])

    def reset(self) -> None:
        self._pkg_prev = None
        self.env.place_free_body("pkg_0", -0.22, 0.0, self.env.config.package.segment_half_size[2])

    def package_bottom(self) -> float:
        """Lowest point (m) of the package's segment boxes."""
        d = self.env.data
        half = np.asarray(self.env.config.package.segment_half_size)
        zs = d.geom_xpos[self.pkg_geoms, 2]
        rz = np.abs(d.geom_xmat[self.pkg_geoms].reshape(-1, 3, 3)[:, 2, :]) @ half
        return float(np.min(zs - rz))

    def update_stages(self, stages: dict[str, bool]) -> None:
        env = self.env
        held = bool(env.held_roots())
        pos = env.data.xpos[self.pkg_bodies].copy()
        prev = self._pkg_prev if self._pkg_prev is not None else pos
        vel = (pos - prev) * COMMAND_HZ
        self._pkg_prev = pos
        pk = env.config.package
        stages["pickup"] = stages["pickup"] or lifted(self.package_bottom(), held, pk)
        if stages["pickup"] and not stages["placement"]:
            stages["placement"] = placed(
                pos, vel, held, TRAY_POS[:2], TRAY_INNER_HALF, TRAY_WALL_HEIGHT, pk
            )
