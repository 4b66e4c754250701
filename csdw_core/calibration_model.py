"""What ``calibration.json`` holds, and the calibrated streams it defines (DESIGN.md 3.1).

Pure data and arithmetic: :class:`Calibration` (pydantic, no file I/O; read and
write it with :mod:`csdw_core.io.calibration_io`), its ``(J,)`` array view
:class:`ChannelArrays`, :func:`calibrated_streams` and :func:`check_episode`.
:mod:`csdw_core.calibration` computes a Calibration, :mod:`csdw_core.scoring`
uses one; both import this module and not each other's internals.
"""

from __future__ import annotations

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field

from csdw_core.constants import ACTION, OBS_STATE
from csdw_core.episodes import Episode
from csdw_core.errors import DatasetError

CALIBRATION_VERSION = 1


class ChannelCalibration(BaseModel):
    """Calibration of one paired channel ``j`` (all scores use calibrated units, [0, 1] = lo..hi)."""

    model_config = ConfigDict(use_attribute_docstrings=True, extra="forbid")

    name: str
    """Channel name (the command feature's name)."""
    gripper: bool
    """Gripper channel: keeps command targets in every setting."""
    active: bool
    """False when a stream's range is below ``range_epsilon`` (or it never correlates): contributes 0."""
    inactive_reason: str | None = None
    """Why the channel is inactive, when it is."""
    shared_range: bool
    """Both streams use one range (same units); otherwise one range per stream."""
    lo_command: float
    """Raw command value mapped to 0 (``lo_u``)."""
    hi_command: float
    """Raw command value mapped to 1 (``hi_u``)."""
    lo_state: float
    """Raw state value mapped to 0 before the polarity flip (``lo_s``)."""
    hi_state: float
    """Raw state value mapped to 1 before the polarity flip (``hi_s``)."""
    polarity: int
    """+1, or -1 when state changes anti-correlate with command changes (``s -> 1 - s``)."""
    response_frames: int = Field(..., ge=1)
    """Response time ``k_j`` in frames."""
    response_s: float
    """Response time ``k_j / fps`` in seconds."""
    response_corr: float
    """The correlation at the chosen lag (diagnostic)."""
    noise_floor: float = Field(..., ge=0.0)
    """``nu_j`` (calibrated units): gaps at or below it score 0."""
    noise_jitter: float = Field(..., ge=0.0)
    """Term (i) of ``nu_j``: jitter_multiplier x robust std of static state jitter."""
    noise_quantum: float = Field(..., ge=0.0)
    """Term (ii) of ``nu_j``: quantum_multiplier x the encoder quantum (0 when not quantised)."""
    noise_residual: float = Field(..., ge=0.0)
    """Term (iii) of ``nu_j``: median of ``|u_t - s_{t+k_j}|``."""
    response_rate: float = Field(..., gt=0.0)
    """``v_j``: high percentile of per-frame state speed (calibrated units per frame)."""
    gap_scale: float = Field(..., gt=0.0)
    """Scale of the gap score ``g = clip((|e| - nu_j) / gap_scale, 0, 1)``."""

    @pydantic.field_validator("polarity")
    @classmethod
    def _polarity(cls, v: int) -> int:
        if v not in (1, -1):
            raise ValueError(f"polarity must be +1 or -1, got {v}")
        return v


class Calibration(BaseModel):
    """Everything scoring needs from the training episodes (``calibration.json``)."""

    model_config = ConfigDict(use_attribute_docstrings=True, extra="forbid")

    version: int = CALIBRATION_VERSION
    """Format version of this file."""
    channels: list[ChannelCalibration]
    """Per paired channel, in episode column order."""
    fps: float = Field(..., gt=0.0)
    """Frames per second of the dataset."""
    k_bar: int = Field(..., ge=1)
    """Spread / smoothing width in frames (median response time over active channels)."""
    cue_scales: dict[str, float]
    """Dataset-level scales of the profiles: keys ``r``, ``E``, ``dE``."""
    config_hash: str
    """:meth:`CsdwConfig.config_hash` of the config used to calibrate."""
    episodes: list[int]
    """Episode indices of the training episodes used."""
    inactive: list[str]
    """Names of the inactive channels."""
    num_frames: int = 0
    """Training frames seen."""

    @pydantic.field_validator("cue_scales")
    @classmethod
    def _cue_keys(cls, v: dict[str, float]) -> dict[str, float]:
        missing = {"r", "E", "dE"} - set(v)
        if missing:
            raise ValueError(f"cue_scales lacks keys {sorted(missing)}")
        if any(not np.isfinite(x) or x <= 0 for x in v.values()):
            raise ValueError(f"cue_scales must be finite and > 0, got {v}")
        return v

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.channels]

    def arrays(self) -> ChannelArrays:
        """The per-channel numbers as ``(J,)`` arrays for vectorised scoring."""
        return ChannelArrays.from_calibration(self)


class ChannelArrays:
    """``(J,)`` numpy views of a :class:`Calibration`, with safe spans for inactive channels."""

    def __init__(self, calib: Calibration) -> None:
        ch = calib.channels
        self.active = np.array([c.active for c in ch], dtype=bool)
        self.gripper = np.array([c.gripper for c in ch], dtype=bool)
        self.lo_u = np.array([c.lo_command for c in ch], dtype=np.float64)
        self.lo_s = np.array([c.lo_state for c in ch], dtype=np.float64)
        span_u = np.array([c.hi_command - c.lo_command for c in ch], dtype=np.float64)
        span_s = np.array([c.hi_state - c.lo_state for c in ch], dtype=np.float64)
        self.span_u = np.where(self.active, span_u, 1.0)
        self.span_s = np.where(self.active, span_s, 1.0)
        self.flip = np.array([c.polarity < 0 for c in ch], dtype=bool)
        self.k = np.array([c.response_frames for c in ch], dtype=np.int64)
        self.nu = np.array([c.noise_floor for c in ch], dtype=np.float64)
        self.v = np.array([c.response_rate for c in ch], dtype=np.float64)
        self.gap_scale = np.array([c.gap_scale for c in ch], dtype=np.float64)

    @classmethod
    def from_calibration(cls, calib: Calibration) -> ChannelArrays:
        return cls(calib)


# ---------------------------------------------------------------------------------------
# validation and calibrated streams


def check_episode(ep: Episode, num_channels: int | None = None) -> None:
    """Raise ``DatasetError`` naming episode and field for unusable episodes.

    Checks: at least one paired channel, at least two frames, finite values, and
    (when given) the expected number of channels.
    """
    t, j = ep.command.shape
    if j == 0:
        raise DatasetError(
            "episode has zero paired channels (no command coordinate pairs with a state one)",
            episode=ep.episode_index,
            field=ACTION,
        )
    if num_channels is not None and j != num_channels:
        raise DatasetError(
            f"episode has {j} paired channels but the calibration has {num_channels}",
            episode=ep.episode_index,
            field=ACTION,
        )
    if t < 2:
        raise DatasetError(
            f"episode is shorter than two frames ({t} frame{'s' if t != 1 else ''})",
            episode=ep.episode_index,
            field=ACTION,
        )
    for arr, name in ((ep.command, ACTION), (ep.state, OBS_STATE)):
        bad = ~np.isfinite(arr)
        if bad.any():
            frame, col = np.argwhere(bad)[0]
            raise DatasetError(
                f"non-finite value {arr[frame, col]} at frame {frame}, paired channel {col}",
                episode=ep.episode_index,
                field=f"{name}[{col}]",
            )


def calibrated_streams(
    command: np.ndarray, state: np.ndarray, arrays: ChannelArrays
) -> tuple[np.ndarray, np.ndarray]:
    """Calibrated ``u, s`` (each ``(T, J)``) from raw ``U, S`` (each ``(T, J)``).

    ``u = (U - lo_u)/(hi_u - lo_u)``, ``s = (S - lo_s)/(hi_s - lo_s)``, then
    ``s -> 1 - s`` where the polarity is negative. Inactive channels are 0.
    """
    u = (command - arrays.lo_u) / arrays.span_u
    s = (state - arrays.lo_s) / arrays.span_s
    s = np.where(arrays.flip, 1.0 - s, s)
    u[:, ~arrays.active] = 0.0
    s[:, ~arrays.active] = 0.0
    return u, s
