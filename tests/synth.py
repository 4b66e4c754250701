"""Synthetic MCAP teleop logs in each encoding (ROS 2 CDR, JSON, protobuf), for tests and benchmarks.

No ROS install and no ``protoc``: CDR goes through ``mcap_ros2.writer`` with the
message definitions below, protobuf messages are built at run time from a
``descriptor_pb2.FileDescriptorProto``.
"""

from __future__ import annotations

import heapq
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

_TIME = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
JOINT_STATE = (
    "sensor_msgs/msg/JointState",
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    + _TIME,
)
INT32 = ("std_msgs/msg/Int32", "int32 data\n")
POSE_ARRAY = (
    "geometry_msgs/msg/PoseArray",
    "std_msgs/Header header\ngeometry_msgs/Pose[] poses\n"
    + _TIME
    + "================================================================================\n"
    "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
    "================================================================================\n"
    "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
    "================================================================================\n"
    "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
)
COMPRESSED_IMAGE = (
    "sensor_msgs/msg/CompressedImage",
    "std_msgs/Header header\nstring format\nuint8[] data\n" + _TIME,
)

ROBOT_FRAME = (
    "csdw_msgs/msg/RobotFrame",
    "std_msgs/Header header\nstring[] name\nfloat64[] action\nfloat64[] observation_state\n"
    + _TIME,
)
_MULTIARRAY_LAYOUT = """================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset
================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
"""
FLOAT64_MULTIARRAY = (
    "std_msgs/msg/Float64MultiArray",
    "MultiArrayLayout layout\nfloat64[] data\n" + _MULTIARRAY_LAYOUT,
)
JOINT_TRAJECTORY = (
    "trajectory_msgs/msg/JointTrajectory",
    "std_msgs/Header header\nstring[] joint_names\nJointTrajectoryPoint[] points\n"
    + _TIME
    + "================================================================================\n"
    "MSG: trajectory_msgs/JointTrajectoryPoint\nfloat64[] positions\nfloat64[] velocities\n"
    "float64[] accelerations\nfloat64[] effort\nbuiltin_interfaces/Duration time_from_start\n"
    "================================================================================\n"
    "MSG: builtin_interfaces/Duration\nint32 sec\nuint32 nanosec\n",
)

Kind = Literal["joint", "int32", "poses", "image", "frame", "multiarray", "trajectory"]
StampStyle = Literal["nanosec", "nsec", "float", "int"]
Encoding = Literal["cdr", "json", "protobuf"]


@dataclass
class SynthStream:
    """One topic's messages.

    Attributes:
        topic: MCAP topic.
        kind: ``joint`` (JointState), ``int32``, ``poses`` (PoseArray, 7 values per
            pose as ``x y z qw qx qy qz``) or ``image`` (CompressedImage PNG).
        times_ns: ``(N,)`` log times in the order written.
        values: ``(N, D)`` values (``(N, H, W, 3)`` uint8 for images).
        names: joint names carried by every message (``None``: no names).
        stamps_ns: ``(N,)`` header stamps (default: the log times).
        state_values: ``(N, D)`` the ``observation_state`` array of a ``frame``
            message (command and measured state in one message; ``values`` is
            its ``action``).
        stamp_style: how JSON messages carry the stamp: ``{sec, nanosec}`` (ROS 2),
            ``{sec, nsec}`` (Foxglove), float seconds or integer nanoseconds.
    """

    topic: str
    kind: Kind
    times_ns: np.ndarray
    values: np.ndarray
    names: list[str] | None = None
    stamps_ns: np.ndarray | None = None
    state_values: np.ndarray | None = None
    stamp_style: StampStyle = "nanosec"


def _stamp(ns: int, style: StampStyle = "nanosec") -> Any:
    sec, frac = int(ns) // 1_000_000_000, int(ns) % 1_000_000_000
    if style == "nanosec":
        return {"sec": sec, "nanosec": frac}
    if style == "nsec":
        return {"sec": sec, "nsec": frac}
    if style == "float":
        return int(ns) / 1e9
    return int(ns)


def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(img, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _ros_dict(s: SynthStream, i: int, style: StampStyle = "nanosec") -> dict[str, Any]:
    stamp = _stamp(s.times_ns[i] if s.stamps_ns is None else s.stamps_ns[i], style)
    header = {"stamp": stamp, "frame_id": ""}
    v = s.values[i]
    if s.kind == "frame":
        assert s.state_values is not None
        return {
            "header": header,
            "name": list(s.names or []),
            "action": [float(x) for x in v],
            "observation_state": [float(x) for x in s.state_values[i]],
        }
    if s.kind == "multiarray":
        return {"layout": {"dim": [], "data_offset": 0}, "data": [float(x) for x in v]}
    if s.kind == "trajectory":
        point = {
            "positions": [float(x) for x in v],
            "velocities": [],
            "accelerations": [],
            "effort": [],
            "time_from_start": {"sec": 0, "nanosec": 0},
        }
        return {"header": header, "joint_names": list(s.names or []), "points": [point]}
    if s.kind == "joint":
        return {
            "header": header,
            "name": list(s.names or []),
            "position": [float(x) for x in v],
            "velocity": [],
            "effort": [],
        }
    if s.kind == "int32":
        return {"data": int(v[0])}
    if s.kind == "poses":
        poses = []
        for p in np.asarray(v, dtype=float).reshape(-1, 7):
            poses.append(
                {
                    "position": {"x": p[0], "y": p[1], "z": p[2]},
                    "orientation": {"w": p[3], "x": p[4], "y": p[5], "z": p[6]},
                }
            )
        return {"header": header, "poses": poses}
    if s.kind == "image":
        return {"header": header, "format": "png", "data": _png(v)}
    raise ValueError(f"unknown stream kind {s.kind}")


def _ordered(streams: list[SynthStream]) -> Iterator[tuple[int, int, int]]:
    """(log time, stream, message) merged by time, each stream kept in its own order."""

    def one(k: int, times: np.ndarray) -> Iterator[tuple[int, int, int]]:
        for i, t in enumerate(times):
            yield int(t), k, i

    per = [one(k, s.times_ns) for k, s in enumerate(streams)]
    return heapq.merge(*per, key=lambda x: x[0])


def protobuf_classes() -> dict[str, Any]:
    """Message classes ``csdw.test.JointState`` and ``csdw.test.Int32`` built at run time."""
    from google.protobuf import descriptor_pb2, descriptor_pool
    from google.protobuf.message_factory import GetMessageClass

    fdp = descriptor_pb2.FileDescriptorProto(
        name="csdw_test.proto", package="csdw.test", syntax="proto3"
    )
    F = descriptor_pb2.FieldDescriptorProto
    t = fdp.message_type.add(name="Time")
    t.field.add(name="seconds", number=1, type=F.TYPE_INT64, label=F.LABEL_OPTIONAL)
    t.field.add(name="nanos", number=2, type=F.TYPE_INT32, label=F.LABEL_OPTIONAL)
    js = fdp.message_type.add(name="JointState")
    js.field.add(
        name="timestamp",
        number=1,
        type=F.TYPE_MESSAGE,
        type_name=".csdw.test.Time",
        label=F.LABEL_OPTIONAL,
    )
    js.field.add(name="name", number=2, type=F.TYPE_STRING, label=F.LABEL_REPEATED)
    js.field.add(name="position", number=3, type=F.TYPE_DOUBLE, label=F.LABEL_REPEATED)
    rf = fdp.message_type.add(name="RobotFrame")
    rf.field.add(
        name="timestamp",
        number=1,
        type=F.TYPE_MESSAGE,
        type_name=".csdw.test.Time",
        label=F.LABEL_OPTIONAL,
    )
    rf.field.add(name="name", number=2, type=F.TYPE_STRING, label=F.LABEL_REPEATED)
    rf.field.add(name="action", number=3, type=F.TYPE_DOUBLE, label=F.LABEL_REPEATED)
    rf.field.add(name="observation_state", number=4, type=F.TYPE_DOUBLE, label=F.LABEL_REPEATED)
    i32 = fdp.message_type.add(name="Int32")
    i32.field.add(name="data", number=1, type=F.TYPE_INT32, label=F.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    fd = pool.Add(fdp)
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(fdp)
    out = {
        n: GetMessageClass(fd.message_types_by_name[n])
        for n in ("JointState", "Int32", "RobotFrame")
    }
    out["_fds"] = fds.SerializeToString()
    return out


_JSON_SCHEMAS = {
    "joint": {
        "type": "object",
        "properties": {
            "header": {"type": "object"},
            "name": {"type": "array", "items": {"type": "string"}},
            "position": {"type": "array", "items": {"type": "number"}},
        },
    },
    "int32": {"type": "object", "properties": {"data": {"type": "integer"}}},
    "poses": {"type": "object", "properties": {"poses": {"type": "array"}}},
    "frame": {"type": "object"},
    "multiarray": {"type": "object"},
    "trajectory": {"type": "object"},
}


def write_synthetic_mcap(
    path: str | Path,
    streams: list[SynthStream],
    *,
    encoding: Encoding = "cdr",
    metadata: dict[str, dict[str, str]] | None = None,
    chunk_size: int = 1024 * 1024,
    compression: CompressionType = CompressionType.ZSTD,
) -> Path:
    """Write ``streams`` into one MCAP file in the given encoding and return its path."""
    path = Path(path)
    with open(path, "wb") as f:
        if encoding == "cdr":
            from mcap_ros2.writer import Writer as Ros2Writer

            w = Ros2Writer(f, chunk_size=chunk_size, compression=compression)
            defs = {
                "joint": JOINT_STATE,
                "int32": INT32,
                "poses": POSE_ARRAY,
                "image": COMPRESSED_IMAGE,
                "frame": ROBOT_FRAME,
                "multiarray": FLOAT64_MULTIARRAY,
                "trajectory": JOINT_TRAJECTORY,
            }
            schemas = {}
            for s in streams:
                if s.kind not in schemas:
                    schemas[s.kind] = w.register_msgdef(*defs[s.kind])
            for name, data in (metadata or {}).items():
                w._writer.add_metadata(name, data)
            for t, k, i in _ordered(streams):
                s = streams[k]
                w.write_message(
                    s.topic, schemas[s.kind], _ros_dict(s, i), log_time=t, publish_time=t
                )
            w.finish()
            return path
        w = McapWriter(f, chunk_size=chunk_size, compression=compression)
        w.start(profile="", library="csdw synthetic")
        for name, data in (metadata or {}).items():
            w.add_metadata(name, data)
        channels = {}
        if encoding == "json":
            for s in streams:
                if s.kind == "image":
                    raise ValueError("the JSON writer carries no images")
                sid = w.register_schema(
                    name=f"csdw.{s.kind}",
                    encoding="jsonschema",
                    data=json.dumps(_JSON_SCHEMAS[s.kind]).encode(),
                )
                channels[s.topic] = w.register_channel(s.topic, "json", sid)
            for t, k, i in _ordered(streams):
                s = streams[k]
                d = _ros_dict(s, i, s.stamp_style)
                w.add_message(
                    channels[s.topic], log_time=t, data=json.dumps(d).encode(), publish_time=t
                )
        elif encoding == "protobuf":
            classes = protobuf_classes()
            for s in streams:
                if s.kind not in ("joint", "int32", "frame"):
                    raise ValueError("the protobuf writer carries joint, frame and int32 streams")
                name = {"joint": "JointState", "int32": "Int32", "frame": "RobotFrame"}[s.kind]
                name = f"csdw.test.{name}"
                sid = w.register_schema(name=name, encoding="protobuf", data=classes["_fds"])
                channels[s.topic] = w.register_channel(s.topic, "protobuf", sid)
            for t, k, i in _ordered(streams):
                s = streams[k]
                if s.kind in ("joint", "frame"):
                    st = int(s.times_ns[i] if s.stamps_ns is None else s.stamps_ns[i])
                    if s.kind == "joint":
                        msg = classes["JointState"](
                            name=list(s.names or []), position=[float(x) for x in s.values[i]]
                        )
                    else:
                        assert s.state_values is not None
                        msg = classes["RobotFrame"](
                            name=list(s.names or []),
                            action=[float(x) for x in s.values[i]],
                            observation_state=[float(x) for x in s.state_values[i]],
                        )
                    msg.timestamp.seconds = st // 1_000_000_000
                    msg.timestamp.nanos = st % 1_000_000_000
                else:
                    msg = classes["Int32"](data=int(s.values[i][0]))
                w.add_message(
                    channels[s.topic], log_time=t, data=msg.SerializeToString(), publish_time=t
                )
        else:
            raise ValueError(f"unknown encoding {encoding!r}")
        w.finish()
    return path


def arm_joint_names(arm: str) -> list[str]:
    """The benchmark robot's 7 channel names of one arm (``left_waist`` .. ``left_gripper``)."""
    j = ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper"]
    return [f"{arm}_{n}" for n in j]


def smooth_signal(n: int, d: int, rng: np.random.Generator, scale: float = 0.5) -> np.ndarray:
    """``(n, d)`` smooth, non-periodic joint trajectories (filtered random walk)."""
    steps = rng.normal(0.0, 1.0, size=(n, d))
    kernel = np.hanning(15)
    kernel /= kernel.sum()
    walk = np.cumsum(steps, axis=0) * 0.05
    out = np.stack([np.convolve(walk[:, j], kernel, mode="same") for j in range(d)], axis=1)
    return scale * out


def teleop_streams(
    duration_s: float,
    *,
    cmd_hz: int = 30,
    state_hz: int = 100,
    lag_s: float = 0.1,
    seed: int = 0,
    with_env: bool = True,
    with_phase: bool = True,
    image_shape: tuple[int, int] | None = None,
    image_hz: int = 10,
    t0_ns: int = 1_700_000_000_000_000_000,
) -> list[SynthStream]:
    """A bimanual recording shaped like ``csdw simulate``'s: commands, lagged states, poses, phase."""
    rng = np.random.default_rng(seed)
    n_cmd = max(int(duration_s * cmd_hz), 2)
    t_cmd = t0_ns + (np.arange(n_cmd) * 1_000_000_000) // cmd_hz
    u = smooth_signal(n_cmd, 14, rng)
    n_st = max(int(duration_s * state_hz), 2)
    t_st = t0_ns + (np.arange(n_st) * 1_000_000_000) // state_hz + rng.integers(0, 2_000_000, n_st)
    t_st = np.maximum.accumulate(t_st) + np.arange(n_st)  # keep strictly increasing
    # state follows the command with a lag (first-order catch-up of the held command)
    held = u[
        np.clip(np.searchsorted(t_cmd, t_st - int(lag_s * 1e9), side="right") - 1, 0, n_cmd - 1)
    ]
    s = held + rng.normal(0, 1e-4, held.shape)
    out = []
    for a, arm in enumerate(("left", "right")):
        cols = slice(7 * a, 7 * a + 7)
        out.append(
            SynthStream(f"/{arm}/joint_command", "joint", t_cmd, u[:, cols], arm_joint_names(arm))
        )
        out.append(
            SynthStream(f"/{arm}/joint_states", "joint", t_st, s[:, cols], arm_joint_names(arm))
        )
    if with_env:
        poses = np.zeros((n_cmd, 14))
        poses[:, 0:3] = u[:, 0:3] * 0.1
        poses[:, 3] = 1.0
        poses[:, 7:10] = 0.3
        poses[:, 10] = 1.0
        out.append(SynthStream("/objects/poses", "poses", t_cmd, poses))
    if with_phase:
        phase = (np.arange(n_cmd) * 5 // n_cmd)[:, None]
        out.append(SynthStream("/gt/phase", "int32", t_cmd, phase))
    if image_shape is not None:
        n_img = max(int(duration_s * image_hz), 2)
        t_img = t0_ns + (np.arange(n_img) * 1_000_000_000) // image_hz
        h, w = image_shape
        imgs = np.zeros((n_img, h, w, 3), dtype=np.uint8)
        for i in range(n_img):
            imgs[i, :, :, 0] = i % 256
            imgs[i, i % h, :, 1] = 255
        out.append(SynthStream("/camera/top/image/compressed", "image", t_img, imgs))
    return out


def teleop_topic_map(
    *, with_env: bool = True, with_phase: bool = True, with_images: bool = False
) -> dict:
    """The topic-map mapping (as ``topics.yaml`` would hold it) for :func:`teleop_streams`."""
    m: dict[str, Any] = {
        "time_source": "log_time",
        "command": [
            {
                "topic": f"/{a}/joint_command",
                "field": "position",
                "names_field": "name",
                "joints": arm_joint_names(a),
            }
            for a in ("left", "right")
        ],
        "state": [
            {
                "topic": f"/{a}/joint_states",
                "field": "position",
                "names_field": "name",
                "joints": arm_joint_names(a),
            }
            for a in ("left", "right")
        ],
        "grippers": ["left_gripper", "right_gripper"],
        "split": None,
    }
    if with_env:
        m["environment_state"] = [{"topic": "/objects/poses", "field": "poses"}]
    if with_phase:
        m["extras"] = {"gt_phase": {"topic": "/gt/phase", "field": "data", "dtype": "int64"}}
    if with_images:
        m["images"] = {"top": {"topic": "/camera/top/image/compressed"}}
    return m
