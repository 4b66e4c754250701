"""Cable insertion (:class:`Task`): the socket's geometry from the config, plug start pose."""

from __future__ import annotations

from typing import ClassVar

import mujoco

from csdw_core.sim.config import SimConfig
from csdw_core.sim.scene import mjcf_float, mjcf_floats
from csdw_core.sim.tasks.insertion import InsertionTask, configure_carriage, configure_hole_walls

PLUG_HALF = (0.05, 0.012, 0.012)
"""Cable plug half sizes (m): +x is the plug axis, the tip at +x (as in ``scene.xml``)."""
SOCKET_POS = (0.17, 0.1, 0.06)
"""Socket mouth centre (m); its axis (insertion direction) is world +x (as in ``scene.xml``)."""
SOCKET_WALL = 0.008
"""Half thickness (m) of the socket's walls."""


class Task(InsertionTask):
    """Hand the plug from the left to the right arm and insert it into the fixed socket."""

    objects = ("plug", "socket")
    grasp_widths: ClassVar[dict[str, float | None]] = {"plug": 2 * PLUG_HALF[1]}
    config_field = "cable"
    socket = "socket"
    mouth_site = "socket_mouth"
    plug = "plug"
    tip_site = "plug_tip"
    plug_axis = (1.0, 0.0, 0.0)
    push_sides = ("right",)

    def configure_scene(self, spec: mujoco.MjSpec, cfg: SimConfig) -> None:
        ins = cfg.cable
        hole = PLUG_HALF[1] + ins.clearance  # whatever enters the hole is captured
        depth = ins.seat_depth + 0.004
        configure_hole_walls(spec, "socket", depth, hole, SOCKET_WALL, back=True)
        bottom = hole + 2 * SOCKET_WALL
        stand_half = max(0.001, (SOCKET_POS[2] - bottom) / 2)
        stand = spec.body("socket").geoms[5]  # the stand: after the five walls (scene.xml)
        stand.pos = mjcf_floats(depth / 2, 0, -(bottom + stand_half))
        stand.size = mjcf_floats(depth / 2 + SOCKET_WALL, 0.02, stand_half)
        spec.geom("plug").friction[0] = mjcf_float(cfg.object_friction)
        configure_carriage(spec, "socket", ins)

    def reset(self) -> None:
        super().reset()
        self.env.place_free_body("plug", -0.15, 0.08, PLUG_HALF[2])
