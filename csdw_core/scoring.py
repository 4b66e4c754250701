"""CSDW scores: channel scores ``X, E, r`` and frame weights ``w_t`` (DESIGN 3.2-3.3, paper eqs. 4-5).

Notation (one episode, frames ``t = 0..T-1``, paired channels ``j``; every array
is computed for all frames and channels at once, per episode, so windows never
cross an episode boundary)::

    e_t        = u_t - s_t                        calibrated gap (paper eq. 1)
    du(k)      = u_{t+k} - u_t,  ds(k) = s_{t+k} - s_t                   (eq. 2)
    rho(k)     = clip(ds(k) / e_t, 0, 1)          progress along the gap
    c(k)       = clip(1 + du(k) / e_t, 0, 1)      request retained by the command
    R          = 1 .. k_j                         response interval
    L          = k_j .. m k_j                     later window (both cut at T-1)

          t        t+1 ...   t+k_j  ...  t+m k_j
          |<------- R ------->|
                              |<------ L ------->|

    X = g * mean_R c * U * D                      unfulfilled effort
    E = X * [1 - (1 - p_st)(1 - h)]               corrected effort (eq. 4)
    r = X * sqrt(max_L rho * mean_L rho)          response cue (delayed progress)
    w_t = 1 + gamma * clip(C_r/2 + C_l/4 + C_e/4, 0, 1)   frame weight (eq. 5)
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import maximum_filter1d, uniform_filter1d

from csdw_core.calibration import ChannelArrays, calibrated_streams, check_episode
from csdw_core.config import CsdwConfig
from csdw_core.episodes import Episode

if TYPE_CHECKING:
    from csdw_core.calibration import Calibration


@dataclass
class ChannelScores:
    """Per-channel scores of one episode; every array is ``(T, J)``.

    Attributes:
        X: unfulfilled effort ``X_{t,j}``.
        E: corrected effort ``E_{t,j}`` (paper eq. 4).
        r: response cue ``r_{t,j}`` (delayed progress evidence).
        e: calibrated gap ``e_{t,j} = u - s`` (paper eq. 1).
        scored: frames and channels with ``|e| > nu_j`` whose response interval fits.
        g: gap score.  c_R: ``mean_R c(k)``.  U: unresolved fraction.  D: rate discount.
        rho_k: ``rho(k_j)``.  p_st: later response evidence.  h: residual evidence.
    """

    X: np.ndarray
    E: np.ndarray
    r: np.ndarray
    e: np.ndarray
    scored: np.ndarray
    g: np.ndarray
    c_R: np.ndarray
    U: np.ndarray
    D: np.ndarray
    rho_k: np.ndarray
    p_st: np.ndarray
    h: np.ndarray


@dataclass
class FrameScores:
    """Frame values of one episode; every array is ``(T,)``.

    Attributes:
        X, E, r: channel scores pooled over active channels (``cfg.pool``).
        C_r: delayed progress profile (from ``r``).
        C_l: sustained effort profile (from ``E``).
        C_e: effort changes profile (from the change of the smoothed ``E``).
        score: ``clip(C_r/2 + C_l/4 + C_e/4, 0, 1)``.
        weight: ``w_t = 1 + gamma * score`` (paper eq. 5).
    """

    X: np.ndarray
    E: np.ndarray
    r: np.ndarray
    C_r: np.ndarray
    C_l: np.ndarray
    C_e: np.ndarray
    score: np.ndarray
    weight: np.ndarray


def _clip01(x: np.ndarray) -> np.ndarray:
    np.maximum(x, 0.0, out=x)
    np.minimum(x, 1.0, out=x)
    return x


def channel_scores_arrays(
    u: np.ndarray, s: np.ndarray, arrays: ChannelArrays, cfg: CsdwConfig
) -> ChannelScores:
    """:func:`channel_scores` on calibrated ``u, s`` (each ``(T, J)``)."""
    t_len, num_ch = u.shape
    k = arrays.k  # (J,)
    nu = arrays.nu
    e = u - s
    abs_e = np.abs(e)
    avail = (t_len - 1 - np.arange(t_len))[:, None]  # (T, 1) offsets left before the end
    scored = arrays.active & (abs_e > nu)
    if cfg.episode_end == "unscored":
        scored &= avail >= k
    else:
        scored &= avail >= 1
    with np.errstate(divide="ignore"):
        inv_e = np.where(scored, 1.0 / np.where(scored, e, 1.0), 0.0)
    k_eff = np.minimum(k, avail)  # (T, J)
    m_k = cfg.m * k
    o_max = int(min(m_k.max(initial=1), t_len - 1))

    sum_cR = np.zeros((t_len, num_ch))
    rho_k = np.zeros((t_len, num_ch))
    max_crho = np.zeros((t_len, num_ch))
    sum_crho = np.zeros((t_len, num_ch))
    sum_cL = np.zeros((t_len, num_ch))
    max_rho = np.zeros((t_len, num_ch))
    sum_rho = np.zeros((t_len, num_ch))
    sum_h = np.zeros((t_len, num_ch))
    rho = np.empty((t_len, num_ch))
    c = np.empty((t_len, num_ch))
    tmp = np.empty((t_len, num_ch))
    cut = cfg.episode_end == "cut"
    for o in range(1, o_max + 1):
        n = t_len - o
        ie = inv_e[:n]
        rh, cc, tp = rho[:n], c[:n], tmp[:n]
        np.subtract(s[o:], s[:n], out=rh)
        np.multiply(rh, ie, out=rh)
        _clip01(rh)  # rho(o)
        np.subtract(u[o:], u[:n], out=cc)
        np.multiply(cc, ie, out=cc)
        np.add(cc, 1.0, out=cc)
        _clip01(cc)  # c(o)
        in_r = o <= k
        if in_r.all():
            sum_cR[:n] += cc
        elif in_r.any():
            sum_cR[:n] += cc * in_r
        at_k = k == o
        if at_k.any():
            rho_k[:n, at_k] = rh[:, at_k]
        if cut:
            short = k > o  # frame t = T-1-o sees o as its last offset
            if short.any():
                rho_k[n - 1, short] = rh[n - 1, short]
        in_l = (o >= k) & (o <= m_k)
        if not in_l.any():
            continue
        np.multiply(cc, rh, out=tp)  # c * rho
        if not in_l.all():
            w = in_l.astype(np.float64)
            tp *= w
            cc = cc * w
            rh = rh * w
        np.maximum(max_crho[:n], tp, out=max_crho[:n])
        sum_crho[:n] += tp
        sum_cL[:n] += cc
        np.maximum(max_rho[:n], rh, out=max_rho[:n])
        sum_rho[:n] += rh
        np.multiply(e[o:], ie, out=tp)
        _clip01(tp)
        if not in_l.all():
            tp *= w
        sum_h[:n] += tp

    cnt_r = np.maximum(k_eff, 1)
    cnt_l = np.clip(np.minimum(m_k, avail) - k + 1, 0, None)  # (T, J)
    c_R = sum_cR / cnt_r
    with np.errstate(divide="ignore", invalid="ignore"):
        g = _clip01((abs_e - nu) / arrays.gap_scale)
        if cfg.unresolved == "noise_aware":
            U = _clip01(1.0 - rho_k - nu / np.where(abs_e > 0, abs_e, np.inf))
        else:
            U = 1.0 - rho_k
        x = rho_k * abs_e / (np.maximum(k_eff, 1) * arrays.v)
        D = _clip01(1.0 - x) if cfg.rate_discount == "linear" else 1.0 / (1.0 + x * x)
        X = np.where(scored, g * c_R * U * D, 0.0)
        has_l = cnt_l > 0
        safe_l = np.maximum(cnt_l, 1)
        mean_crho = np.where(sum_cL > 0, sum_crho / np.where(sum_cL > 0, sum_cL, 1.0), 0.0)
        p_st = np.where(has_l, np.sqrt(max_crho * mean_crho), 0.0)
        h = np.where(has_l, sum_h / safe_l, 0.0)
        E = X * (1.0 - (1.0 - p_st) * (1.0 - h))
        r = np.where(has_l, X * np.sqrt(max_rho * (sum_rho / safe_l)), 0.0)
    return ChannelScores(
        X=X, E=E, r=r, e=e, scored=scored, g=g, c_R=c_R, U=U, D=D, rho_k=rho_k, p_st=p_st, h=h
    )


def channel_scores(ep: Episode, calib: Calibration, cfg: CsdwConfig) -> ChannelScores:
    """Channel scores ``X, E, r`` (each ``(T, J)``) of one episode (DESIGN 3.2, paper eq. 4).

    A frame and channel is scored when the gap exceeds the noise floor,
    ``|e_{t,j}| > nu_j``, and (``episode_end='unscored'``) its response interval
    ``R = 1..k_j`` fits before the episode end; elsewhere ``X = E = r = 0``.
    Raises ``DatasetError`` for NaN/inf, fewer than two frames, or a channel count
    that does not match the calibration.
    """
    check_episode(ep, len(calib.channels))
    arrays = calib.arrays()
    u, s = calibrated_streams(ep.command, ep.state, arrays)
    return channel_scores_arrays(u, s, arrays, cfg)


def pool(values: np.ndarray, active: np.ndarray, how: str) -> np.ndarray:
    """Pool ``(T, J)`` channel values over the active channels into ``(T,)``."""
    v = values[:, active]
    if v.shape[1] == 0:
        return np.zeros(values.shape[0])
    if how == "max":
        return v.max(axis=1)
    if how == "mean":
        return v.mean(axis=1)
    return np.sqrt((v * v).mean(axis=1))


def effort_change(E_t: np.ndarray, k_bar: int) -> np.ndarray:
    """Raw effort-change value ``|Ebar_t - Ebar_{t-1}| * max(Ebar_t, Ebar_{t-1})`` (``(T,)``).

    ``Ebar`` is ``E_t`` smoothed by a centred moving average of width ``k_bar``
    (edges repeat the end values, within the episode). Frame 0 has no preceding
    frame and gets 0.
    """
    e_bar = uniform_filter1d(E_t, size=k_bar, mode="nearest") if k_bar > 1 else E_t.copy()
    out = np.zeros_like(e_bar)
    out[1:] = np.abs(np.diff(e_bar)) * np.maximum(e_bar[1:], e_bar[:-1])
    return out


def _pooled(cs: ChannelScores, arrays: ChannelArrays, cfg: CsdwConfig) -> dict[str, np.ndarray]:
    X_t = pool(cs.X, arrays.active, cfg.pool)
    E_t = pool(cs.E, arrays.active, cfg.pool)
    r_t = pool(cs.r, arrays.active, cfg.pool)
    return {"X": X_t, "E": E_t, "r": r_t}


def raw_profiles(ep: Episode, calib: Calibration, cfg: CsdwConfig) -> dict[str, np.ndarray]:
    """Frame values before cue scaling (``(T,)`` each): ``r``, ``E``, ``dE`` (and ``X``).

    Calibration takes the cue scales (DESIGN 3.3) from these over all training frames.
    """
    arrays = calib.arrays()
    check_episode(ep, len(calib.channels))
    u, s = calibrated_streams(ep.command, ep.state, arrays)
    pooled = _pooled(channel_scores_arrays(u, s, arrays, cfg), arrays, cfg)
    pooled["dE"] = effort_change(pooled["E"], calib.k_bar)
    return pooled


def spread(profile: np.ndarray, k_bar: int, how: str) -> np.ndarray:
    """Spread a ``(T,)`` profile to neighbouring frames over a centred window of ``k_bar``."""
    if how == "none" or k_bar <= 1:
        return profile
    if how == "max":
        return maximum_filter1d(profile, size=k_bar, mode="nearest")
    return uniform_filter1d(profile, size=k_bar, mode="nearest")


def frame_scores_from_pooled(
    X_t: np.ndarray,
    E_t: np.ndarray,
    r_t: np.ndarray,
    calib: Calibration,
    cfg: CsdwConfig,
) -> FrameScores:
    """Profiles, score and weight (paper eq. 5) from pooled ``(T,)`` frame values."""
    k_bar = cfg.k_bar or calib.k_bar
    sc = calib.cue_scales
    dE = effort_change(E_t, calib.k_bar)
    C_r = spread(_clip01(r_t / sc["r"]), k_bar, cfg.spread)
    C_l = spread(_clip01(E_t / sc["E"]), k_bar, cfg.spread)
    C_e = spread(_clip01(dE / sc["dE"]), k_bar, cfg.spread)
    a_r, a_l, a_e = cfg.profile_weights
    score = _clip01(a_r * C_r + a_l * C_l + a_e * C_e)
    weight = 1.0 + cfg.gamma * score
    return FrameScores(X=X_t, E=E_t, r=r_t, C_r=C_r, C_l=C_l, C_e=C_e, score=score, weight=weight)


def score_episode(ep: Episode, calib: Calibration, cfg: CsdwConfig) -> FrameScores:
    """Frame scores and weights ``w_t`` (each ``(T,)``) of one episode (DESIGN 3.3, paper eq. 5).

    ``C_r`` from the pooled response cue ``r_t`` (delayed progress), ``C_l`` from
    the pooled corrected effort ``E_t`` (sustained effort), ``C_e`` from the
    change of the smoothed ``E_t`` times its level (effort changes); each is
    divided by its dataset cue scale, clipped to [0, 1] and spread over ``k_bar``.
    ``w_t = 1 + gamma * clip(C_r/2 + C_l/4 + C_e/4, 0, 1)``, so
    ``1 <= w_t <= 1 + gamma``.
    """
    check_episode(ep, len(calib.channels))
    arrays = calib.arrays()
    u, s = calibrated_streams(ep.command, ep.state, arrays)
    pooled = _pooled(channel_scores_arrays(u, s, arrays, cfg), arrays, cfg)
    return frame_scores_from_pooled(pooled["X"], pooled["E"], pooled["r"], calib, cfg)


def hybrid_threshold(scores: Iterable[np.ndarray], percentile: float) -> float:
    """The Hybrid threshold: ``percentile`` (default 60) of all training-frame scores.

    Args:
        scores: per-episode ``(T,)`` score arrays.
        percentile: in [0, 100].
    """
    parts = [np.asarray(s, dtype=np.float64).ravel() for s in scores]
    allv = np.concatenate(parts) if parts else np.zeros(0)
    if allv.size == 0:
        return 0.0
    return float(np.percentile(allv, percentile))


def hybrid_mask(score: np.ndarray, threshold: float, *, positive_only: bool = True) -> np.ndarray:
    """``(T,)`` bool: frames that take command targets in the Hybrid setting.

    ``score >= threshold``; with ``positive_only`` (``CsdwConfig.hybrid_positive_only``,
    default) frames scoring exactly 0 keep State targets even when the threshold is 0,
    so a dataset where most frames score 0 does not turn Hybrid into Command.
    """
    score = np.asarray(score)
    mask = score >= threshold
    if positive_only:
        mask &= score > 0
    return mask
