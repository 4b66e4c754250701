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
    u: np.ndarray,
    s: np.ndarray,
    arrays: ChannelArrays,
    cfg: CsdwConfig,
    *,
    engine: str | None = None,
) -> ChannelScores:
    """:func:`channel_scores` on calibrated ``u, s`` (each ``(T, J)``).

    Only the scored ``(t, j)`` entries are computed (by the ``engine``, see
    :data:`SCORING_ENGINES`); unscored entries stay 0 in every returned array.
    """
    e, scored, out = _channel_values(u, s, arrays, cfg, _CHANNEL_FIELDS, engine)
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
    engine: str | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """``(e, scored, {field: (T, J)})`` for the channel ``fields`` asked (scoring needs X, E, r).

    ``engine`` is one of :data:`SCORING_ENGINES` (None: :data:`DEFAULT_ENGINE`); every
    engine gives the same bits.
    """
    t_len, num_ch = u.shape
    e = u - s
    avail = (t_len - 1 - np.arange(t_len))[:, None]  # (T, 1) offsets left before the end
    scored = arrays.active & (np.abs(e) > arrays.nu)
    scored &= avail >= (arrays.k if cfg.episode_end == "unscored" else 1)
    kernel = _compiled_kernel() if _use_compiled(engine or DEFAULT_ENGINE, u.size) else None
    if kernel is None:
        return e, scored, _channel_values_numpy(u, s, e, scored, arrays, cfg, fields)
    num_fields = 3 if set(fields) <= set(_CHANNEL_FIELDS[:3]) else len(_CHANNEL_FIELDS)
    vals = kernel(
        np.ascontiguousarray(u).ravel(),
        np.ascontiguousarray(s).ravel(),
        scored.ravel(),
        num_ch,
        arrays.k,
        arrays.nu,
        arrays.gap_scale,
        arrays.v,
        cfg.m,
        cfg.episode_end == "cut",
        cfg.unresolved == "noise_aware",
        cfg.rate_discount == "linear",
        num_fields,
    )
    index = {name: i for i, name in enumerate(_CHANNEL_FIELDS)}
    return e, scored, {name: vals[index[name]].reshape(t_len, num_ch) for name in fields}


def _channel_values_numpy(
    u: np.ndarray,
    s: np.ndarray,
    e: np.ndarray,
    scored: np.ndarray,
    arrays: ChannelArrays,
    cfg: CsdwConfig,
    fields: tuple[str, ...],
) -> dict[str, np.ndarray]:
    """The ``numpy`` engine of :func:`_channel_values` (the oracle of the compiled one).

    Vectorised over the scored entries (``scored``, ``(T, J)``): channels are grouped by
    response time ``k_j`` (so every entry of a group shares its windows ``R`` and
    ``L``), the scored entries of a group are gathered in frame order, and for each
    offset ``o`` the entries whose window still fits before the episode end are a
    prefix of that order.
    """
    t_len, num_ch = u.shape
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
    return out


def _channel_values_loop(
    u_flat, s_flat, scored_flat, num_ch, k, nu, gap_scale, v, m, cut, noise_aware, linear, nf
):
    """The ``numba`` engine of :func:`_channel_values`: ``(nf, T * J)`` channel values.

    One pass per scored entry ``(t, j)`` over its offsets ``o = 1 .. min(m k_j,
    T - 1 - t)``, with the operations of :func:`_channel_values_numpy` in the same
    order (each product and sum rounded on its own: numba without fastmath does not
    contract them), so both engines give the same bits. Rows follow
    ``_CHANNEL_FIELDS`` (the first ``nf``). Compiled by :func:`_compiled_kernel`;
    run as plain Python it is slow but equal.
    """
    size = u_flat.size
    t_len = size // num_ch
    out = np.zeros((nf, size))
    for t in range(t_len):
        left = t_len - 1 - t  # offsets left before the episode end
        for j in range(num_ch):
            idx = t * num_ch + j
            if not scored_flat[idx]:
                continue
            kk = k[j]
            e0 = u_flat[idx] - s_flat[idx]
            ie = 1.0 / e0
            a_e = abs(e0)
            c_off = 1.0 - u_flat[idx] * ie
            s_off = s_flat[idx] * ie
            last = min(m * kk, left)
            sum_cr = rho_k = max_crho = sum_crho = sum_cl = max_rho = sum_rho = sum_h = 0.0
            # clip(x, 0, 1) is min(max(x, 0), 1): a NaN stays NaN (and the sums carry it)
            for o in range(1, min(kk - 1, last) + 1):  # R before k: only c(o) counts
                cc = u_flat[idx + o * num_ch] * ie
                cc = cc + c_off
                cc = max(cc, 0.0)
                sum_cr += min(cc, 1.0)
            if last < kk and cut:  # the cut interval ends at the last frame: rho(k) there
                rh = s_flat[idx + last * num_ch] * ie
                rh = rh - s_off
                rh = max(rh, 0.0)
                rho_k = min(rh, 1.0)
            for o in range(kk, last + 1):  # L = k .. m k (o = k also ends R)
                fo = idx + o * num_ch
                rh = s_flat[fo] * ie
                rh = rh - s_off
                cc = u_flat[fo] * ie
                cc = cc + c_off
                tp = cc - rh  # e_{t+o} / e_t
                tp = max(tp, 0.0)
                sum_h += min(tp, 1.0)
                rh = max(rh, 0.0)
                rh = min(rh, 1.0)  # rho(o)
                cc = max(cc, 0.0)
                cc = min(cc, 1.0)  # c(o)
                if o == kk:
                    sum_cr += cc
                    rho_k = rh
                tp = cc * rh
                max_crho = max(max_crho, tp)
                sum_crho += tp
                sum_cl += cc
                max_rho = max(max_rho, rh)
                sum_rho += rh
            k_eff = min(kk, left)
            cnt_l = max(last - kk + 1, 0)
            c_r = sum_cr / k_eff
            g = (a_e - nu[j]) / gap_scale[j]
            g = min(max(g, 0.0), 1.0)
            big_u = 1.0 - rho_k
            if noise_aware:
                big_u = big_u - nu[j] / a_e
                big_u = min(max(big_u, 0.0), 1.0)
            x = rho_k * a_e / (k_eff * v[j])
            if linear:
                d = 1.0 - x
                d = min(max(d, 0.0), 1.0)
            else:
                d = 1.0 / (1.0 + x * x)
            big_x = g * c_r * big_u * d
            p_st = h = r = 0.0
            if cnt_l > 0:
                mean_crho = sum_crho / sum_cl if sum_cl > 0 else 0.0
                p_st = np.sqrt(max_crho * mean_crho)
                h = sum_h / cnt_l
                r = big_x * np.sqrt(max_rho * (sum_rho / cnt_l))
            out[0, idx] = big_x
            out[1, idx] = big_x * (1.0 - (1.0 - p_st) * (1.0 - h))
            out[2, idx] = r
            if nf > 3:
                out[3, idx] = g
                out[4, idx] = c_r
                out[5, idx] = big_u
                out[6, idx] = d
                out[7, idx] = rho_k
                out[8, idx] = p_st
                out[9, idx] = h
    return out


_KERNEL: list = []


def _compiled_kernel():
    """:func:`_channel_values_loop` compiled by numba (imported on first use, so the
    CLI's start-up does not pay for it; cached on disk), or None without numba."""
    if not _KERNEL:
        try:
            import numba
        except ImportError:  # pragma: no cover - numba is a dependency; numpy stays exact
            _KERNEL.append(None)
        else:
            _KERNEL.append(
                numba.njit(cache=True, nogil=True, error_model="numpy")(_channel_values_loop)
            )
    return _KERNEL[0]


SCORING_ENGINES = ("auto", "numba", "numpy")
"""``numba``: the compiled per-entry loop (about 3x the numpy loop's rate); ``numpy``: the
per-offset vector loop (the oracle); ``auto``: numpy until this process has scored
:data:`COMPILE_AFTER` channel-frames, numba from then on."""
DEFAULT_ENGINE = "auto"
"""The engine scoring uses (numpy wherever numba cannot be imported)."""
COMPILE_AFTER = 4_000_000
"""``auto``: channel-frames (``T * J`` summed over calls) scored with numpy before numba
is loaded. Loading it costs about 0.35 s of CPU per process (import and cached machine
code; about 1 s more where it compiles on first use), what the numpy loop spends on
about 2.5 M channel-frames, and adds about 145 MB to the peak RSS (LLVM): runs below
about 190 episodes of 1,500 frames x 14 channels never pay either, larger ones pay
once and then score about 3x faster. Calibration always uses numpy (memory first)."""
_SCORED = [0]


def _use_compiled(engine: str, channel_frames: int) -> bool:
    if engine not in SCORING_ENGINES:
        raise ValueError(f"scoring engine {engine!r}: expected one of {SCORING_ENGINES}")
    if engine == "auto":
        _SCORED[0] += channel_frames
        return _SCORED[0] > COMPILE_AFTER
    return engine == "numba"


_CHANNEL_FIELDS = ("X", "E", "r", "g", "c_R", "U", "D", "rho_k", "p_st", "h")


def channel_scores(
    ep: Episode, calib: Calibration, cfg: CsdwConfig, *, engine: str | None = None
) -> ChannelScores:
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
    return channel_scores_arrays(u, s, arrays, cfg, engine=engine)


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


def _nearest_padded(x: np.ndarray, size: int) -> np.ndarray:
    """``(T + size - 1,)``: ``x`` with ``size // 2`` copies of ``x[0]`` before and the rest
    of ``x[-1]`` after (scipy.ndimage's ``mode='nearest'``, centred window)."""
    left = size // 2
    return np.concatenate([np.full(left, x[0]), x, np.full(size - 1 - left, x[-1])])


def moving_max(x: np.ndarray, size: int) -> np.ndarray:
    """Centred running maximum of a ``(T,)`` array over ``size`` frames, edges repeated.

    Equal to ``scipy.ndimage.maximum_filter1d(x, size, mode="nearest")`` (a maximum is
    exact), without importing scipy.ndimage (half a second of every CLI start-up).
    """
    n = x.shape[0]
    m, width = _nearest_padded(x, size), 1  # m[i] = max of frames i .. i + width - 1
    while 2 * width <= size:
        m = np.maximum(m[:-width], m[width:])
        width *= 2
    return np.maximum(m[:n], m[size - width : size - width + n])  # two windows cover one


def moving_mean(x: np.ndarray, size: int) -> np.ndarray:
    """Centred moving average of a ``(T,)`` array over ``size`` frames, edges repeated.

    The running sum of ``scipy.ndimage.uniform_filter1d(x, size, mode="nearest")`` in
    its order (the first window summed left to right, then ``+= x_in - x_out`` frame by
    frame as a sequential cumulative sum, each sum divided by ``size``), so the values
    are scipy's to the last bit, without importing scipy.ndimage.
    """
    p = _nearest_padded(np.asarray(x, dtype=np.float64), size)
    sums = np.empty(p.shape[0] - size + 1)
    sums[0] = np.add.accumulate(p[:size])[-1]
    np.subtract(p[size:], p[:-size], out=sums[1:])
    np.cumsum(sums, out=sums)
    return np.divide(sums, size, out=sums)


def effort_change(E_t: np.ndarray, k_bar: int) -> np.ndarray:
    """Raw effort-change value ``|Ebar_t - Ebar_{t-1}| * max(Ebar_t, Ebar_{t-1})`` (``(T,)``).

    ``Ebar`` is ``E_t`` smoothed by a centred moving average of width ``k_bar``
    (edges repeat the end values, within the episode). Frame 0 has no preceding
    frame and gets 0.
    """
    e_bar = moving_mean(E_t, k_bar) if k_bar > 1 else E_t.copy()
    out = np.zeros_like(e_bar)
    out[1:] = np.abs(np.diff(e_bar)) * np.maximum(e_bar[1:], e_bar[:-1])
    return out


def _pooled(
    u: np.ndarray, s: np.ndarray, arrays: ChannelArrays, cfg: CsdwConfig, engine: str | None = None
) -> dict[str, np.ndarray]:
    """Pooled ``(T,)`` ``X, E, r`` from calibrated ``u, s`` (only those channel fields are kept)."""
    _, _, out = _channel_values(u, s, arrays, cfg, ("X", "E", "r"), engine)
    active = arrays.active & _in_group(arrays.gripper, cfg.channel_group)
    return {key: pool(out[key], active, cfg.pool) for key in ("X", "E", "r")}


def _in_group(gripper: np.ndarray, group: str) -> np.ndarray:
    """``(J,)`` bool: the channels ``cfg.channel_group`` pools (all, arm joints, grippers)."""
    if group == "arms":
        return ~gripper
    if group == "grippers":
        return gripper.copy()
    return np.ones_like(gripper, dtype=bool)


def raw_profiles(
    ep: Episode, calib: Calibration, cfg: CsdwConfig, *, engine: str | None = None
) -> dict[str, np.ndarray]:
    """Frame values before cue scaling (``(T,)`` each): ``r``, ``E``, ``dE`` (and ``X``).

    Calibration takes the cue scales (DESIGN 3.3) from these over all training frames.
    ``engine``: one of :data:`SCORING_ENGINES` (None: the default); the same bits.
    """
    arrays = calib.arrays()
    check_episode(ep, len(calib.channels))
    u, s = calibrated_streams(ep.command, ep.state, arrays)
    pooled = _pooled(u, s, arrays, cfg, engine)
    pooled["dE"] = effort_change(pooled["E"], calib.k_bar)
    return pooled


def spread(profile: np.ndarray, k_bar: int, how: str) -> np.ndarray:
    """Spread a ``(T,)`` profile to neighbouring frames over a centred window of ``k_bar``."""
    if how == "none" or k_bar <= 1:
        return profile
    if how == "max":
        return moving_max(profile, k_bar)
    return moving_mean(profile, k_bar)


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


def score_episode(
    ep: Episode, calib: Calibration, cfg: CsdwConfig, *, engine: str | None = None
) -> FrameScores:
    """Frame scores and weights ``w_t`` (each ``(T,)``) of one episode (DESIGN 3.3, paper eq. 5).

    ``C_r`` from the pooled response cue ``r_t`` (delayed progress), ``C_l`` from
    the pooled corrected effort ``E_t`` (sustained effort), ``C_e`` from the
    change of the smoothed ``E_t`` times its level (effort changes); each is
    divided by its dataset cue scale, clipped to [0, 1] and spread over ``k_bar``.
    ``w_t = 1 + gamma * clip(C_r/2 + C_l/4 + C_e/4, 0, 1)``, so
    ``1 <= w_t <= 1 + gamma``. ``engine``: one of :data:`SCORING_ENGINES` (None: the
    default); each gives the same bits.
    """
    check_episode(ep, len(calib.channels))
    arrays = calib.arrays()
    u, s = calibrated_streams(ep.command, ep.state, arrays)
    pooled = _pooled(u, s, arrays, cfg, engine)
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
