"""Toy task's operator: grasp the cube with the left hand and lift it 8 cm."""

from __future__ import annotations

import numpy as np

from csdw_core.sim.teleop import Operator, Script


def script(op: Operator) -> Script:
    if not (yield from op.grasp("left", "cube")):
        return
    p, r = op.target["left"]
    yield from op.move({"left": (p + np.array([0.0, 0.0, 0.08]), r)}, min_s=0.5)
    yield from op.wait(lambda: op.env.stages["lifted"], timeout=1.0)
