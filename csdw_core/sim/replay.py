"""Open-loop replays for the mechanism checks (the paper's mechanism, DESIGN.md section 5).

* Command replay: the demonstration's recorded commands, from the same seed.
* State-as-Action replay: arm targets = the measured positions ``d_j`` frames
  later (``d_j`` = the channel's response time), grippers keep their commands,
  as the State setting's labels are built (DESIGN.md section 3.4).
"""

from __future__ import annotations

import numpy as np

from csdw_core.sim.config import SimConfig

GRIPPER_COLS = (6, 13)
"""Gripper channels of the 14-channel robot vector."""


def response_lags(
    commands: np.ndarray, states: np.ndarray, k_max: int = 30, min_range: float = 1e-3
) -> np.ndarray:
    """Per-channel response time ``k_j`` (frames) by normalised cross-correlation.

    The lag in ``[1, k_max]`` that maximises the correlation of the demeaned
    command ``u_t`` with the later state ``s_{t+k}`` (DESIGN.md section 3.1).
    Channels that barely move (range below ``min_range``) get the median lag.

    Args:
        commands: ``(T, J)`` commands.
        states: ``(T, J)`` measured states.
        k_max: the largest lag tried.
        min_range: channels with a smaller command range count as static.

    Returns:
        ``(J,)`` int lags.
    """
    u = np.asarray(commands, dtype=float)
    s = np.asarray(states, dtype=float)
    if u.ndim != 2 or u.shape != s.shape:
        raise ValueError(f"commands and states must both be (T, J), got {u.shape} and {s.shape}")
    t, j = u.shape
    k_max = max(1, min(k_max, t - 2))
    lags = np.zeros(j, dtype=int)
    active = np.ptp(u, axis=0) > min_range
    for c in range(j):
        if not active[c]:
            continue
        best, best_k = -np.inf, 1
        for k in range(1, k_max + 1):
            a = u[: t - k, c] - u[: t - k, c].mean()
            b = s[k:, c] - s[k:, c].mean()
            den = np.sqrt((a * a).sum() * (b * b).sum())
            r = (a * b).sum() / den if den > 0 else -np.inf
            if r > best:
                best, best_k = r, k
        lags[c] = best_k
    fill = int(np.median(lags[active])) if active.any() else 1
    lags[~active] = fill
    return lags


def state_as_action(demo, lags: np.ndarray | None = None) -> np.ndarray:
    """State-as-Action targets of a demonstration: ``(T, 14)``.

    Arm channel ``j`` at frame ``t`` gets the measured position at frame
    ``min(t + d_j, T - 1)``; gripper channels keep the commands.

    Args:
        demo: anything with ``commands`` and ``states`` ``(T, 14)`` arrays
            (a :class:`csdw_core.sim.teleop.Demo`).
        lags: ``(14,)`` response times in frames; estimated from the demo if None.
    """
    u = np.asarray(demo.commands, dtype=float)
    s = np.asarray(demo.states, dtype=float)
    if lags is None:
        lags = response_lags(u, s)
    lags = np.asarray(lags, dtype=int)
    t = u.shape[0]
    out = u.copy()
    idx = np.arange(t)
    for c in range(u.shape[1]):
        if c in GRIPPER_COLS:
            continue
        out[:, c] = s[np.minimum(idx + lags[c], t - 1), c]
    return out


def replay(
    task: str,
    seed: int,
    actions: np.ndarray,
    config: SimConfig | None = None,
    *,
    hold_s: float = 0.0,
) -> dict[str, bool]:
    """Run ``actions`` ``(T, 14)`` open loop from ``reset(seed=seed)``; the stages reached.

    Stops early when the final stage is reached; after the actions run out the
    last one is held for ``hold_s`` seconds (within the time limit).
    """
    from csdw_core.sim import make_env
    from csdw_core.sim.config import COMMAND_HZ

    actions = np.asarray(actions, dtype=float)
    if actions.ndim != 2 or actions.shape[1] != 14:
        raise ValueError(f"actions must be (T, 14), got {actions.shape}")
    env = make_env(task, config)
    try:
        _, info = env.reset(seed=seed)
        tail = [actions[-1]] * round(hold_s * COMMAND_HZ)
        for a in [*actions, *tail]:
            _, _, terminated, truncated, info = env.step(a)
            if terminated or truncated:
                break
        return dict(info["stages"])
    finally:
        env.close()
