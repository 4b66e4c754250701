"""Open-loop replays for the mechanism checks (the paper's mechanism, DESIGN.md section 5).

* Command replay: the demonstration's recorded commands, from the same seed.
* State-as-Action replay: arm targets = the measured positions ``d_j`` frames
  later (``d_j`` = the channel's response time), grippers keep their commands:
  the State setting's labels (DESIGN.md section 3.4), built by the core's own
  calibration and label functions, not a copy of them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from csdw_core.sim.config import COMMAND_HZ, SimConfig

if TYPE_CHECKING:
    from csdw_core.config import CsdwConfig

GRIPPER_COLS = (6, 13)
"""Gripper channels of the 14-channel robot vector."""


def calibrate_demo(commands: np.ndarray, states: np.ndarray, cfg: CsdwConfig | None = None):
    """The core's calibration (DESIGN.md section 3.1) of one demonstration's ``(T, 14)`` streams.

    The same rule the pipeline applies to a dataset (response time = the lag at
    which the state has caught up with the command, per-stream ranges, polarity),
    so open-loop replays and the State setting's labels agree by construction.
    """
    from csdw_core.calibration import calibrate
    from csdw_core.config import CsdwConfig
    from csdw_core.episodes import Episode

    u = np.asarray(commands, dtype=float)
    s = np.asarray(states, dtype=float)
    if u.ndim != 2 or u.shape != s.shape:
        raise ValueError(f"commands and states must both be (T, J), got {u.shape} and {s.shape}")
    names = [f"channel_{j}" for j in range(u.shape[1])]
    grippers = [j in GRIPPER_COLS for j in range(u.shape[1])]
    return calibrate([Episode(0, u, s)], names, grippers, COMMAND_HZ, cfg or CsdwConfig())


def response_lags(commands: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Per-channel response time ``k_j`` (frames) of one demonstration: ``(J,)`` ints."""
    calib = calibrate_demo(commands, states)
    return np.array([c.response_frames for c in calib.channels], dtype=int)


def state_as_action(demo, calib=None) -> np.ndarray:
    """State-as-Action targets of a demonstration: ``(T, 14)``, as the State setting's labels.

    Arm channel ``j`` at frame ``t`` gets the measured position at frame
    ``min(t + d_j, T - 1)`` (``d_j`` its response time); grippers (and channels
    that never move) keep the commands: :func:`csdw_core.labels.build_targets`.

    Args:
        demo: anything with ``commands`` and ``states`` ``(T, 14)`` arrays
            (a :class:`csdw_core.sim.teleop.Demo`).
        calib: the calibration to take ``d_j`` from (default: the demo's own,
            :func:`calibrate_demo`).
    """
    from csdw_core.labels import build_targets

    u = np.asarray(demo.commands, dtype=float)
    s = np.asarray(demo.states, dtype=float)
    calib = calib or calibrate_demo(u, s)
    j = u.shape[1]
    targets = build_targets(
        u,
        s,
        list(range(j)),
        list(range(j)),
        [c in GRIPPER_COLS for c in range(j)],
        calib,
        np.zeros(len(u)),
        np.inf,
    )
    return targets.state.astype(float)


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
    from csdw_core.sim.env import CsdwSimEnv

    actions = np.asarray(actions, dtype=float)
    if actions.ndim != 2 or actions.shape[1] != 14:
        raise ValueError(f"actions must be (T, 14), got {actions.shape}")
    env = CsdwSimEnv(task=task, config=config)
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


def engaged_axial_stiffness(task: str, seed: int, config: SimConfig | None = None) -> float:
    """``K_ax`` (N/m) at the pose where the scripted operator first engages the part.

    Runs the operator of ``task`` from ``reset(seed=seed)`` until the insertion
    engages and returns :meth:`~csdw_core.sim.tasks.insertion.InsertionTask.axial_stiffness`
    there (the arms' joint stiffness mapped onto the insertion axis, in series);
    NaN when the operator never engages within the time limit.
    """
    from csdw_core.sim import make_env
    from csdw_core.sim.teleop import SCRIPTS, Operator

    env = make_env(task, config, terminate_on_success=False)
    try:
        env.reset(seed=seed)
        if not hasattr(env, "axial_stiffness"):
            raise ValueError(f"task {task} has no insertion axis")
        op = Operator(env, np.random.default_rng([seed, 1]))
        script = SCRIPTS[task](op)
        for _ in script:
            _, _, _, truncated, _ = env.step(op.action())
            if env.engaged:
                return float(env.axial_stiffness())
            if truncated:
                break
        return float("nan")
    finally:
        env.close()
