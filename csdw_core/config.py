"""One pydantic config for every calibration, scoring and label knob (DESIGN.md section 3).

Every default is the precise reading of the paper that ``DESIGN.md`` section 3
fixes. Each choice the design made beyond the paper keeps the *literal* reading of
the paper available as an option (DESIGN 3.5), so the effect of each can be
measured:

==========================  =======================  ===========================
field                       default (DESIGN 3)       literal reading (paper)
==========================  =======================  ===========================
``response_time``           ``position_xcorr``       ``change_xcorr``
``unresolved``              ``noise_aware``          ``literal`` (``1 - rho``)
``cue_scale_values``        ``all`` (zeros incl.)    ``positive``
``rate_discount``           ``linear``               ``rational`` (1/(1+x^2))
``noise_floor``             ``combined``             ``jitter``
``episode_end``             ``unscored``             ``cut``
==========================  =======================  ===========================

The config is frozen and forbids unknown keys. :meth:`CsdwConfig.config_hash` is
the short, stable hash stored with ``calibration.json``, ``weights.parquet`` and
``labels.parquet`` (their provenance); pipeline stage keys hash the whole config.
"""

from __future__ import annotations

import hashlib
import json
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

ADDED_FIELDS: dict[str, object] = {"channel_group": "all"}
"""Fields added after the first published hashes, with the default that leaves them out of it."""


class CsdwConfig(BaseModel):
    """Every knob of CSDW calibration, scoring (paper eqs. 4-5) and the Hybrid labels."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    # ---- 3.1 calibration: ranges -------------------------------------------------------
    range_lo_percentile: float = Field(1.0, ge=0.0, lt=50.0)
    """Lower percentile of a stream's raw values that maps to 0 (``lo``)."""
    range_hi_percentile: float = Field(99.0, gt=50.0, le=100.0)
    """Upper percentile of a stream's raw values that maps to 1 (``hi``)."""
    range_epsilon: float = Field(1e-8, gt=0.0)
    """A stream whose raw range ``hi - lo`` is at or below this is inactive (weight contribution 0)."""
    range_mode: Literal["auto", "shared", "per_stream"] = "auto"
    """``auto``: arm channels with positive polarity and overlapping stream ranges share one range, others (grippers) get one per stream."""
    range_overlap_min: float = Field(0.5, ge=0.0, le=1.0)
    """``auto`` mode: minimum intersection-over-union of the two streams' ranges for a shared range."""

    # ---- 3.1 calibration: response time and polarity ------------------------------------
    K_max_s: float = Field(1.0, gt=0.0)
    """Longest response time considered, in seconds (``K_max``); lags are searched in ``[1, K_max]`` frames."""
    response_time: Literal["position_xcorr", "change_xcorr"] = "position_xcorr"
    """Response time ``k_j``: lag of peak command-position/later-state-position correlation, or (literal) of peak change correlation."""
    response_lag: Literal["ceil", "argmax"] = "ceil"
    """``ceil``: the correlation peak's sub-frame vertex (parabola), rounded up (the state has caught up); ``argmax``: the integer peak (literal)."""
    response_lag_tolerance: float = Field(0.25, ge=0.0, lt=1.0)
    """``ceil`` mode: a vertex within this many frames above an integer lag rounds down to it."""

    # ---- 3.1 calibration: noise floor and response rate ---------------------------------
    noise_floor: Literal["combined", "jitter"] = "combined"
    """``combined``: ``nu_j`` = max(jitter, quantum, median residual); ``jitter``: the jitter term alone (literal)."""
    jitter_multiplier: float = Field(3.0, gt=0.0)
    """Term (i) of ``nu_j``: this many robust stds of the state's frame-to-frame jitter while the command is static."""
    quantum_multiplier: float = Field(1.1, gt=0.0)
    """Term (ii) of ``nu_j``: this many encoder quanta when a stream is quantised."""
    quantised_repeat_fraction: float = Field(0.2, gt=0.0, le=1.0)
    """A stream counts as quantised when at least this fraction of its frame-to-frame changes are exactly 0."""
    static_threshold: float = Field(0.002, gt=0.0)
    """A frame is command-static when ``|u_{t+1} - u_t|`` (calibrated units) is at most this (and at most 1.1 command quanta)."""
    response_rate_percentile: float = Field(90.0, gt=0.0, le=100.0)
    """``v_j``: this percentile of per-frame state speed over transitions above the jitter level."""
    gap_scale_percentile: float = Field(95.0, gt=0.0, le=100.0)
    """Gap score scale: this percentile of the gap excess ``|e| - nu_j`` over training frames where it is positive."""

    # ---- 3.2 channel scores -------------------------------------------------------------
    m: int = Field(3, ge=1)
    """The later window ``L = k_j .. m * k_j`` (frames)."""
    unresolved: Literal["noise_aware", "literal"] = "noise_aware"
    """Unresolved fraction ``U``: ``clip(1 - rho(k_j) - nu_j/|e|, 0, 1)`` or (literal) ``1 - rho(k_j)``."""
    rate_discount: Literal["linear", "rational"] = "linear"
    """Rate discount ``D`` of ``x = rho(k_j)|e|/(k_j v_j)``: ``clip(1 - x, 0, 1)`` or (literal) ``1/(1 + x^2)``."""
    episode_end: Literal["unscored", "cut"] = "unscored"
    """Frames whose response interval is cut by the episode end: unscored (``X = 0``) or scored over the cut windows."""
    pool: Literal["max", "mean", "rms"] = "max"
    """Pooling of channel scores ``X``, ``E``, ``r`` over active channels into frame values."""
    channel_group: Literal["all", "arms", "grippers"] = "all"
    """Channels pooled into the frame values (an ablation knob): every active channel, the
    arm joints only, or the grippers only (calibration is unchanged; cue scales follow)."""

    # ---- 3.3 frame weights --------------------------------------------------------------
    cue_percentile: float = Field(99.0, gt=0.0, le=100.0)
    """Each profile is divided by this percentile of its training-frame values, then clipped to [0, 1]."""
    cue_fallback_percentile: float = Field(95.0, gt=0.0, le=100.0)
    """When the ``cue_percentile`` scale is 0, this percentile of the positive values is used instead."""
    cue_scale_values: Literal["all", "positive"] = "all"
    """Cue scale percentile over all training frames (zeros included) or (literal) over positive values only."""
    k_bar: int | None = Field(None, ge=1)
    """Spread and smoothing width ``k_bar`` in frames; ``None``: the median response time over active channels."""
    spread: Literal["max", "mean", "none"] = "max"
    """How each profile is spread to neighbouring frames over ``k_bar``: max filter, moving average, or not at all."""
    profile_weights: tuple[float, float, float] = (0.5, 0.25, 0.25)
    """Coefficients of ``C_r``, ``C_l``, ``C_e`` in the score (paper eq. 5: 1/2, 1/4, 1/4)."""
    gamma: float = Field(1.0, ge=0.0)
    """Additional emphasis: ``w_t = 1 + gamma * score_t`` (paper eq. 5)."""

    # ---- 3.4 labels ---------------------------------------------------------------------
    hybrid_percentile: float = Field(60.0, ge=0.0, le=100.0)
    """Hybrid uses command targets where the score is at or above this percentile of training-frame scores."""
    hybrid_positive_only: bool = True
    """Frames scoring exactly 0 keep State targets even when the percentile threshold is 0 (else Hybrid = Command)."""

    @model_validator(mode="after")
    def _check(self) -> CsdwConfig:
        if any(w < 0 for w in self.profile_weights):
            raise ValueError(f"profile_weights must be >= 0, got {self.profile_weights}")
        return self

    def k_max_frames(self, fps: float) -> int:
        """``K_max`` in frames at ``fps`` (at least 1)."""
        return max(1, round(self.K_max_s * fps))

    def config_hash(self) -> str:
        """A stable 12-hex-digit sha256 of the resolved config (all fields, sorted keys).

        Fields added after the hash was first published (:data:`ADDED_FIELDS`) enter it only
        when they differ from their default, so earlier configs keep their hash.
        """
        data = self.model_dump(mode="json")
        for name, default in ADDED_FIELDS.items():
            if data.get(name) == default:
                data.pop(name)
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:12]
