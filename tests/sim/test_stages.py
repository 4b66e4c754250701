"""Stage detectors and phase codes on constructed states (known answers)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from csdw_core.constants import PHASES
from csdw_core.sim import phase
from csdw_core.sim.config import InsertionConfig, PackageConfig
from csdw_core.sim.tasks import insertion
from csdw_core.sim.tasks.package_transfer import stages as package

INS = InsertionConfig(clearance=0.003, capture_tilt_deg=10.0, capture_window=0.006)
PKG = PackageConfig()


def test_capture_requires_lateral_axial_and_tilt_tolerances():
    axis = np.array([1.0, 0.0, 0.0])
    assert insertion.captured(np.array([0.0, 0.002, 0.0]), axis, INS)
    assert insertion.captured(np.array([0.005, 0.0, -0.0029]), axis, INS)
    # lateral offset beyond the clearance (combined y and z: 0.0025 * sqrt(2) > 0.003)
    assert not insertion.captured(np.array([0.0, 0.0025, 0.0025]), axis, INS)
    # tip still too far in front of the mouth / already past the window
    assert not insertion.captured(np.array([-0.004, 0.0, 0.0]), axis, INS)
    assert not insertion.captured(np.array([0.007, 0.0, 0.0]), axis, INS)
    # tilted by 9 degrees passes, 11 degrees fails
    for deg, ok in ((9.0, True), (11.0, False)):
        a = np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg)), 0.0])
        assert insertion.captured(np.zeros(3), a, INS) is ok
    # pointing away from the socket
    assert not insertion.captured(np.zeros(3), -axis, INS)


def test_capture_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(3,\)"):
        insertion.captured(np.zeros(2), np.ones(3), INS)
    with pytest.raises(ValueError, match="non-zero"):
        insertion.captured(np.zeros(3), np.zeros(3), INS)


def test_detent_and_seat_thresholds():
    x_l, w, x_s, tol = INS.detent_depth, INS.detent_width, INS.seat_depth, INS.seat_tolerance
    assert not insertion.detent_yielded(x_l + w * 0.99, INS)
    assert insertion.detent_yielded(x_l + w * 1.01, INS)
    assert not insertion.seated(x_s - tol * 1.5, INS)
    assert insertion.seated(x_s - tol * 0.5, INS)
    assert INS.seat_depth == pytest.approx(INS.detent_depth + INS.seat_travel)


def test_lifted_needs_hold_and_clearance():
    assert package.lifted(PKG.lift_clearance + 1e-4, True, PKG)
    assert not package.lifted(PKG.lift_clearance - 1e-4, True, PKG)
    assert not package.lifted(0.2, False, PKG)


def _pkg(center, spacing=0.054):
    return np.array([[center[0] + (i - 1) * spacing, center[1], 0.02] for i in range(3)])


def test_placed_inside_resting_released():
    tray, half, top = (0.2, 0.1), (0.12, 0.1), 0.04
    pos = _pkg(tray)
    still = np.zeros((3, 3))
    assert package.placed(pos, still, False, tray, half, top, PKG)
    assert not package.placed(pos, still, True, tray, half, top, PKG)  # still held
    moving = still.copy()
    moving[2] = [0.0, 0.0, -0.2]
    assert not package.placed(pos, moving, False, tray, half, top, PKG)  # still falling
    outside = pos.copy()
    outside[0, 0] = tray[0] - half[0] - 0.01  # one segment hangs over the wall
    assert not package.placed(outside, still, False, tray, half, top, PKG)
    above = pos.copy()
    above[:, 2] = top + 0.01  # resting on the wall top, not inside
    assert not package.placed(above, still, False, tray, half, top, PKG)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        package.placed(pos[:, :2], still, False, tray, half, top, PKG)


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        (
            {"constrained": True, "grasping": True, "holding": True, "recently_released": False},
            "constrained_contact",
        ),
        (
            {"constrained": False, "grasping": True, "holding": True, "recently_released": False},
            "grasping",
        ),
        (
            {"constrained": False, "grasping": False, "holding": True, "recently_released": True},
            "holding",
        ),
        (
            {"constrained": False, "grasping": False, "holding": False, "recently_released": True},
            "released",
        ),
        (
            {"constrained": False, "grasping": False, "holding": False, "recently_released": False},
            "free",
        ),
    ],
)
def test_phase_priority(flags, expected):
    assert PHASES[phase.phase_code(**flags)] == expected
