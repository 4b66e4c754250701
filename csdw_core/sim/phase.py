"""The ground-truth interaction phase of a frame, as a pure function of what the core measures.

The env core (:meth:`csdw_core.sim.env.CsdwSimEnv._phase`) measures pad
contacts, held objects, pressing forces and the task's engagement
(:meth:`csdw_core.sim.task_base.SimTask.constrained`); :func:`phase_code`
turns them into a phase code (tested in ``tests/sim/test_stages.py``).
"""

from __future__ import annotations

from csdw_core.constants import PHASES


def phase_code(
    *,
    constrained: bool,
    grasping: bool,
    holding: bool,
    recently_released: bool,
) -> int:
    """The ground-truth interaction phase (index into ``csdw_core.constants.PHASES``).

    Priority: ``constrained_contact`` (a held object is pushed against the
    environment or engaged and not yet latched) > ``grasping`` (fingers close
    on an object not yet held, or held for under 0.25 s) > ``holding`` > ``released``
    (nothing held, a release less than 1 s ago) > ``free``.
    """
    if constrained:
        name = "constrained_contact"
    elif grasping:
        name = "grasping"
    elif holding:
        name = "holding"
    elif recently_released:
        name = "released"
    else:
        name = "free"
    return PHASES.index(name)
