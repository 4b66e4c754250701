"""Fixtures with known answers shaped like third-party logs (issue 10): command and state in one
message, a ros2_control robot, a JointTrajectory commander, an all-zero log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from ingest_helpers import FPS, NS, T0_NS
from synth import StampStyle, SynthStream, write_synthetic_mcap

JOINTS6 = ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"]


def shared_topic_log(
    path: Path, encoding: str = "cdr", n: int = 120, stamp_style: StampStyle = "nanosec"
) -> tuple[Path, np.ndarray]:
    """One ``/robot/frame`` topic carrying ``action[3]`` and ``observation_state[3]`` at the frame
    times, with ``observation_state[t+1] == action[t]`` (lag exactly one frame). Returns the
    path and the ``(n, 3)`` commands."""
    rng = np.random.default_rng(7)
    t = T0_NS + (np.arange(n, dtype=np.int64) * NS) // FPS
    u = np.cumsum(rng.normal(0, 0.05, size=(n, 3)), axis=0)
    s = np.concatenate([u[:1], u[:-1]])
    names = ["a", "b", "c"]
    stream = SynthStream("/robot/frame", "frame", t, u, names, state_values=s)
    stream.stamp_style = stamp_style
    return write_synthetic_mcap(path, [stream], encoding=encoding), u  # type: ignore[arg-type]


def shared_topic_map(time_source: str = "log_time") -> dict:
    return {
        "time_source": time_source,
        "command": [{"topic": "/robot/frame", "field": "action", "names_field": "name"}],
        "state": [{"topic": "/robot/frame", "field": "observation_state", "names_field": "name"}],
    }


def ros2_control_log(path: Path, seconds: float = 3.0, seed: int = 0) -> dict[str, np.ndarray]:
    """``/joint_states`` (JointState, 100 Hz, names in a shuffled order, jittered header stamps)
    and ``/forward_position_controller/commands`` (Float64MultiArray, 30 Hz, no names).

    States are linear in time, so interpolation onto the frame grid is exact. Returns the
    generating arrays: ``command (T, 6)`` at the 30 Hz frame times, ``state_fn`` coefficients
    ``a, b`` with ``state_j(t) = a_j + b_j * (t - t0)``, and ``order`` (the published name order).
    """
    rng = np.random.default_rng(seed)
    n_cmd = int(seconds * FPS)
    t_cmd = T0_NS + (np.arange(n_cmd, dtype=np.int64) * NS) // FPS
    u = np.cumsum(rng.normal(0, 0.02, size=(n_cmd, 6)), axis=0)
    n_st = int(seconds * 100)
    t_st = T0_NS + (np.arange(n_st, dtype=np.int64) * NS) // 100
    stamps = t_st + rng.integers(-2_000_000, 2_000_000, n_st)
    stamps = np.maximum.accumulate(stamps) + np.arange(n_st)
    stamps[0] = T0_NS - 5_000_000
    a, b = rng.normal(0, 1, 6), rng.normal(0, 0.5, 6)
    true = a + b * ((stamps - T0_NS)[:, None] / NS)
    order = [JOINTS6[i] for i in rng.permutation(6)]
    published = true[:, [JOINTS6.index(j) for j in order]]
    streams = [
        SynthStream("/forward_position_controller/commands", "multiarray", t_cmd, u),
        SynthStream("/joint_states", "joint", t_st, published, order, stamps_ns=stamps),
    ]
    write_synthetic_mcap(path, streams)
    last = (int(stamps[-1]) - T0_NS) / NS
    return {"command": u, "a": a, "b": b, "order": np.array(order), "last_stamp_s": last}


def ros2_control_map() -> dict:
    return {
        "time_source": "header_stamp",
        "command": [
            {"topic": "/forward_position_controller/commands", "field": "data", "joints": JOINTS6}
        ],
        "state": [{"topic": "/joint_states", "field": "position", "joints": JOINTS6}],
    }


def trajectory_log(path: Path, n: int = 90) -> np.ndarray:
    """``/arm_controller/joint_trajectory`` (JointTrajectory, one point, names in a shuffled
    order) and ``/joint_states`` one frame behind. Returns the commands ``(n, 6)`` in
    ``JOINTS6`` order."""
    rng = np.random.default_rng(3)
    t = T0_NS + (np.arange(n, dtype=np.int64) * NS) // FPS
    u = np.cumsum(rng.normal(0, 0.05, size=(n, 6)), axis=0)
    s = np.concatenate([u[:1], u[:-1]])
    order = [JOINTS6[i] for i in (3, 0, 5, 1, 4, 2)]
    perm = [JOINTS6.index(j) for j in order]
    streams = [
        SynthStream("/arm_controller/joint_trajectory", "trajectory", t, u[:, perm], order),
        SynthStream("/joint_states", "joint", t, s, JOINTS6),
    ]
    write_synthetic_mcap(path, streams)
    return u


def zero_log(path: Path, n: int = 90) -> Path:
    """Command and state all zero on every channel."""
    t = T0_NS + (np.arange(n, dtype=np.int64) * NS) // FPS
    z = np.zeros((n, 3))
    names = ["arm_shoulder", "arm_elbow", "arm_wrist"]  # as ingest_helpers.lag_map
    return write_synthetic_mcap(
        path,
        [SynthStream("/cmd", "joint", t, z, names), SynthStream("/state", "joint", t, z, names)],
    )
