"""What ``calibration.json`` holds, and the calibrated streams it defines (DESIGN.md 3.1).

Pure data and arithmetic: :class:`Calibration` (pydantic, no file I/O; read and
write it with :mod:`csdw_core.io.calibration_io`), its ``(J,)`` array view
:class:`ChannelArrays`, :func:`calibrated_streams` and :func:`check_episode`.
:mod:`csdw_core.calibration` computes a Calibration, :mod:`csdw_core.scoring`
uses one; both import this module and not each other's internals.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field

from csdw_core.constants import ACTION, OBS_STATE
from csdw_core.episodes import Episode
from csdw_core.errors import ChannelMapError, DatasetError

CALIBRATION_VERSION = 1

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
"""A float that must be finite (NaN, Infinity and -Infinity are refused)."""


class NoActiveChannelError(DatasetError):
    """No paired channel is active: every weight would be 1, so calibration refuses.

    ``reasons`` maps each channel name to why it is inactive (constant command,
    constant state, command identical to state on every frame, ...).
    """

    def __init__(self, reasons: dict[str, str], *, file: str | Path | None = None) -> None:
        self.reasons = dict(reasons)
        listed = "; ".join(f"{name}: {why}" for name, why in self.reasons.items())
        super().__init__(
            f"no paired channel is active, so every weight would be 1 ({listed}); "
            "check the channel map (command and state features) and the recording",
            file=file,
            field=ACTION,
        )


class ChannelCalibration(BaseModel):
    """Calibration of one paired channel ``j`` (all scores use calibrated units, [0, 1] = lo..hi)."""

    model_config = ConfigDict(use_attribute_docstrings=True, extra="forbid")

    name: str = Field(..., min_length=1)
    """Channel name (the command feature's name)."""
    gripper: bool
    """Gripper channel: keeps command targets in every setting."""
    active: bool
    """False when a stream is constant (range below ``range_epsilon``), the command is identical to the state on every frame, or the changes never correlate: contributes 0."""
    inactive_reason: str | None = None
    """Why the channel is inactive, when it is."""
    shared_range: bool
    """Both streams use one range (same units); otherwise one range per stream."""
    lo_command: FiniteFloat
    """Raw command value mapped to 0 (``lo_u``)."""
    hi_command: FiniteFloat
    """Raw command value mapped to 1 (``hi_u``); above ``lo_command`` on an active channel."""
    lo_state: FiniteFloat
    """Raw state value mapped to 0 before the polarity flip (``lo_s``)."""
    hi_state: FiniteFloat
    """Raw state value mapped to 1 before the polarity flip (``hi_s``); above ``lo_state`` on an active channel."""
    polarity: int
    """+1, or -1 when state changes anti-correlate with command changes (``s -> 1 - s``)."""
    response_frames: int = Field(..., ge=1)
    """Response time ``k_j`` in frames (at most ``Calibration.k_max_frames``)."""
    response_s: FiniteFloat = Field(..., gt=0.0)
    """Response time ``k_j / fps`` in seconds."""
    response_corr: FiniteFloat = Field(..., ge=-1.0 - 1e-9, le=1.0 + 1e-9)
    """The correlation at the chosen lag (diagnostic), in [-1, 1]."""
    noise_floor: FiniteFloat = Field(..., ge=0.0)
    """``nu_j`` (calibrated units): gaps at or below it score 0."""
    noise_jitter: FiniteFloat = Field(..., ge=0.0)
    """Term (i) of ``nu_j``: jitter_multiplier x robust std of static state jitter."""
    noise_quantum: FiniteFloat = Field(..., ge=0.0)
    """Term (ii) of ``nu_j``: quantum_multiplier x the encoder quantum (0 when not quantised)."""
    noise_residual: FiniteFloat = Field(..., ge=0.0)
    """Term (iii) of ``nu_j``: median of ``|u_t - s_{t+k_j}|``."""
    response_rate: FiniteFloat = Field(..., gt=0.0)
    """``v_j``: high percentile of per-frame state speed (calibrated units per frame)."""
    gap_scale: FiniteFloat = Field(..., gt=0.0)
    """Scale of the gap score ``g = clip((|e| - nu_j) / gap_scale, 0, 1)``."""

    @pydantic.field_validator("polarity")
    @classmethod
    def _polarity(cls, v: int) -> int:
        if v not in (1, -1):
            raise ValueError(f"polarity must be +1 or -1, got {v}")
        return v

    @pydantic.model_validator(mode="after")
    def _ranges(self) -> ChannelCalibration:
        if self.active:
            if self.inactive_reason is not None:
                raise ValueError(f"channel {self.name!r} is active but has an inactive_reason")
            for stream, lo, hi in (
                ("command", self.lo_command, self.hi_command),
                ("state", self.lo_state, self.hi_state),
            ):
                if not hi > lo:
                    raise ValueError(
                        f"active channel {self.name!r}: hi_{stream} ({hi}) must be above "
                        f"lo_{stream} ({lo})"
                    )
        elif not self.inactive_reason:
            raise ValueError(f"inactive channel {self.name!r} needs an inactive_reason")
        return self


class Calibration(BaseModel):
    """Everything scoring needs from the training episodes (``calibration.json``).

    Validated on construction and on load: every number finite and in range, active
    channels with ``hi > lo``, response times within ``k_max_frames`` and the
    longest calibrating episode, ``k_bar`` within the training frames, at least
    one active channel. :func:`check_calibration_applies` checks it against the
    dataset it is applied to.
    """

    model_config = ConfigDict(use_attribute_docstrings=True, extra="forbid")

    version: Literal[1] = CALIBRATION_VERSION
    """Format version of this file."""
    channels: list[ChannelCalibration] = Field(..., min_length=1)
    """Per paired channel, in episode column order (names unique)."""
    fps: FiniteFloat = Field(..., gt=0.0, le=10_000.0)
    """Frames per second of the dataset."""
    k_bar: int = Field(..., ge=1)
    """Spread / smoothing width in frames (median response time over active channels)."""
    cue_scales: dict[str, float]
    """Dataset-level scales of the profiles: keys ``r``, ``E``, ``dE``."""
    config_hash: str = Field(..., pattern=r"^[0-9a-f]{12}$")
    """:meth:`CsdwConfig.config_hash` of the config used to calibrate."""
    episodes: list[Annotated[int, Field(ge=0)]]
    """Episode indices of the training episodes used (unique)."""
    inactive: list[str]
    """Names of the inactive channels."""
    inactive_reasons: dict[str, str] = Field(default_factory=dict)
    """Inactive channel name -> why (constant command, constant state, command identical to state on every frame, ...)."""
    num_frames: int = Field(0, ge=0)
    """Training frames seen."""
    skipped_episodes: list[Annotated[int, Field(ge=0)]] = Field(default_factory=list)
    """Training episodes skipped as shorter than ``csdw_core.episodes.MIN_EPISODE_FRAMES``."""
    k_max_frames: int | None = Field(None, ge=1)
    """``K_max`` in frames: the longest response time searched (None in older files)."""
    longest_episode_frames: int | None = Field(None, ge=1)
    """Frames of the longest calibrating episode (None in older files)."""
    episodes_fingerprint: str | None = Field(None, pattern=r"^[0-9a-f]{16}$")
    """:class:`csdw_core.episodes.EpisodeFingerprint` of the calibrating episodes (None in older files)."""
    quantile_rank_error: FiniteFloat = Field(0.0, ge=0.0, le=1.0)
    """Largest guaranteed relative rank error of the percentiles used (0: all exact; the MAD of the jitter term: twice it)."""

    @pydantic.field_validator("cue_scales")
    @classmethod
    def _cue_keys(cls, v: dict[str, float]) -> dict[str, float]:
        missing = {"r", "E", "dE"} - set(v)
        if missing:
            raise ValueError(f"cue_scales lacks keys {sorted(missing)}")
        extra = set(v) - {"r", "E", "dE"}
        if extra:
            raise ValueError(f"cue_scales has unknown keys {sorted(extra)}")
        if any(not np.isfinite(x) or x <= 0 for x in v.values()):
            raise ValueError(f"cue_scales must be finite and > 0, got {v}")
        return v

    @pydantic.model_validator(mode="after")
    def _consistent(self) -> Calibration:
        names = [c.name for c in self.channels]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"channel names repeat: {dup}")
        if len(set(self.episodes)) != len(self.episodes):
            raise ValueError("episodes repeat")
        inactive = [c.name for c in self.channels if not c.active]
        if sorted(self.inactive) != sorted(inactive):
            raise ValueError(f"inactive {self.inactive} does not match the channels' {inactive}")
        if self.inactive_reasons and sorted(self.inactive_reasons) != sorted(inactive):
            raise ValueError(f"inactive_reasons must name exactly the inactive channels {inactive}")
        if len(inactive) == len(names):
            raise ValueError(
                "no channel is active (every weight would be 1): "
                + "; ".join(f"{c.name}: {c.inactive_reason}" for c in self.channels)
            )
        for c in self.channels:
            if abs(c.response_s - c.response_frames / self.fps) > 1e-6 * max(1.0, c.response_s):
                raise ValueError(
                    f"channel {c.name!r}: response_s {c.response_s} != response_frames / fps "
                    f"({c.response_frames} / {self.fps})"
                )
            if self.k_max_frames is not None and c.response_frames > self.k_max_frames:
                raise ValueError(
                    f"channel {c.name!r}: response_frames {c.response_frames} exceeds "
                    f"k_max_frames {self.k_max_frames}"
                )
            longest = self.longest_episode_frames or self.num_frames
            if longest and c.response_frames >= longest:
                raise ValueError(
                    f"channel {c.name!r}: response_frames {c.response_frames} is not shorter "
                    f"than the longest calibrating episode ({longest} frames)"
                )
        longest = self.longest_episode_frames or self.num_frames
        if longest and self.k_bar > longest:
            raise ValueError(f"k_bar {self.k_bar} exceeds the longest episode ({longest} frames)")
        if self.longest_episode_frames and self.num_frames < self.longest_episode_frames:
            raise ValueError(
                f"num_frames {self.num_frames} is below longest_episode_frames "
                f"{self.longest_episode_frames}"
            )
        return self

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.channels]

    def arrays(self) -> ChannelArrays:
        """The per-channel numbers as ``(J,)`` arrays for vectorised scoring."""
        return ChannelArrays.from_calibration(self)


def check_calibration_applies(
    calib: Calibration,
    channel_names: Sequence[str],
    fps: float,
    *,
    fingerprint: str | None = None,
    file: str | Path | None = None,
) -> None:
    """Refuse a calibration that was not made for this dataset.

    Args:
        calib: the calibration.
        channel_names: ``(J,)`` the dataset's paired channel names, in column order.
        fps: the dataset's frames per second.
        fingerprint: :class:`~csdw_core.episodes.EpisodeFingerprint` of the dataset's
            episodes listed in ``calib.episodes`` (checked when both are known).
        file: the dataset (named in the error).

    Raises:
        ChannelMapError: channel count or names differ.
        DatasetError: fps differs (relative 1e-6), or the calibrating episodes changed.
    """
    names = list(channel_names)
    if len(names) != len(calib.channels):
        raise ChannelMapError(
            f"the calibration has {len(calib.channels)} channels, the dataset {len(names)}",
            file=file,
            field="channels",
        )
    if names != calib.names:
        raise ChannelMapError(
            f"the calibration's channels {calib.names} are not the dataset's paired channels "
            f"{names}: score with the channel map used to calibrate",
            file=file,
            field="channels",
        )
    if not np.isfinite(fps) or abs(float(fps) - calib.fps) > 1e-6 * calib.fps:
        raise DatasetError(
            f"the calibration was made at {calib.fps} fps, the dataset has {fps} fps",
            file=file,
            field="fps",
        )
    if fingerprint is not None and calib.episodes_fingerprint is not None:
        if fingerprint != calib.episodes_fingerprint:
            raise DatasetError(
                "the calibrating episodes of this dataset differ from those the calibration "
                f"was made from (fingerprint {fingerprint} != {calib.episodes_fingerprint})",
                file=file,
                field="episodes",
            )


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


def check_episode(ep: Episode, num_channels: int | None = None, *, min_frames: int = 2) -> None:
    """Raise ``DatasetError`` naming episode and field for unusable episodes.

    Checks: at least one paired channel, at least ``min_frames`` frames (two by
    default: scoring needs a next frame), finite values, and (when given) the
    expected number of channels.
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
    if t < min_frames:
        raise DatasetError(
            f"episode is shorter than {'two' if min_frames == 2 else min_frames} frames "
            f"({t} frame{'s' if t != 1 else ''})",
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
