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

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import maximum_filter1d, uniform_filter1d

from csdw_core.calibration_model import ChannelArrays, calibrated_streams, check_episode
from csdw_core.config import CsdwConfig
from csdw_core.episodes import Episode
from csdw_core.errors import DatasetError

if TYPE_CHECKING:
    from csdw_core.calibration_model import Calibration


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
    """:func:`channel_scores` on calibrated ``u, s`` (each ``(T, J)``).

    Vectorised over the scored ``(t, j)`` entries only: channels are grouped by
    response time ``k_j`` (so every entry of a group shares its windows ``R`` and
    ``L``), the scored entries of a group are gathered in frame order, and for
    each offset ``o`` the entries whose window still fits before the episode end
    are a prefix of that order. Unscored entries stay 0 in every returned array.
    """
    e, scored, out = _channel_values(u, s, arrays, cfg, _CHANNEL_FIELDS)
    return ChannelScores(e=e, scored=scored, **out)


def _clip01_(x: np.ndarray) -> np.ndarray:
    """In-place ``clip(x, 0, 1)`` without ``np.clip``'s Python wrappers (same values)."""
    np.maximum(x, 0.0, out=x)
    return np.minimum(x, 1.0, out=x)


def _channel_values(
    u: np.ndarray,
    s: np.ndarray,
    arrays: ChannelArrays,
    cfg: CsdwConfig,
    fields: tuple[str, ...],
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """``(e, scored, {field: (T, J)})`` for the channel ``fields`` asked (scoring needs X, E, r)."""
    t_len, num_ch = u.shape
    e = u - s
    abs_e = np.abs(e)
    avail = (t_len - 1 - np.arange(t_len))[:, None]  # (T, 1) offsets left before the end
    scored = arrays.active & (abs_e > arrays.nu)
    scored &= avail >= (arrays.k if cfg.episode_end == "unscored" else 1)
    out = {name: np.zeros((t_len, num_ch)) for name in fields}
    u_flat, s_flat, e_flat = u.ravel(), s.ravel(), e.ravel()
    cut = cfg.episode_end == "cut"
    for kk in np.unique(arrays.k[arrays.active]):
        kk = int(kk)
        cols = np.flatnonzero(arrays.active & (arrays.k == kk))
        t_sc, c_sc = np.nonzero(scored[:, cols])  # row-major: sorted by frame
        if t_sc.size == 0:
            continue
        j_sc = cols[c_sc]
        f = t_sc * num_ch + j_sc
        n_sc = f.size
        e0 = e_flat[f]
        ie = 1.0 / e0
        a_e = np.abs(e0)
        nu = arrays.nu[j_sc]
        # c(o) = u_{t+o}/e + (1 - u_t/e), rho(o) = s_{t+o}/e - s_t/e; unclipped, their
        # difference is e_{t+o}/e (paper eq. 3), the ratio averaged into h
        c_off = 1.0 - u_flat[f] * ie
        s_off = s_flat[f] * ie
        # prefix[o] = number of entries with t + o <= T - 1
        o_max = cfg.m * kk
        prefix = np.searchsorted(t_sc, t_len - 1 - np.arange(o_max + 2), side="right")
        sum_cR = np.zeros(n_sc)
        rho_k = np.zeros(n_sc)
        max_crho = np.zeros(n_sc)
        sum_crho = np.zeros(n_sc)
        sum_cL = np.zeros(n_sc)
        max_rho = np.zeros(n_sc)
        sum_rho = np.zeros(n_sc)
        sum_h = np.zeros(n_sc)
        rho = np.empty(n_sc)
        c = np.empty(n_sc)
        tmp = np.empty(n_sc)
        fo_buf = np.empty(n_sc, dtype=f.dtype)
        for o in range(1, o_max + 1):
            p = int(prefix[o])
            if p == 0:
                break
            fo = np.add(f[:p], o * num_ch, out=fo_buf[:p])
            ie_p = ie[:p]
            rh, cc, tp = rho[:p], c[:p], tmp[:p]
            np.take(s_flat, fo, out=rh)
            np.multiply(rh, ie_p, out=rh)
            np.subtract(rh, s_off[:p], out=rh)
            np.take(u_flat, fo, out=cc)
            np.multiply(cc, ie_p, out=cc)
            np.add(cc, c_off[:p], out=cc)
            in_l = o >= kk
            if in_l:
                np.subtract(cc, rh, out=tp)  # e_{t+o} / e_t
                sum_h[:p] += _clip01_(tp)
            _clip01_(rh)  # rho(o)
            _clip01_(cc)  # c(o)
            if o <= kk:
                sum_cR[:p] += cc
                if o == kk:
                    rho_k[:p] = rh
                elif cut:  # entries with exactly o offsets left end their interval at o
                    q = int(prefix[o + 1])
                    rho_k[q:p] = rh[q:p]
            if not in_l:
                continue
            np.multiply(cc, rh, out=tp)  # c * rho
            np.maximum(max_crho[:p], tp, out=max_crho[:p])
            sum_crho[:p] += tp
            sum_cL[:p] += cc
            np.maximum(max_rho[:p], rh, out=max_rho[:p])
            sum_rho[:p] += rh
        avail_sc = t_len - 1 - t_sc
        k_eff = np.minimum(kk, avail_sc)
        cnt_l = np.clip(np.minimum(o_max, avail_sc) - kk + 1, 0, None)
        c_R = sum_cR / k_eff
        g = _clip01((a_e - nu) / arrays.gap_scale[j_sc])
        if cfg.unresolved == "noise_aware":
            U = _clip01(1.0 - rho_k - nu / a_e)
        else:
            U = 1.0 - rho_k
        x = rho_k * a_e / (k_eff * arrays.v[j_sc])
        D = _clip01(1.0 - x) if cfg.rate_discount == "linear" else 1.0 / (1.0 + x * x)
        X = g * c_R * U * D
        has_l = cnt_l > 0
        safe_l = np.maximum(cnt_l, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            mean_crho = np.where(sum_cL > 0, sum_crho / sum_cL, 0.0)
        p_st = np.where(has_l, np.sqrt(max_crho * mean_crho), 0.0)
        h = np.where(has_l, sum_h / safe_l, 0.0)
        E = X * (1.0 - (1.0 - p_st) * (1.0 - h))
        r = np.where(has_l, X * np.sqrt(max_rho * (sum_rho / safe_l)), 0.0)
        vals = {"X": X, "E": E, "r": r, "g": g, "c_R": c_R, "U": U, "D": D}
        vals.update(rho_k=rho_k, p_st=p_st, h=h)
        for name in fields:
            out[name].ravel()[f] = vals[name]
    return e, scored, out


_CHANNEL_FIELDS = ("X", "E", "r", "g", "c_R", "U", "D", "rho_k", "p_st", "h")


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


def _pooled(
    u: np.ndarray, s: np.ndarray, arrays: ChannelArrays, cfg: CsdwConfig
) -> dict[str, np.ndarray]:
    """Pooled ``(T,)`` ``X, E, r`` from calibrated ``u, s`` (only those channel fields are kept)."""
    _, _, out = _channel_values(u, s, arrays, cfg, ("X", "E", "r"))
    active = arrays.active & _in_group(arrays.gripper, cfg.channel_group)
    return {key: pool(out[key], active, cfg.pool) for key in ("X", "E", "r")}


def _in_group(gripper: np.ndarray, group: str) -> np.ndarray:
    """``(J,)`` bool: the channels ``cfg.channel_group`` pools (all, arm joints, grippers)."""
    if group == "arms":
        return ~gripper
    if group == "grippers":
        return gripper.copy()
    return np.ones_like(gripper, dtype=bool)


def raw_profiles(ep: Episode, calib: Calibration, cfg: CsdwConfig) -> dict[str, np.ndarray]:
    """Frame values before cue scaling (``(T,)`` each): ``r``, ``E``, ``dE`` (and ``X``).

    Calibration takes the cue scales (DESIGN 3.3) from these over all training frames.
    """
    arrays = calib.arrays()
    check_episode(ep, len(calib.channels))
    u, s = calibrated_streams(ep.command, ep.state, arrays)
    pooled = _pooled(u, s, arrays, cfg)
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
    pooled = _pooled(u, s, arrays, cfg)
    fs = frame_scores_from_pooled(pooled["X"], pooled["E"], pooled["r"], calib, cfg)
    bad = ~np.isfinite(fs.weight)
    if bad.any():  # a validated calibration cannot cause this; never write a NaN weight
        raise DatasetError(
            f"non-finite weight at frame {int(np.flatnonzero(bad)[0])}: the calibration does "
            "not fit this episode (recalibrate)",
            episode=ep.episode_index,
            field="weight",
        )
    return fs


def short_episode_reason(num_frames: int, calib: Calibration, cfg: CsdwConfig) -> str | None:
    """Why an episode of ``num_frames`` frames gets no scored frame, or None when it can.

    With ``episode_end='unscored'`` a frame is scored only when its response
    interval (``k_j`` frames) fits before the end, so an episode of at most
    ``min_j k_j`` frames (active channels) scores nothing and every weight is 1;
    a one-frame episode cannot be scored at all. Dataset-level scoring skips such
    episodes with a count and a :class:`~csdw_core.episodes.ShortEpisodeWarning`.
    """
    if num_frames < 2:
        return f"{num_frames} frame(s): nothing to score"
    k = [c.response_frames for c in calib.channels if c.active]
    if cfg.episode_end == "unscored" and k and num_frames <= min(k):
        return (
            f"{num_frames} frames, not longer than the shortest response time ({min(k)} "
            "frames): no frame can be scored"
        )
    return None
