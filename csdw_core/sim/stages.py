"""Stage detectors and the ground-truth interaction phase, as pure functions.

Each detector takes plain numbers/arrays measured from the simulator and has a
precise geometric or physical definition (tested on constructed states in
``tests/sim/test_stages.py``). Insertion frames: the socket frame has its origin
at the mouth centre and +x along the insertion direction; ``depth`` is the
engaged plug's travel along that axis (carriage slide position).

Insertion tasks (cable insertion, connector mating):

* **capture** (:func:`captured`): the plug tip lies within ``clearance`` of the
  socket axis, axially within ``[-capture_window / 2, capture_window]`` of the
  mouth, and the plug axis is within ``capture_tilt_deg`` of the socket axis.
  Capture switches the engagement on (a prismatic constraint along the axis).
* **alignment**: engaged at some time, i.e. partial engagement in a pose that
  permits further motion along the axis only.
* **detent yielded** (:func:`detent_yielded`): ``depth > x_L + detent_width``,
  which the detent (force saturating at ``F``) allows only under an axial push
  above ``F``.
* **full_insertion** (:func:`seated`): ``depth >= x_S - seat_tolerance`` after
  the detent yielded; the latch then holds the part (seated and latched).

Package transfer:

* **pickup** (:func:`lifted`): a hand holds the package and its lowest point
  is at least ``lift_clearance`` above the table.
* **placement** (:func:`placed`): no hand holds the package, every segment's
  centre lies inside the tray's inner rectangle and below its wall top, and
  every segment moves slower than ``rest_speed`` (released, resting inside).
"""

from __future__ import annotations

import math

import numpy as np

from csdw_core.constants import PHASES
from csdw_core.sim.config import InsertionConfig, PackageConfig


def captured(tip_local: np.ndarray, axis_local: np.ndarray, ins: InsertionConfig) -> bool:
    """Whether an aligned plug tip engages the socket.

    Args:
        tip_local: ``(3,)`` plug tip position in the socket (mouth) frame.
        axis_local: ``(3,)`` plug axis (unit, tip direction) in the socket frame.
        ins: the engagement tolerances.
    """
    tip = np.asarray(tip_local, dtype=float)
    axis = np.asarray(axis_local, dtype=float)
    if tip.shape != (3,) or axis.shape != (3,):
        raise ValueError(f"tip_local and axis_local must be (3,), got {tip.shape} and {axis.shape}")
    norm = float(np.linalg.norm(axis))
    if not norm > 0:
        raise ValueError("axis_local must be a non-zero vector")
    lateral = math.hypot(tip[1], tip[2])
    cos_tilt = axis[0] / norm
    return bool(
        lateral <= ins.clearance
        and -0.5 * ins.capture_window <= tip[0] <= ins.capture_window
        and cos_tilt >= math.cos(math.radians(ins.capture_tilt_deg))
    )


def detent_yielded(depth: float, ins: InsertionConfig) -> bool:
    """Whether the engaged plug has been pushed through the latch detent."""
    return bool(depth > ins.detent_depth + ins.detent_width)


def seated(depth: float, ins: InsertionConfig) -> bool:
    """Whether the engaged plug reached the seat ``x_S`` (within ``seat_tolerance``)."""
    return bool(depth >= ins.seat_depth - ins.seat_tolerance)


def lifted(bottom_z: float, held: bool, pkg: PackageConfig, table_z: float = 0.0) -> bool:
    """Pickup: held by a hand with the lowest point ``lift_clearance`` above the table."""
    return bool(held and bottom_z >= table_z + pkg.lift_clearance)


def placed(
    segment_pos: np.ndarray,
    segment_vel: np.ndarray,
    held: bool,
    tray_center: tuple[float, float],
    tray_inner_half: tuple[float, float],
    wall_top: float,
    pkg: PackageConfig,
) -> bool:
    """Placement: released and resting inside the tray.

    Args:
        segment_pos: ``(N, 3)`` centres of the package segments.
        segment_vel: ``(N, 3)`` linear velocities of the segments.
        held: whether any hand holds any segment.
        tray_center: tray centre ``(x, y)``.
        tray_inner_half: inner half extents ``(hx, hy)`` of the tray.
        wall_top: height of the tray walls' top.
        pkg: the package config (``rest_speed``).
    """
    pos = np.asarray(segment_pos, dtype=float)
    vel = np.asarray(segment_vel, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3 or vel.shape != pos.shape:
        raise ValueError(
            f"segment_pos and segment_vel must both be (N, 3), got {pos.shape}, {vel.shape}"
        )
    if held:
        return False
    inside = (np.abs(pos[:, 0] - tray_center[0]) <= tray_inner_half[0]) & (
        np.abs(pos[:, 1] - tray_center[1]) <= tray_inner_half[1]
    )
    below = pos[:, 2] <= wall_top
    resting = np.linalg.norm(vel, axis=1) <= pkg.rest_speed
    return bool(np.all(inside & below & resting))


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
