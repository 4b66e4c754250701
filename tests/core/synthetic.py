"""Synthetic paired episodes with known answers, shared by the core tests and the benchmark.

All streams are ``(T, J)``; a "calibrated" stream lies in [0, 1].
"""

from __future__ import annotations

import numpy as np

from csdw_core.episodes import Episode

FPS = 30.0


def min_jerk(n: int) -> np.ndarray:
    """``(n,)`` minimum-jerk profile from 0 to 1."""
    x = np.linspace(0.0, 1.0, n)
    return 10 * x**3 - 15 * x**4 + 6 * x**5


def reaching(
    num_frames: int,
    num_channels: int,
    rng: np.random.Generator,
    *,
    move: tuple[int, int] = (15, 45),
    hold: tuple[int, int] = (5, 30),
    lo: float = 0.1,
    hi: float = 0.9,
    step: float | None = None,
) -> np.ndarray:
    """``(T, J)`` free-reaching commands: min-jerk moves between random targets with holds.

    Targets are uniform in ``[lo, hi]``, or within ``step`` of the current position.
    """
    out = np.empty((num_frames, num_channels))
    for j in range(num_channels):
        pos = rng.uniform(lo, hi)
        t = 0
        while t < num_frames:
            h = int(rng.integers(*hold))
            out[t : t + h, j] = pos
            t += h
            n = int(rng.integers(*move))
            if step is None:
                target = rng.uniform(lo, hi)
            else:
                target = float(np.clip(pos + rng.uniform(-step, step), lo, hi))
            seg = pos + (target - pos) * min_jerk(n)
            out[t : t + n, j] = seg[: max(0, min(n, num_frames - t))]
            t += n
            pos = target
    return out


def delayed(u: np.ndarray, k: int) -> np.ndarray:
    """``s_t = u_{t-k}`` (the first ``k`` frames repeat ``u_0``)."""
    s = np.empty_like(u)
    s[k:] = u[: len(u) - k]
    s[:k] = u[0]
    return s


def first_order_follower(
    u: np.ndarray,
    *,
    tau_frames: float = 3.0,
    latency: int = 1,
    offset: float | np.ndarray = 0.0,
    quantum: float = 0.0,
    noise: float = 0.0,
    limit_hi: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """A follower with latency and a first-order lag, a steady offset, quantised noisy encoders.

    ``x_{t+1} = x_t + a (u_{t-latency} - x_t)`` with ``a = 1 - exp(-1/tau)``;
    ``limit_hi`` (``(T, J)``, optional) caps the true position (an object or a wall);
    measured ``S = quantise(x + offset + noise)``.
    """
    rng = rng or np.random.default_rng(0)
    a = 1.0 - np.exp(-1.0 / tau_frames)
    target = delayed(u, latency)
    x = np.empty_like(u)
    x[0] = target[0]
    for t in range(1, len(u)):
        x[t] = x[t - 1] + a * (target[t - 1] - x[t - 1])
        if limit_hi is not None:
            x[t] = np.minimum(x[t], limit_hi[t])
    s = x + offset + (rng.normal(0.0, noise, size=x.shape) if noise > 0 else 0.0)
    if quantum > 0:
        s = np.round(s / quantum) * quantum
    return s


def episode(index: int, command: np.ndarray, state: np.ndarray) -> Episode:
    return Episode(episode_index=index, command=command, state=state)


def tracking_episodes(
    num: int,
    num_frames: int = 300,
    num_channels: int = 3,
    *,
    k: int = 4,
    noise: float = 0.002,
    seed: int = 0,
) -> list[Episode]:
    """Prompt tracking: state = command delayed by ``k`` frames plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    eps = []
    for i in range(num):
        u = reaching(num_frames, num_channels, rng)
        s = delayed(u, k) + rng.normal(0.0, noise, size=u.shape)
        eps.append(episode(i, u, s))
    return eps


def wall_command(num_frames: int = 200, *, start: int = 40, ramp: int = 20) -> np.ndarray:
    """``(T,)`` command: 0.2, ramp to 0.9 and hold."""
    u = np.full(num_frames, 0.2)
    u[start : start + ramp] = 0.2 + 0.7 * min_jerk(ramp)
    u[start + ramp :] = 0.9
    return u


def against_wall(
    num_frames: int = 200,
    *,
    k: int = 4,
    wall: float = 0.5,
    release_at: int | None = None,
    noise: float = 0.002,
    seed: int = 1,
    start: int = 40,
    ramp: int = 20,
) -> tuple[np.ndarray, np.ndarray]:
    """One channel held against a wall: the state follows (delay ``k``) but stops at ``wall``.

    With ``release_at``, the command drops back to the wall from that frame on (the
    operator releases the push). Returns ``(command, state)``, each ``(T, 1)``.
    """
    rng = np.random.default_rng(seed)
    u = wall_command(num_frames, start=start, ramp=ramp)
    if release_at is not None:
        u[release_at:] = wall
    s = np.minimum(delayed(u[:, None], k)[:, 0], wall)
    s = s + rng.normal(0.0, noise, size=num_frames)
    return u[:, None], s[:, None]


def leader_follower(
    num_frames: int = 600,
    *,
    seed: int = 0,
    arm_joints: int = 6,
    hold_frames: int = 30,
    grasp_at: int | None = None,
) -> tuple[Episode, np.ndarray, np.ndarray]:
    """A realistic one-arm episode: free reaching of ``arm_joints`` joints plus a gripper hold.

    Arm joints in radians (both streams), follower with latency 1 frame and a
    first-order lag (tau 3 frames), encoder quantum 2*pi/4096, a steady offset of
    0.01 rad, and sensor noise. The gripper command is in [0, 1] (1 = closed);
    the gripper state is the finger opening in metres (0.04 open, 0 closed,
    opposite polarity). The gripper starts and ends closed (rest), opens, closes
    on an object 0.02 m wide, holds it for ``hold_frames`` (command fully closed,
    fingers held at the object's width), then opens.

    Returns ``(episode, hold, free)``: ``(T,)`` bool masks of the hold frames and
    of the free-reaching frames (gripper open and settled, arm moving freely).
    """
    rng = np.random.default_rng(seed)
    t_len = num_frames
    q = 2 * np.pi / 4096
    # human reaching: 1-3 s moves of up to 0.5 rad (peak joint speeds below ~1 rad/s)
    u_arm = reaching(t_len, arm_joints, rng, move=(30, 90), hold=(5, 40), lo=-1.2, hi=1.2, step=0.5)
    u_arm = np.round(u_arm / q) * q  # the leader's encoders are quantised too
    s_arm = first_order_follower(
        u_arm, tau_frames=3.0, latency=1, offset=0.01, quantum=q, noise=0.0005, rng=rng
    )
    # gripper command: closed at rest, open, close on object, hold, open, close at rest
    g = np.zeros(t_len)
    rest = 15
    g[:rest] = 1.0
    g[rest : rest + 10] = 1.0 - min_jerk(10)
    grasp = grasp_at if grasp_at is not None else t_len // 2
    g[grasp : grasp + 8] = min_jerk(8)
    g[grasp + 8 : grasp + 8 + hold_frames] = 1.0
    op = grasp + 8 + hold_frames
    g[op : op + 8] = 1.0 - min_jerk(8)
    g[t_len - rest - 10 : t_len - rest] = min_jerk(10)
    g[t_len - rest :] = 1.0
    opening_cmd = 0.04 * (1.0 - g)  # what the fingers would do without an object
    limit = np.full(t_len, np.inf)
    limit[grasp : op + 1] = 0.02  # cannot close below the object width (limits closing)
    # fingers: first-order lag of the opening, never below the object while it is held
    a = 1.0 - np.exp(-1.0 / 2.0)
    x = np.empty(t_len)
    x[0] = opening_cmd[0]
    for t in range(1, t_len):
        x[t] = x[t - 1] + a * (opening_cmd[t - 1] - x[t - 1])
        if np.isfinite(limit[t]):
            x[t] = max(x[t], limit[t])
    s_grip = np.round((x + rng.normal(0, 0.0002, t_len)) / 1e-4) * 1e-4
    command = np.column_stack([u_arm, g])
    state = np.column_stack([s_arm, s_grip])
    hold = np.zeros(t_len, dtype=bool)
    hold[grasp + 8 + 4 : op] = True  # command fully closed and fingers settled at the object
    free = np.ones(t_len, dtype=bool)
    free[: rest + 10 + 10] = False
    free[grasp - 10 : op + 8 + 10] = False
    free[t_len - rest - 10 - 10 :] = False
    return Episode(episode_index=seed, command=command, state=state), hold, free


LEADER_FOLLOWER_NAMES = [
    "waist",
    "shoulder",
    "elbow",
    "forearm_roll",
    "wrist_angle",
    "wrist_rotate",
    "gripper",
]
