"""Package transfer's stage detectors, as pure functions (tested on constructed states).

* **pickup** (:func:`lifted`): a hand holds the package and its lowest point
  is at least ``lift_clearance`` above the table.
* **placement** (:func:`placed`): no hand holds the package, every segment's
  centre lies inside the tray's inner rectangle and below its wall top, and
  every segment moves slower than ``rest_speed`` (released, resting inside).
"""

from __future__ import annotations

import numpy as np

from csdw_core.sim.config import PackageConfig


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
