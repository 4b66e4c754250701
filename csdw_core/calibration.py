"""Calibration of the paired channels from training episodes (DESIGN.md 3.1, paper section 4.1).

:func:`calibrate` makes three streaming passes over the training episodes:

1. raw statistics: per-stream values (ranges ``lo``/``hi``), lagged correlations of
   positions and of changes (polarity, response time ``k_j``), exact-repeat counts
   and the smallest step (encoder quantum);
2. calibrated statistics: state jitter while the command is static, residuals
   ``|u_t - s_{t+k_j}|``, state speeds and gaps, giving the noise floor ``nu_j``,
   the response rate ``v_j`` and the gap scale;
3. the dataset-level cue scales of the three profiles (DESIGN 3.3), from the
   frame values of every training frame.

The result, :class:`Calibration`, is what ``calibration.json`` holds.

Memory is bounded: the passes stream the episodes (nothing per episode is kept
but its index and a digest), and every percentile comes from a
:class:`QuantileSketch`, exact up to :data:`EXACT_CAPACITY` values per statistic
and with a guaranteed rank error beyond. Time is linear in frames.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import numpy as np

from csdw_core.calibration_model import (
    CALIBRATION_VERSION,
    Calibration,
    ChannelArrays,
    ChannelCalibration,
    NoActiveChannelError,
    calibrated_streams,
    check_episode,
)
from csdw_core.config import CsdwConfig
from csdw_core.constants import ACTION
from csdw_core.episodes import (
    MIN_EPISODE_FRAMES,
    Episode,
    EpisodeFingerprint,
    EpisodeSource,
    ShortEpisodeWarning,
    iterate,
)
from csdw_core.errors import ConfigError, DatasetError
from csdw_core.scoring import raw_profiles

__all__ = [
    "CALIBRATION_VERSION",
    "EXACT_CAPACITY",
    "SKETCH_CAPACITY",
    "Calibration",
    "ChannelArrays",
    "ChannelCalibration",
    "NoActiveChannelError",
    "QuantileSketch",
    "calibrate",
    "calibrated_streams",
    "check_episode",
    "cue_scale",
    "weighted_percentile",
]

_MAD_TO_STD = 1.4826
"""Robust std = 1.4826 x median absolute deviation (Gaussian consistency)."""

# ---------------------------------------------------------------------------------------
# pass 1: raw statistics


class _LagCorr:
    """Pooled Pearson correlation of ``a_t`` with ``b_{t+k}`` for lags ``k in lags``.

    Each episode and lag is demeaned over its own overlap, so a state that is the
    command delayed by ``k`` frames correlates exactly 1 at lag ``k``.
    """

    def __init__(self, lags: np.ndarray, num_channels: int) -> None:
        self.lags = lags
        self.sab = np.zeros((len(lags), num_channels))
        self.saa = np.zeros((len(lags), num_channels))
        self.sbb = np.zeros((len(lags), num_channels))

    def add(self, a: np.ndarray, b: np.ndarray) -> None:
        t = a.shape[0]
        for i, k in enumerate(self.lags):
            n = t - k
            if n < 2:
                continue
            x = a[:n] - a[:n].mean(axis=0)
            y = b[k:] - b[k:].mean(axis=0)
            self.sab[i] += np.einsum("tj,tj->j", x, y)
            self.saa[i] += np.einsum("tj,tj->j", x, x)
            self.sbb[i] += np.einsum("tj,tj->j", y, y)

    def corr(self) -> np.ndarray:
        """``(K, J)`` correlations; 0 where a variance is 0."""
        den = np.sqrt(self.saa * self.sbb)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(den > 0, self.sab / np.where(den > 0, den, 1.0), 0.0)


def _caught_up_lag(corr: np.ndarray, best: int, tol: float) -> int:
    """The lag (frames, ``corr[i]`` is lag ``i + 1``) at which the state has caught up.

    The vertex of the parabola through the peak and its neighbours gives the
    sub-frame lag ``k*`` (a first-order follower lags a non-integer number of
    frames); ``ceil(k* - tol)``, within ``[1, len(corr)]``. At the integer lag
    below ``k*`` the state has not yet caught up and steady tracking would look
    unfulfilled by the fraction ``1 - k/k*``.
    """
    if best <= 0 or best >= len(corr) - 1:
        return best + 1
    y0, y1, y2 = corr[best - 1], corr[best], corr[best + 1]
    curv = y0 - 2.0 * y1 + y2
    if curv >= 0:
        return best + 1
    k_star = best + 1 + 0.5 * (y0 - y2) / curv
    return int(np.clip(np.ceil(k_star - tol), 1, len(corr)))


# ---------------------------------------------------------------------------------------
# bounded-memory quantiles

EXACT_CAPACITY = 1 << 17
"""Values a :class:`QuantileSketch` keeps exactly (131,072, about 87 episodes of 1,500 frames)."""
SKETCH_CAPACITY = 1 << 15
"""Values a compacted level of a :class:`QuantileSketch` holds before it is compacted again."""


class _Tail:
    """The ``size`` largest (``top``) or smallest values seen so far, exactly.

    Holds up to ``2 * size`` values between trims; :meth:`offer` returns the values
    that do not belong (or no longer belong) to the tail, for the sketch's middle.
    """

    def __init__(self, size: int, top: bool) -> None:
        self.size = size
        self.top = top
        self.parts: list[np.ndarray] = []
        self.held = 0
        self.bound: float | None = None  # the tail's innermost value once it is full

    def offer(self, v: np.ndarray) -> np.ndarray:
        if self.bound is not None:
            sel = v > self.bound if self.top else v < self.bound
            rest, v = v[~sel], v[sel]
        else:
            rest = v[:0]
        if v.size:
            self.parts.append(v)
            self.held += int(v.size)
            if self.held > 2 * self.size:
                rest = np.concatenate([rest, self._trim()])
        return rest

    def _trim(self) -> np.ndarray:
        buf = np.concatenate(self.parts)
        k = buf.size - self.size if self.top else self.size
        part = np.partition(buf, k)
        keep, out = (part[k:], part[:k]) if self.top else (part[:k], part[k:])
        self.parts, self.held = [keep], int(keep.size)
        self.bound = float(keep.min() if self.top else keep.max())
        return out


class QuantileSketch:
    """Mergeable summary of a 1-D stream for percentiles, in memory bounded by the capacities.

    While at most ``exact_capacity`` values are in its middle, every value is kept:
    percentiles are then ``np.percentile`` of the values themselves (bit-identical
    to holding the whole stream). The ``tail`` largest and the ``tail`` smallest
    values are always kept exactly, so percentiles that fall among them (the 1st
    and 99th of up to ``100 * tail`` values) stay exact. The middle beyond that is
    a deterministic compactor (Manku, Rajagopalan and Lindsay 1998): level ``h``
    holds values of weight ``2**h``; a level over its capacity is sorted and every
    other value (alternating offsets) moves up one level with twice the weight, an
    odd value staying behind. One compaction of weight ``w`` moves the rank of any
    value by at most ``w``, so :attr:`rank_error`, the sum over all compactions,
    bounds the rank error of every query: for every ``y``,
    ``|#{sketch <= y} - #{stream <= y}| <= rank_error``. In the worst case
    ``rank_error / n <= 1 / exact_capacity + log2(n / capacity) / capacity``
    (about 2.6e-4 at 10^7 values with the defaults); memory is at most
    ``exact_capacity + 4 * tail + capacity * (1 + log2(n / capacity))`` values.

    Args:
        dtype: the dtype values are stored in (``float32`` halves the memory where
            the statistics were float32 before).
        exact_capacity: values of weight 1 held in the middle before the first compaction.
        capacity: values per compacted level.
        tail: largest and smallest values kept exactly (default ``capacity``).
    """

    def __init__(
        self,
        dtype: np.dtype | type = np.float64,
        *,
        exact_capacity: int = EXACT_CAPACITY,
        capacity: int = SKETCH_CAPACITY,
        tail: int | None = None,
    ) -> None:
        if exact_capacity < 2 or capacity < 2:
            raise ConfigError(
                f"sketch capacities must be >= 2, got {exact_capacity}, {capacity}",
                field="sketch_capacity",
            )
        self.dtype = np.dtype(dtype)
        self.exact_capacity = int(exact_capacity)
        self.capacity = int(capacity)
        size = self.capacity if tail is None else max(1, int(tail))
        self._tails = (_Tail(size, top=True), _Tail(size, top=False))
        self._levels: list[list[np.ndarray]] = [[]]
        self._sizes: list[int] = [0]
        self._offsets: list[int] = [0]
        self.n = 0
        """Number of values added (the total weight)."""
        self.rank_error = 0
        """Guaranteed bound on the rank error of any query (0 while exact)."""
        self.max = -np.inf
        """The largest value added (exact)."""

    @property
    def exact(self) -> bool:
        """True while every value is held (no compaction yet)."""
        return self.rank_error == 0

    @property
    def relative_rank_error(self) -> float:
        """:attr:`rank_error` / :attr:`n` (0 while exact)."""
        return self.rank_error / self.n if self.n else 0.0

    @property
    def stored(self) -> int:
        """Values held now."""
        return sum(self._sizes) + sum(t.held for t in self._tails)

    def add(self, values: np.ndarray) -> None:
        """Add the values of ``values`` (any shape; copied, in :attr:`dtype`)."""
        v = np.array(values, dtype=self.dtype).ravel()
        if v.size == 0:
            return
        self.n += int(v.size)
        self.max = max(self.max, float(v.max()))
        for tail in self._tails:  # every value ends in exactly one of top, bottom, middle
            v = tail.offer(v)
        if v.size == 0:
            return
        self._levels[0].append(v)
        self._sizes[0] += int(v.size)
        h = 0
        while h < len(self._levels) and self._sizes[h] > (
            self.exact_capacity if h == 0 else self.capacity
        ):
            self._compact(h)
            h += 1

    def _compact(self, h: int) -> None:
        buf = np.sort(np.concatenate(self._levels[h]))
        rest = buf[-1:] if buf.size % 2 else buf[:0]
        if buf.size % 2:
            buf = buf[:-1]
        up = buf[self._offsets[h] :: 2].copy()
        self._offsets[h] ^= 1
        self._levels[h] = [rest] if rest.size else []
        self._sizes[h] = int(rest.size)
        self.rank_error += 1 << h
        if h + 1 == len(self._levels):
            self._levels.append([])
            self._sizes.append(0)
            self._offsets.append(0)
        self._levels[h + 1].append(up)
        self._sizes[h + 1] += int(up.size)

    def weighted(self) -> tuple[np.ndarray, np.ndarray | None]:
        """``(values, weights)`` of what is held; ``weights`` is None while exact (all 1)."""
        groups = [(0, v) for t in self._tails for v in t.parts]
        groups += [(h, v) for h, lv in enumerate(self._levels) for v in lv]
        values = np.concatenate([v for _, v in groups]) if groups else np.zeros(0, dtype=self.dtype)
        if self.exact:
            return values, None
        weights = np.concatenate([np.full(v.size, 1 << h, dtype=np.int64) for h, v in groups])
        return values, weights


def combined(sketches: Sequence[QuantileSketch]) -> tuple[np.ndarray, np.ndarray | None, int]:
    """The union of several sketches (their merge): ``(values, weights or None, rank_error)``."""
    parts = [sk.weighted() for sk in sketches]
    values = np.concatenate([v for v, _ in parts])
    if all(w is None for _, w in parts):
        return values, None, 0
    weights = np.concatenate(
        [np.ones(v.size, dtype=np.int64) if w is None else w for v, w in parts]
    )
    return values, weights, sum(sk.rank_error for sk in sketches)


def weighted_percentile(
    values: np.ndarray, weights: np.ndarray | None, q: float | Sequence[float]
) -> np.ndarray | float:
    """``np.percentile(values, q)`` (linear interpolation) of values repeated ``weights`` times.

    ``weights`` None is ``np.percentile`` itself (bit-identical). Otherwise the
    order statistics at ranks ``floor(p)`` and ``floor(p) + 1``, ``p = q/100 (n - 1)``,
    ``n = sum(weights)``, are found on the cumulative weights and interpolated.
    """
    if weights is None:
        return np.percentile(values, q)
    order = np.argsort(values, kind="stable")
    v = np.asarray(values, dtype=np.float64)[order]
    cw = np.cumsum(weights[order])
    n = int(cw[-1])
    pos = np.asarray(q, dtype=np.float64) / 100.0 * (n - 1)
    lo = np.floor(pos)
    frac = pos - lo
    i_lo = np.searchsorted(cw, lo, side="right")
    i_hi = np.searchsorted(cw, np.minimum(lo + 1, n - 1), side="right")
    out = v[i_lo] + (v[i_hi] - v[i_lo]) * frac
    return float(out) if np.ndim(out) == 0 else out


def _robust_std(x: np.ndarray, weights: np.ndarray | None = None) -> float:
    """``1.4826 * MAD`` of ``x`` (each value counted ``weights`` times)."""
    if x.size == 0:
        return 0.0
    if weights is None:
        med = np.median(x)
        return float(_MAD_TO_STD * np.median(np.abs(x - med)))
    med = weighted_percentile(x, weights, 50.0)
    return float(_MAD_TO_STD * weighted_percentile(np.abs(x - med), weights, 50.0))


def _skip_short(ep: Episode, num_ch: int, skipped: list[int] | None) -> bool:
    """Validate ``ep``; True (and record it in ``skipped`` when given) when it is too short."""
    check_episode(ep, num_ch, min_frames=1)
    if ep.num_frames >= MIN_EPISODE_FRAMES:
        return False
    if skipped is not None:
        skipped.append(int(ep.episode_index))
    return True


def _inactive_reason(
    span_u: float, span_s: float, identical: bool, max_abs_corr: float, eps: float
) -> str | None:
    if span_u <= eps:
        return f"constant command (command range {span_u:.3g} <= range_epsilon {eps:.3g})"
    if span_s <= eps:
        return f"constant state (state range {span_s:.3g} <= range_epsilon {eps:.3g})"
    if identical:
        return "command identical to state on every frame (is the command a copy of the state?)"
    if max_abs_corr == 0:
        return "command and state changes never correlate"
    return None


def calibrate(
    episodes: EpisodeSource,
    channel_names: Sequence[str],
    is_gripper: Sequence[bool],
    fps: float,
    cfg: CsdwConfig,
    *,
    progress: Callable[[int], None] | None = None,
    exact_capacity: int = EXACT_CAPACITY,
    sketch_capacity: int = SKETCH_CAPACITY,
) -> Calibration:
    """Calibrate every paired channel from the training episodes (DESIGN 3.1, 3.3).

    Three streaming passes (each statistic needs the previous pass's result); memory
    does not grow with the number of episodes: every percentile comes from a
    :class:`QuantileSketch`, exact (bit-identical to holding all values) up to
    ``exact_capacity`` values per statistic, with a guaranteed rank error beyond
    (the largest relative bound used is ``Calibration.quantile_rank_error``).

    Args:
        episodes: the training episodes, re-iterable (three passes are made).
        channel_names: ``(J,)`` names of the paired channels, in column order.
        is_gripper: ``(J,)`` gripper flags.
        fps: frames per second.
        cfg: the config.
        progress: called with the number of episodes just processed (3 passes, so a
            progress bar should expect ``3 * num_episodes``).
        exact_capacity: values per statistic kept exactly (see :class:`QuantileSketch`).
        sketch_capacity: values per compacted sketch level.

    Returns:
        The :class:`Calibration`. Episodes shorter than :data:`MIN_EPISODE_FRAMES`
        are skipped with a :class:`ShortEpisodeWarning` and listed in
        ``skipped_episodes``. Raises ``DatasetError`` (naming episode and field) for
        NaN/inf, zero paired channels, no episode long enough, or no episodes at
        all; :class:`NoActiveChannelError` when no paired channel is active (every
        weight would be 1), listing each channel's reason; ``ConfigError`` for
        inconsistent arguments.
    """
    names = list(channel_names)
    grip = [bool(g) for g in is_gripper]
    num_ch = len(names)
    if num_ch == 0:
        raise DatasetError("zero paired channels to calibrate", field=ACTION)
    if len(grip) != num_ch:
        raise ConfigError(
            f"is_gripper has {len(grip)} entries for {num_ch} channels", field="is_gripper"
        )
    if not np.isfinite(fps) or fps <= 0:
        raise ConfigError(f"fps must be > 0, got {fps}", field="fps")
    k_max = cfg.k_max_frames(fps)
    tick = progress or (lambda n: None)

    def sketch(dtype: type = np.float64) -> QuantileSketch:
        return QuantileSketch(dtype, exact_capacity=exact_capacity, capacity=sketch_capacity)

    rank_errors: list[float] = []

    # ---- pass 1 -----------------------------------------------------------------------
    pos_corr = _LagCorr(np.arange(1, k_max + 1), num_ch)
    chg_corr = _LagCorr(np.arange(0, k_max + 1), num_ch)
    sk_u = [sketch() for _ in range(num_ch)]
    sk_s = [sketch() for _ in range(num_ch)]
    identical = np.ones(num_ch, dtype=bool)
    zero_u = np.zeros(num_ch)
    zero_s = np.zeros(num_ch)
    steps = 0
    min_step_u = np.full(num_ch, np.inf)
    min_step_s = np.full(num_ch, np.inf)
    ep_ids: list[int] = []
    skipped: list[int] = []
    fingerprint = EpisodeFingerprint()
    frames = 0
    longest = 0
    for ep in iterate(episodes):
        tick(1)
        if _skip_short(ep, num_ch, skipped):
            continue
        ep_ids.append(int(ep.episode_index))
        fingerprint.add(ep)
        frames += ep.num_frames
        longest = max(longest, ep.num_frames)
        uu, ss = ep.command, ep.state
        for j in range(num_ch):
            sk_u[j].add(uu[:, j])
            sk_s[j].add(ss[:, j])
        identical &= (uu == ss).all(axis=0)
        pos_corr.add(uu, ss)
        du, ds = np.diff(uu, axis=0), np.diff(ss, axis=0)
        chg_corr.add(du, ds)
        zero_u += (du == 0).sum(axis=0)
        zero_s += (ds == 0).sum(axis=0)
        steps += du.shape[0]
        for steps_arr, acc in ((np.abs(du), min_step_u), (np.abs(ds), min_step_s)):
            tiny = 1e-12 * (np.abs(steps_arr).max(axis=0) + 1e-300)
            masked = np.where(steps_arr > tiny, steps_arr, np.inf)
            np.minimum(acc, masked.min(axis=0), out=acc)
    if skipped:
        warnings.warn(
            f"calibration skipped {len(skipped)} episode(s) shorter than {MIN_EPISODE_FRAMES} "
            f"frames: {skipped[:10]}{' ...' if len(skipped) > 10 else ''}",
            ShortEpisodeWarning,
            stacklevel=2,
        )
    if not ep_ids:
        if skipped:
            raise DatasetError(
                f"every training episode ({len(skipped)}) is shorter than "
                f"{MIN_EPISODE_FRAMES} frames: nothing to calibrate from",
                episode=skipped[0],
                field="episodes",
            )
        raise DatasetError("no training episodes to calibrate from", field="episodes")
    pct = [cfg.range_lo_percentile, cfg.range_hi_percentile]
    lo_u, hi_u, lo_s, hi_s = (np.zeros(num_ch) for _ in range(4))
    for j in range(num_ch):
        for sk, lo, hi in ((sk_u[j], lo_u, hi_u), (sk_s[j], lo_s, hi_s)):
            vals, w = sk.weighted()
            lo[j], hi[j] = weighted_percentile(vals, w, pct)
            rank_errors.append(sk.relative_rank_error)

    cc = chg_corr.corr()  # (K+1, J) lags 0..K
    peak = np.argmax(np.abs(cc), axis=0)
    peak_val = cc[peak, np.arange(num_ch)]
    polarity = np.where(peak_val < 0, -1, 1)
    if cfg.response_time == "position_xcorr":
        lag_corr = pos_corr.corr() * polarity  # (K, J), lags 1..K
    else:
        lag_corr = cc[1:] * polarity
    best = np.argmax(lag_corr, axis=0)  # first maximum: the shortest lag on ties
    k_corr = lag_corr[best, np.arange(num_ch)]
    k_j = best + 1
    if cfg.response_lag == "ceil":
        k_j = np.array(
            [
                _caught_up_lag(lag_corr[:, j], int(best[j]), cfg.response_lag_tolerance)
                for j in range(num_ch)
            ]
        )

    # a lag no calibrating episode covers was never measured (its correlation is 0)
    k_j = np.minimum(k_j, longest - 1)
    if cfg.k_bar is not None and cfg.k_bar > longest:
        raise ConfigError(
            f"k_bar {cfg.k_bar} exceeds the longest training episode ({longest} frames)",
            field="k_bar",
        )

    quantised_u = zero_u / max(steps, 1) >= cfg.quantised_repeat_fraction
    quantised_s = zero_s / max(steps, 1) >= cfg.quantised_repeat_fraction

    channels: list[dict] = []
    for j in range(num_ch):
        reason = _inactive_reason(
            hi_u[j] - lo_u[j],
            hi_s[j] - lo_s[j],
            bool(identical[j]),
            float(np.abs(cc[:, j]).max()),
            cfg.range_epsilon,
        )
        lo_c, hi_c, lo_st, hi_st = lo_u[j], hi_u[j], lo_s[j], hi_s[j]
        shared = False
        if reason is None and not grip[j] and polarity[j] > 0:
            inter = min(hi_u[j], hi_s[j]) - max(lo_u[j], lo_s[j])
            union = max(hi_u[j], hi_s[j]) - min(lo_u[j], lo_s[j])
            iou = max(inter, 0.0) / union if union > 0 else 0.0
            shared = cfg.range_mode == "shared" or (
                cfg.range_mode == "auto" and iou >= cfg.range_overlap_min
            )
        if shared:
            vals, w, err = combined([sk_u[j], sk_s[j]])
            lo_c, hi_c = weighted_percentile(vals, w, pct)
            lo_st, hi_st = lo_c, hi_c
            rank_errors.append(err / (sk_u[j].n + sk_s[j].n))
        channels.append(
            dict(
                name=names[j],
                gripper=grip[j],
                active=reason is None,
                inactive_reason=reason,
                shared_range=bool(shared),
                lo_command=float(lo_c),
                hi_command=float(hi_c),
                lo_state=float(lo_st),
                hi_state=float(hi_st),
                polarity=int(polarity[j]),
                response_frames=int(k_j[j]),
                response_s=float(k_j[j] / fps),
                response_corr=float(k_corr[j]),
            )
        )
    del sk_u, sk_s
    reasons = {c["name"]: c["inactive_reason"] for c in channels if not c["active"]}
    if len(reasons) == num_ch:
        raise NoActiveChannelError(reasons)
    q_u_raw = np.where(quantised_u & np.isfinite(min_step_u), min_step_u, 0.0)
    q_s_raw = np.where(quantised_s & np.isfinite(min_step_s), min_step_s, 0.0)

    # provisional calibration (noise terms 0) to get calibrated streams
    provisional = Calibration(
        channels=[
            ChannelCalibration(
                **c,
                noise_floor=0.0,
                noise_jitter=0.0,
                noise_quantum=0.0,
                noise_residual=0.0,
                response_rate=1.0,
                gap_scale=1.0,
            )
            for c in channels
        ],
        fps=fps,
        k_bar=1,
        cue_scales={"r": 1.0, "E": 1.0, "dE": 1.0},
        config_hash=cfg.config_hash(),
        episodes=ep_ids,
        inactive=list(reasons),
        inactive_reasons=reasons,
    )
    arr = provisional.arrays()
    q_u = q_u_raw / arr.span_u
    q_s = q_s_raw / arr.span_s
    static_thr = np.maximum(cfg.static_threshold, 1.1 * q_u)

    # ---- pass 2 -----------------------------------------------------------------------
    # float32, as the statistics were held before they were sketched
    sk_jit = [sketch(np.float32) for _ in range(num_ch)]
    sk_res = [sketch(np.float32) for _ in range(num_ch)]
    sk_speed = [sketch(np.float32) for _ in range(num_ch)]
    sk_gap = [sketch(np.float32) for _ in range(num_ch)]
    for ep in iterate(episodes):
        tick(1)
        if _skip_short(ep, num_ch, None):
            continue
        u, s = calibrated_streams(ep.command, ep.state, arr)
        du, ds = np.diff(u, axis=0), np.diff(s, axis=0)
        static = np.abs(du) <= static_thr
        t = u.shape[0]
        for j in range(num_ch):
            sk_jit[j].add(ds[static[:, j], j])
            k = int(arr.k[j])
            if t > k:
                sk_res[j].add(np.abs(u[: t - k, j] - s[k:, j]))
        speed = np.abs(ds)
        gaps = np.abs(u - s)
        for j in range(num_ch):
            sk_speed[j].add(speed[:, j])
            sk_gap[j].add(gaps[:, j])
    for j, c in enumerate(channels):
        vals, w = sk_jit[j].weighted()
        jitter = cfg.jitter_multiplier * _robust_std(vals.astype(np.float64), w)
        quantum = cfg.quantum_multiplier * max(q_u[j], q_s[j])
        vals, w = sk_res[j].weighted()
        if vals.size == 0:
            residual = 0.0
        elif w is None:
            residual = float(np.median(vals))
        else:
            residual = float(weighted_percentile(vals, w, 50.0))
        if cfg.noise_floor == "combined":
            nu = max(jitter, quantum, residual)
        else:
            nu = jitter
        vals, w = sk_speed[j].weighted()
        sp = vals.astype(np.float64)
        # Changes below numerical precision are not motion: a state held exactly
        # still (or its float complement 1 - S) must not count as moving.
        moving = sp > max(jitter, cfg.range_epsilon)
        if moving.any():
            v = float(
                weighted_percentile(sp[moving], _sel(w, moving), cfg.response_rate_percentile)
            )
        else:
            v = float(sk_speed[j].max) if sk_speed[j].n else 0.0
        vals, w = sk_gap[j].weighted()
        gx = vals.astype(np.float64) - nu
        above = gx > 0
        gap_scale = (
            float(weighted_percentile(gx[above], _sel(w, above), cfg.gap_scale_percentile))
            if above.any()
            else 0.0
        )
        for group in (sk_jit, sk_res, sk_speed, sk_gap):
            rank_errors.append(group[j].relative_rank_error)
        c.update(
            noise_floor=float(nu) if c["active"] else 0.0,
            noise_jitter=float(jitter),
            noise_quantum=float(quantum),
            noise_residual=residual,
            response_rate=v if v > 0 else 1e-12,
            gap_scale=gap_scale if gap_scale > 0 else 1.0,
        )
    del sk_jit, sk_res, sk_speed, sk_gap

    active_k = [c["response_frames"] for c in channels if c["active"]]
    k_bar = cfg.k_bar or (max(1, round(float(np.median(active_k)))) if active_k else 1)
    chan_models = [ChannelCalibration(**c) for c in channels]
    partial = Calibration(
        channels=chan_models,
        fps=fps,
        k_bar=int(k_bar),
        cue_scales={"r": 1.0, "E": 1.0, "dE": 1.0},
        config_hash=cfg.config_hash(),
        episodes=ep_ids,
        inactive=list(reasons),
        inactive_reasons=reasons,
        num_frames=frames,
        skipped_episodes=skipped,
        k_max_frames=k_max,
        longest_episode_frames=longest,
        episodes_fingerprint=fingerprint.hexdigest(),
    )

    # ---- pass 3: cue scales -----------------------------------------------------------
    prof = {key: sketch() for key in ("r", "E", "dE")}
    for ep in iterate(episodes):
        tick(1)
        if _skip_short(ep, num_ch, None):
            continue
        # the numpy engine (same bits as numba): loading numba would add ~145 MB to the
        # peak RSS of every large calibration for ~10 % of its CPU time (issue 16)
        raw = raw_profiles(ep, partial, cfg, engine="numpy")
        for key, sk in prof.items():
            sk.add(raw[key])
    scales = {}
    for key, sk in prof.items():
        vals, w = sk.weighted()
        scales[key] = cue_scale(vals, cfg, weights=w)
        rank_errors.append(sk.relative_rank_error)
    data = partial.model_dump()
    data.update(cue_scales=scales, quantile_rank_error=float(max(rank_errors, default=0.0)))
    return Calibration.model_validate(data)


def _sel(weights: np.ndarray | None, mask: np.ndarray) -> np.ndarray | None:
    return None if weights is None else weights[mask]


def cue_scale(values: np.ndarray, cfg: CsdwConfig, *, weights: np.ndarray | None = None) -> float:
    """Dataset-level scale of one profile (DESIGN 3.3).

    ``cue_percentile`` (99th) of ``values`` over all training frames, zeros
    included (``cue_scale_values='all'``) or of the positive values only
    (literal). When that is 0, the ``cue_fallback_percentile`` (95th) of the
    positive values; 1.0 when no value is positive (every profile is then 0).
    ``weights`` (a :class:`QuantileSketch`'s) counts each value that many times.
    """
    values = np.asarray(values, dtype=np.float64)
    is_pos = values > 0
    pos = values[is_pos]
    if pos.size == 0:
        return 1.0
    base, w_base = (
        (values, weights) if cfg.cue_scale_values == "all" else (pos, _sel(weights, is_pos))
    )
    scale = float(weighted_percentile(base, w_base, cfg.cue_percentile))
    if scale <= 0:
        scale = float(weighted_percentile(pos, _sel(weights, is_pos), cfg.cue_fallback_percentile))
    return scale if scale > 0 else 1.0
