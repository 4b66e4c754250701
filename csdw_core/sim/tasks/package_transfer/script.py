"""The scripted operator of package transfer: pick (left), hand over, carry over the tray, drop."""

from __future__ import annotations

import numpy as np

from csdw_core.sim.tasks.package_transfer.task import TRAY_POS
from csdw_core.sim.teleop import Operator, Script, align


def script(op: Operator) -> Script:
    yield from op.hold(op.rng.uniform(0.2, 0.5))
    if not (yield from op.grasp("left", "pkg_0")):
        return
    p, r = op.target["left"]
    yield from op.move({"left": (p + np.array([0, 0, op.rng.uniform(0.1, 0.14)]), r)}, min_s=0.5)
    _, rb = op.body_pose("pkg_0")
    r_goal = align(rb @ [1.0, 0, 0] * [1, 1, 0], np.array([1.0, 0, 0])) @ rb
    if (
        not (yield from op.handover("pkg_2", "left", "right", r_goal))
        and op.env.held["right"] is None
    ):
        return
    home_l = op.fk("left", op.env.home_q)
    yield from op.move({"left": home_l}, hesitate=False)
    # carry over the tray: the package's middle above the tray centre, then lower and let go
    tx, ty, _ = TRAY_POS
    rel = op.in_hand("right", "pkg_2")
    _, rb = op.body_pose("pkg_2")
    above = np.array([tx + 0.055, ty, 0.16]) + op.jitter(0.5) * [1, 1, 0]
    goal = op.hand_for((above, rb), rel)
    yield from op.move({"right": goal})
    drop = goal[0] + [0, 0, -op.rng.uniform(0.06, 0.09)]
    yield from op.move({"right": (drop, goal[1])}, speed=0.6 * op.speed)
    yield from op.hold(op.rng.uniform(0.1, 0.3))
    yield from op.release("right", retreat=np.array([0.0, 0.0, 0.08]))
    yield from op.wait(lambda: op.env.stages["placement"], timeout=2.0)
