"""The scripted operator of connector mating: one half in each hand, present, push B into A."""

from __future__ import annotations

import numpy as np

from csdw_core.sim.tasks.connector_mating.task import CONN_A_HALF, CONN_B_HALF
from csdw_core.sim.teleop import Operator, Script


def script(op: Operator) -> Script:
    yield from op.hold(op.rng.uniform(0.2, 0.5))
    # both hands pick their half (the operator moves both at once)
    okl = yield from op.grasp("left", "conn_a")
    if not okl:
        return
    okr = yield from op.grasp("right", "conn_b")
    if not okr:
        return
    # present A with its mouth facing +x, B behind it facing A
    rel_a = op.in_hand("left", "conn_a")
    pa = np.array([-0.07, -0.02, 0.17]) + op.jitter(0.5)
    goal_a = op.hand_for((pa, np.eye(3)), rel_a)
    rel_b = op.in_hand("right", "conn_b")
    pb = pa + np.array([CONN_A_HALF[0] + CONN_B_HALF[0] + 0.06, 0.0, 0.0]) + op.jitter(0.5)
    goal_b = op.hand_for((pb, np.eye(3)), rel_b)
    via = {
        "left": (op.target["left"][0] + goal_a[0]) / 2 + [0, 0, 0.06],
        "right": (op.target["right"][0] + goal_b[0]) / 2 + [0, 0, 0.06],
    }
    yield from op.move({"left": goal_a, "right": goal_b}, via=via)
    yield from op.hold(op.rng.uniform(0.2, 0.4))
    if not (
        yield from op.insert(
            "right", "conn_b", "conn_b_tip", np.array([-1.0, 0, 0]), "conn_a_mouth"
        )
    ):
        return
    yield from op.release("right", retreat=np.array([0.05, 0.0, 0.06]))
