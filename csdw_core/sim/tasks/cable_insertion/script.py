"""The scripted operator of cable insertion: pick the plug (left), hand it over, insert (right)."""

from __future__ import annotations

import numpy as np

from csdw_core.sim.teleop import Operator, Script


def script(op: Operator) -> Script:
    yield from op.hold(op.rng.uniform(0.2, 0.5))
    if not (yield from op.grasp("left", "plug")):
        return
    p, r = op.target["left"]
    yield from op.move({"left": (p + np.array([0, 0, op.rng.uniform(0.06, 0.1)]), r)}, min_s=0.4)
    if not (yield from op.handover("plug", "left", "right", np.eye(3))):
        return
    home_l = op.fk("left", op.env.home_q)
    yield from op.move({"left": home_l}, hesitate=False)
    if not (
        yield from op.insert("right", "plug", "plug_tip", np.array([1.0, 0, 0]), "socket_mouth")
    ):
        return
    yield from op.release("right", retreat=np.array([0.04, 0.0, 0.07]))
