"""Toy task: grasp the cube (stage ``grasped``), then hold it 3 cm above the table (``lifted``)."""

from __future__ import annotations

from typing import ClassVar

import mujoco

from csdw_core.sim.config import SimConfig
from csdw_core.sim.task_base import SimTask

CUBE_HALF = 0.015


class Task(SimTask):
    objects = ("cube",)
    grasp_widths: ClassVar[dict[str, float | None]] = {"cube": 2 * CUBE_HALF}

    def configure_scene(self, spec: mujoco.MjSpec, cfg: SimConfig) -> None:
        spec.geom("cube").friction[0] = cfg.object_friction

    def bind(self, env) -> None:
        super().bind(env)
        self.cube = env.model_id(mujoco.mjtObj.mjOBJ_BODY, "cube")

    def reset(self) -> None:
        self.env.place_free_body("cube", -0.15, 0.05, CUBE_HALF)

    def update_stages(self, stages: dict[str, bool]) -> None:
        held = bool(self.env.held_roots())
        stages["grasped"] = stages["grasped"] or held
        bottom = float(self.env.data.xpos[self.cube, 2]) - CUBE_HALF
        stages["lifted"] = stages["lifted"] or (held and bottom > 0.03)
