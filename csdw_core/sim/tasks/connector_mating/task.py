"""Connector mating (:class:`Task`): housing A's cavity from the config, start poses."""

from __future__ import annotations

from typing import ClassVar

import mujoco

from csdw_core.sim.config import SimConfig
from csdw_core.sim.scene import mjcf_float, mjcf_floats
from csdw_core.sim.tasks.insertion import InsertionTask, configure_carriage, configure_hole_walls

CONN_A_HALF = (0.035, 0.02, 0.02)
"""Connector half A (housing, left hand) outer half sizes; mouth on its +x face."""
CONN_B_HALF = (0.045, 0.01, 0.01)
"""Connector half B (male, right hand) half sizes; tip on its -x face."""
OBJECT_GEOMS = ("conn_a_back", "conn_a_top", "conn_a_bot", "conn_a_l", "conn_a_r", "conn_b")
"""The colliding geoms of both halves (their friction is the config's ``object_friction``)."""


class Task(InsertionTask):
    """Pick one connector half with each arm and push B into A until the latch engages."""

    objects = ("conn_a", "conn_b")
    grasp_widths: ClassVar[dict[str, float | None]] = {
        "conn_a": 2 * CONN_A_HALF[1],
        "conn_b": 2 * CONN_B_HALF[1],
    }
    config_field = "connector"
    socket = "conn_a"
    mouth_site = "conn_a_mouth"
    plug = "conn_b"
    tip_site = "conn_b_tip"
    plug_axis = (-1.0, 0.0, 0.0)

    def configure_scene(self, spec: mujoco.MjSpec, cfg: SimConfig) -> None:
        ins = cfg.connector
        ax, ay, az = CONN_A_HALF
        hole = CONN_B_HALF[1] + ins.clearance
        wall = min(ay, az) - hole
        if wall <= 0.002:
            raise ValueError("connector clearance too large for the housing")
        cav = ins.seat_depth + 0.004
        # the walls live in conn_a_mouth, rotated by 180 degrees about z: +x is the insertion
        configure_hole_walls(spec, "conn_a", cav, hole, wall / 2, back=False)
        back_len = 2 * ax - cav
        back = spec.geom("conn_a_back")
        back.pos = mjcf_floats(-ax + back_len / 2, 0, 0)
        back.size = mjcf_floats(back_len / 2, ay, az)
        spec.body("conn_a_mouth").ipos = mjcf_floats(cav / 2, 0, 0)
        for name in OBJECT_GEOMS:
            spec.geom(name).friction[0] = mjcf_float(cfg.object_friction)
        configure_carriage(spec, "conn_a", ins)

    def reset(self) -> None:
        super().reset()
        self.env.place_free_body("conn_a", -0.17, -0.08, CONN_A_HALF[2])
        self.env.place_free_body("conn_b", 0.17, -0.08, CONN_B_HALF[2])
