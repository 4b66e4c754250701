"""The calibration as it was before it streamed (commit 11d6b05): the reference the tests compare to.

It holds every value of every statistic and takes exact percentiles; only the test
of the streaming calibration imports it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from csdw_core.calibration_model import (
    Calibration,
    ChannelCalibration,
    calibrated_streams,
    check_episode,
)
from csdw_core.config import CsdwConfig
from csdw_core.constants import ACTION
from csdw_core.episodes import EpisodeSource, iterate
from csdw_core.errors import ConfigError, DatasetError
from csdw_core.scoring import raw_profiles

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


def _robust_std(x: np.ndarray) -> float:
    if x.size == 0:
        return 0.0
    med = np.median(x)
    return float(_MAD_TO_STD * np.median(np.abs(x - med)))


def _concat(chunks: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(chunks) if chunks else np.zeros(0)


def calibrate(
    episodes: EpisodeSource,
    channel_names: Sequence[str],
    is_gripper: Sequence[bool],
    fps: float,
    cfg: CsdwConfig,
    *,
    progress: Callable[[int], None] | None = None,
) -> Calibration:
    """Calibrate every paired channel from the training episodes (DESIGN 3.1, 3.3).

    Args:
        episodes: the training episodes, re-iterable (three passes are made).
        channel_names: ``(J,)`` names of the paired channels, in column order.
        is_gripper: ``(J,)`` gripper flags.
        fps: frames per second.
        cfg: the config.
        progress: called with the number of episodes just processed (3 passes, so a
            progress bar should expect ``3 * num_episodes``).

    Returns:
        The :class:`Calibration`. Raises ``DatasetError`` (naming episode and field)
        for NaN/inf, episodes shorter than two frames, zero paired channels, or no
        episodes at all; ``ConfigError`` for inconsistent arguments.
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

    # ---- pass 1 -----------------------------------------------------------------------
    pos_corr = _LagCorr(np.arange(1, k_max + 1), num_ch)
    chg_corr = _LagCorr(np.arange(0, k_max + 1), num_ch)
    vals_u: list[np.ndarray] = []
    vals_s: list[np.ndarray] = []
    zero_u = np.zeros(num_ch)
    zero_s = np.zeros(num_ch)
    steps = 0
    min_step_u = np.full(num_ch, np.inf)
    min_step_s = np.full(num_ch, np.inf)
    ep_ids: list[int] = []
    frames = 0
    for ep in iterate(episodes):
        check_episode(ep, num_ch)
        ep_ids.append(int(ep.episode_index))
        frames += ep.num_frames
        uu, ss = ep.command, ep.state
        vals_u.append(uu)
        vals_s.append(ss)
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
        tick(1)
    if not ep_ids:
        raise DatasetError("no training episodes to calibrate from", field="episodes")
    all_u = np.concatenate(vals_u)
    all_s = np.concatenate(vals_s)
    del vals_u, vals_s
    pct = [cfg.range_lo_percentile, cfg.range_hi_percentile]
    lo_u, hi_u = np.percentile(all_u, pct, axis=0)
    lo_s, hi_s = np.percentile(all_s, pct, axis=0)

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

    quantised_u = zero_u / max(steps, 1) >= cfg.quantised_repeat_fraction
    quantised_s = zero_s / max(steps, 1) >= cfg.quantised_repeat_fraction

    channels: list[dict] = []
    for j in range(num_ch):
        span_u, span_s = hi_u[j] - lo_u[j], hi_s[j] - lo_s[j]
        reason = None
        if span_u <= cfg.range_epsilon:
            reason = f"command range {span_u:.3g} <= range_epsilon"
        elif span_s <= cfg.range_epsilon:
            reason = f"state range {span_s:.3g} <= range_epsilon"
        elif np.abs(cc[:, j]).max() == 0:
            reason = "command and state changes never correlate"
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
            both = np.concatenate([all_u[:, j], all_s[:, j]])
            lo_c, hi_c = np.percentile(both, pct)
            lo_st, hi_st = lo_c, hi_c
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
    q_u_raw = np.where(quantised_u & np.isfinite(min_step_u), min_step_u, 0.0)
    q_s_raw = np.where(quantised_s & np.isfinite(min_step_s), min_step_s, 0.0)
    del all_u, all_s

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
        inactive=[],
    )
    arr = provisional.arrays()
    q_u = q_u_raw / arr.span_u
    q_s = q_s_raw / arr.span_s
    static_thr = np.maximum(cfg.static_threshold, 1.1 * q_u)

    # ---- pass 2 -----------------------------------------------------------------------
    jit: list[list[np.ndarray]] = [[] for _ in range(num_ch)]
    resid: list[np.ndarray] = []
    speed: list[np.ndarray] = []
    gaps: list[np.ndarray] = []
    for ep in iterate(episodes):
        check_episode(ep, num_ch)
        u, s = calibrated_streams(ep.command, ep.state, arr)
        du, ds = np.diff(u, axis=0), np.diff(s, axis=0)
        static = np.abs(du) <= static_thr
        for j in range(num_ch):
            jit[j].append(ds[static[:, j], j].astype(np.float32))
        t = u.shape[0]
        r_ep = np.full((t, num_ch), np.nan, dtype=np.float32)
        for j in range(num_ch):
            k = int(arr.k[j])
            if t > k:
                r_ep[: t - k, j] = np.abs(u[: t - k, j] - s[k:, j])
        resid.append(r_ep)
        speed.append(np.abs(ds).astype(np.float32))
        gaps.append(np.abs(u - s).astype(np.float32))
        tick(1)
    resid_all = np.concatenate(resid)
    speed_all = np.concatenate(speed)
    gaps_all = np.concatenate(gaps)
    del resid, speed, gaps
    for j, c in enumerate(channels):
        jitter = cfg.jitter_multiplier * _robust_std(_concat(jit[j]).astype(np.float64))
        quantum = cfg.quantum_multiplier * max(q_u[j], q_s[j])
        rj = resid_all[:, j]
        rj = rj[np.isfinite(rj)]
        residual = float(np.median(rj)) if rj.size else 0.0
        if cfg.noise_floor == "combined":
            nu = max(jitter, quantum, residual)
        else:
            nu = jitter
        sp = speed_all[:, j].astype(np.float64)
        # Changes below numerical precision are not motion: a state held exactly
        # still (or its float complement 1 - S) must not count as moving.
        moving = sp[sp > max(jitter, cfg.range_epsilon)]
        if moving.size:
            v = float(np.percentile(moving, cfg.response_rate_percentile))
        else:
            v = float(sp.max()) if sp.size else 0.0
        gx = gaps_all[:, j].astype(np.float64) - nu
        gx = gx[gx > 0]
        gap_scale = float(np.percentile(gx, cfg.gap_scale_percentile)) if gx.size else 0.0
        c.update(
            noise_floor=float(nu) if c["active"] else 0.0,
            noise_jitter=float(jitter),
            noise_quantum=float(quantum),
            noise_residual=residual,
            response_rate=v if v > 0 else 1e-12,
            gap_scale=gap_scale if gap_scale > 0 else 1.0,
        )
    del resid_all, speed_all, gaps_all, jit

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
        inactive=[c.name for c in chan_models if not c.active],
        num_frames=frames,
    )

    # ---- pass 3: cue scales -----------------------------------------------------------
    prof: dict[str, list[np.ndarray]] = {"r": [], "E": [], "dE": []}
    for ep in iterate(episodes):
        raw = raw_profiles(ep, partial, cfg)
        for key in prof:
            prof[key].append(raw[key])
        tick(1)
    scales = {key: cue_scale(np.concatenate(v), cfg) for key, v in prof.items()}
    return partial.model_copy(update={"cue_scales": scales})


def cue_scale(values: np.ndarray, cfg: CsdwConfig) -> float:
    """Dataset-level scale of one profile (DESIGN 3.3).

    ``cue_percentile`` (99th) of ``values`` over all training frames, zeros
    included (``cue_scale_values='all'``) or of the positive values only
    (literal). When that is 0, the ``cue_fallback_percentile`` (95th) of the
    positive values; 1.0 when no value is positive (every profile is then 0).
    """
    values = np.asarray(values, dtype=np.float64)
    pos = values[values > 0]
    if pos.size == 0:
        return 1.0
    base = values if cfg.cue_scale_values == "all" else pos
    scale = float(np.percentile(base, cfg.cue_percentile))
    if scale <= 0:
        scale = float(np.percentile(pos, cfg.cue_fallback_percentile))
    return scale if scale > 0 else 1.0
