"""A slow, literal per-frame reference implementation of DESIGN 3.2-3.3 (the test oracle).

Every formula is written out for one frame ``t`` and one channel ``j`` with plain
Python loops over the offsets ``k``, independently of the vectorised code in
``csdw_core.scoring``. Only the calibration (its numbers) is shared.
"""

from __future__ import annotations

import math

import numpy as np

from csdw_core.calibration import Calibration
from csdw_core.config import CsdwConfig


def clip01(x: float) -> float:
    return min(1.0, max(0.0, x))


def calibrate_value(v: float, lo: float, hi: float) -> float:
    return (v - lo) / (hi - lo)


def oracle_streams(command: np.ndarray, state: np.ndarray, calib: Calibration):
    t_len, num_ch = command.shape
    u = np.zeros((t_len, num_ch))
    s = np.zeros((t_len, num_ch))
    for j, ch in enumerate(calib.channels):
        if not ch.active:
            continue
        for t in range(t_len):
            u[t, j] = calibrate_value(command[t, j], ch.lo_command, ch.hi_command)
            sv = calibrate_value(state[t, j], ch.lo_state, ch.hi_state)
            s[t, j] = 1.0 - sv if ch.polarity < 0 else sv
    return u, s


def oracle_channel(u: np.ndarray, s: np.ndarray, t: int, ch, cfg: CsdwConfig):
    """``(X, E, r)`` of frame ``t`` for one channel (``u``, ``s``: ``(T,)`` calibrated)."""
    t_len = len(u)
    if not ch.active:
        return 0.0, 0.0, 0.0
    e = u[t] - s[t]
    nu = ch.noise_floor
    if abs(e) <= nu:
        return 0.0, 0.0, 0.0
    k = ch.response_frames
    last = t_len - 1 - t  # offsets available
    if cfg.episode_end == "unscored":
        if last < k:
            return 0.0, 0.0, 0.0
    elif last < 1:
        return 0.0, 0.0, 0.0

    def rho(o: int) -> float:
        return clip01((s[t + o] - s[t]) / e)

    def c(o: int) -> float:
        return clip01(1.0 + (u[t + o] - u[t]) / e)

    R = [o for o in range(1, k + 1) if o <= last]
    L = [o for o in range(k, cfg.m * k + 1) if o <= last]
    k_eff = min(k, last)
    g = clip01((abs(e) - nu) / ch.gap_scale)
    mean_c_R = sum(c(o) for o in R) / len(R)
    rk = rho(k_eff)
    if cfg.unresolved == "noise_aware":
        U = clip01(1.0 - rk - nu / abs(e))
    else:
        U = 1.0 - rk
    x = rk * abs(e) / (k_eff * ch.response_rate)
    D = clip01(1.0 - x) if cfg.rate_discount == "linear" else 1.0 / (1.0 + x * x)
    X = g * mean_c_R * U * D
    if not L:
        return X, 0.0, 0.0
    crho = [c(o) * rho(o) for o in L]
    sum_c = sum(c(o) for o in L)
    weighted_mean = sum(crho) / sum_c if sum_c > 0 else 0.0
    p_st = math.sqrt(max(crho) * weighted_mean)
    h = sum(clip01((u[t + o] - s[t + o]) / e) for o in L) / len(L)
    E = X * (1.0 - (1.0 - p_st) * (1.0 - h))
    rhos = [rho(o) for o in L]
    r = X * math.sqrt(max(rhos) * (sum(rhos) / len(rhos)))
    return X, E, r


def oracle_pool(values: list[float], how: str) -> float:
    if not values:
        return 0.0
    if how == "max":
        return max(values)
    if how == "mean":
        return sum(values) / len(values)
    return math.sqrt(sum(v * v for v in values) / len(values))


def _window(x: np.ndarray, t: int, width: int) -> list[float]:
    """Centred window of ``width`` frames around ``t`` (scipy's origin 0), edges repeated."""
    left = width // 2
    idx = [min(len(x) - 1, max(0, t - left + i)) for i in range(width)]
    return [float(x[i]) for i in idx]


def oracle_frames(command: np.ndarray, state: np.ndarray, calib: Calibration, cfg: CsdwConfig):
    """Per-frame dict of ``X, E, r, C_r, C_l, C_e, score, weight`` lists (all literal loops)."""
    u, s = oracle_streams(command, state, calib)
    t_len = u.shape[0]
    act = [j for j, ch in enumerate(calib.channels) if ch.active]
    Xt, Et, rt = [], [], []
    for t in range(t_len):
        vals = [oracle_channel(u[:, j], s[:, j], t, calib.channels[j], cfg) for j in act]
        Xt.append(oracle_pool([v[0] for v in vals], cfg.pool))
        Et.append(oracle_pool([v[1] for v in vals], cfg.pool))
        rt.append(oracle_pool([v[2] for v in vals], cfg.pool))
    kb = calib.k_bar
    E_arr = np.array(Et)
    e_bar = [sum(_window(E_arr, t, kb)) / kb for t in range(t_len)]
    dE = [0.0] + [
        abs(e_bar[t] - e_bar[t - 1]) * max(e_bar[t], e_bar[t - 1]) for t in range(1, t_len)
    ]
    sc = calib.cue_scales
    raw = {
        "C_r": np.array([clip01(v / sc["r"]) for v in rt]),
        "C_l": np.array([clip01(v / sc["E"]) for v in Et]),
        "C_e": np.array([clip01(v / sc["dE"]) for v in dE]),
    }
    width = cfg.k_bar or kb
    out = {"X": Xt, "E": Et, "r": rt}
    for name, prof in raw.items():
        if cfg.spread == "none" or width <= 1:
            out[name] = list(prof)
        elif cfg.spread == "max":
            out[name] = [max(_window(prof, t, width)) for t in range(t_len)]
        else:
            out[name] = [sum(_window(prof, t, width)) / width for t in range(t_len)]
    a_r, a_l, a_e = cfg.profile_weights
    out["score"] = [
        clip01(a_r * out["C_r"][t] + a_l * out["C_l"][t] + a_e * out["C_e"][t])
        for t in range(t_len)
    ]
    out["weight"] = [1.0 + cfg.gamma * v for v in out["score"]]
    return out


def oracle_lag_corr(a: np.ndarray, b: np.ndarray, k: int) -> float:
    """Pearson correlation of ``a_t`` with ``b_{t+k}`` (one episode, one channel)."""
    n = len(a) - k
    x = a[:n] - np.mean(a[:n])
    y = b[k:] - np.mean(b[k:])
    return float(np.sum(x * y) / math.sqrt(np.sum(x * x) * np.sum(y * y)))
