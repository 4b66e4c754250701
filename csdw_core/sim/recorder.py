"""Write demonstrations as raw MCAP logs, as a robot's ROS 2 recorder would.

One file per demonstration (ROS 2 profile, CDR):

=================================  ===============================  =======
topic                              type                             rate
=================================  ===============================  =======
``/left/joint_command``            ``sensor_msgs/msg/JointState``   30 Hz
``/right/joint_command``           ``sensor_msgs/msg/JointState``   30 Hz
``/left/joint_states``             ``sensor_msgs/msg/JointState``   100 Hz
``/right/joint_states``            ``sensor_msgs/msg/JointState``   100 Hz
``/objects/poses``                 ``geometry_msgs/msg/PoseArray``  30 Hz
``/gt/phase``                      ``std_msgs/msg/Int32``           30 Hz
``/camera/top/image/compressed``   ``sensor_msgs/msg/CompressedImage`` 30 Hz (``pixels``)
=================================  ===============================  =======

Header stamps carry the sample time plus clock jitter (states) or the issue
time (commands); log times add a positive transport delay. An MCAP metadata
record ``episode`` holds ``task``, ``task_text``, ``seed`` and ``success``.
``topics.yaml`` beside the files is the ingest topic map
(``csdw_core.ingest.topic_map.TopicMap`` shape of ARCHITECTURE.md).

This is the only simulator module that imports ``mcap``.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml
from mcap_ros2.writer import Writer

from csdw_core.errors import OutputExistsError
from csdw_core.io.atomic import atomic_path, write_text_atomic
from csdw_core.progress import progress_bar
from csdw_core.sim.config import COMMAND_HZ, SimConfig
from csdw_core.sim.env import CHANNELS, SIDES, task_objects
from csdw_core.sim.registry import task_meta
from csdw_core.sim.teleop import Demo, run_demo

_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_SEP = "=" * 80 + "\n"
MSGDEFS = {
    "sensor_msgs/msg/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort\n" + _SEP + _HEADER + _SEP + _TIME
    ),
    "geometry_msgs/msg/PoseArray": (
        "std_msgs/Header header\ngeometry_msgs/Pose[] poses\n"
        + _SEP
        + _HEADER
        + _SEP
        + _TIME
        + _SEP
        + "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
        + _SEP
        + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
        + _SEP
        + "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    ),
    "std_msgs/msg/Int32": "int32 data\n",
    "sensor_msgs/msg/CompressedImage": (
        "std_msgs/Header header\nstring format\nuint8[] data\n" + _SEP + _HEADER + _SEP + _TIME
    ),
}
"""ROS 2 message definitions (with dependencies) written as MCAP schemas."""

EPOCH_NS = 1_700_000_000 * 10**9
"""Start time of episode 0 (ns since the UNIX epoch); each seed starts an hour later."""
STATE_STAMP_JITTER_S = 0.0008
"""Std (s) of the measured-state header stamp jitter."""
TOPICS = {
    "command": {s: f"/{s}/joint_command" for s in SIDES},
    "state": {s: f"/{s}/joint_states" for s in SIDES},
    "poses": "/objects/poses",
    "phase": "/gt/phase",
    "image": "/camera/top/image/compressed",
}


def _stamp(t_ns: int) -> dict:
    return {"sec": int(t_ns // 10**9), "nanosec": int(t_ns % 10**9)}


def _header(t_ns: int, frame: str = "world") -> dict:
    return {"stamp": _stamp(t_ns), "frame_id": frame}


def _joint_names(side: str) -> list[str]:
    return [c for c in CHANNELS if c.startswith(side + "_")]


def topic_map(task: str, pixels: bool = False) -> dict:
    """The ingest topic map of the recorded logs (ARCHITECTURE.md TopicMap shape)."""
    objs = task_objects(task)
    names = [f"{o}.{k}" for o in objs for k in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    tm: dict = {
        "time_source": "log_time",
        "command": [
            {
                "topic": TOPICS["command"][s],
                "field": "position",
                "names_field": "name",
                "joints": _joint_names(s),
            }
            for s in SIDES
        ],
        "state": [
            {
                "topic": TOPICS["state"][s],
                "field": "position",
                "names_field": "name",
                "joints": _joint_names(s),
            }
            for s in SIDES
        ],
        "environment_state": [{"topic": TOPICS["poses"], "field": "poses", "names": names}],
        "extras": {"gt_phase": {"topic": TOPICS["phase"], "field": "data", "dtype": "int64"}},
        "images": {},
        "grippers": ["left_gripper", "right_gripper"],
        "split": None,
    }
    if pixels:
        tm["images"] = {"top": {"topic": TOPICS["image"]}}
    return tm


def write_mcap(demo: Demo, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write one demonstration as an MCAP file (atomically)."""
    path = Path(path)
    rng = np.random.default_rng([demo.seed, 2])
    t0 = EPOCH_NS + int(demo.seed) * 3600 * 10**9
    buf = io.BytesIO()
    w = Writer(buf)
    schemas = {name: w.register_msgdef(name, text) for name, text in MSGDEFS.items()}
    js = schemas["sensor_msgs/msg/JointState"]
    names = {s: _joint_names(s) for s in SIDES}
    cols = {s: [CHANNELS.index(n) for n in names[s]] for s in SIDES}
    messages: list[tuple[int, str, object, dict]] = []
    period_ns = 10**9 // COMMAND_HZ
    for t in range(demo.num_frames):
        stamp = t0 + t * 10**9 // COMMAND_HZ
        for s in SIDES:
            log = stamp + int(rng.uniform(0.2e6, 1.5e6))
            msg = {
                "header": _header(stamp, f"{s}_base"),
                "name": names[s],
                "position": demo.commands[t, cols[s]].tolist(),
                "velocity": [],
                "effort": [],
            }
            messages.append((log, TOPICS["command"][s], js, msg))
        e = demo.env_state[t].reshape(-1, 7)
        poses = [
            {
                "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
                "orientation": {
                    "x": float(p[4]),
                    "y": float(p[5]),
                    "z": float(p[6]),
                    "w": float(p[3]),
                },
            }
            for p in e
        ]
        log = stamp + int(rng.uniform(0.5e6, 2e6))
        messages.append(
            (
                log,
                TOPICS["poses"],
                schemas["geometry_msgs/msg/PoseArray"],
                {"header": _header(stamp), "poses": poses},
            )
        )
        messages.append(
            (log, TOPICS["phase"], schemas["std_msgs/msg/Int32"], {"data": int(demo.phases[t])})
        )
        if demo.images is not None:
            import imageio.v3 as iio

            jpeg = iio.imwrite("<bytes>", demo.images[t], extension=".jpg", quality=90)
            messages.append(
                (
                    stamp + int(rng.uniform(3e6, 8e6)),
                    TOPICS["image"],
                    schemas["sensor_msgs/msg/CompressedImage"],
                    {"header": _header(stamp, "top"), "format": "jpeg", "data": bytes(jpeg)},
                )
            )
    t_end = t0 + demo.num_frames * period_ns
    for ts, q in zip(demo.state_times, demo.state_samples, strict=True):
        true_ns = t0 + round(ts * 1e9)
        if true_ns >= t_end:
            break
        stamp = true_ns + int(rng.normal(0.0, STATE_STAMP_JITTER_S * 1e9))
        for s in SIDES:
            log = true_ns + int(rng.uniform(0.3e6, 2.5e6))
            msg = {
                "header": _header(stamp, f"{s}_base"),
                "name": names[s],
                "position": q[cols[s]].tolist(),
                "velocity": [],
                "effort": [],
            }
            messages.append((log, TOPICS["state"][s], js, msg))
    messages.sort(key=lambda m: m[0])
    seq: dict[str, int] = {}
    for log, topic, schema, msg in messages:
        seq[topic] = seq.get(topic, 0) + 1
        w.write_message(topic, schema, msg, log_time=log, publish_time=log, sequence=seq[topic])
    w.add_metadata(
        "episode",
        {
            "task": demo.task,
            "task_text": task_meta(demo.task).text,
            "seed": str(demo.seed),
            "success": str(bool(demo.success)).lower(),
        },
    )
    w.finish()
    with atomic_path(path, overwrite=overwrite) as tmp:
        tmp.write_bytes(buf.getvalue())
        os.chmod(tmp, 0o644)
    return path


def write_topic_map(
    out: str | Path, task: str, pixels: bool = False, *, overwrite: bool = False
) -> Path:
    """Write ``topics.yaml`` into ``out``; an identical existing file is kept."""
    path = Path(out) / "topics.yaml"
    text = yaml.safe_dump(topic_map(task, pixels), sort_keys=False)
    if path.exists() and path.read_text() == text:
        return path
    return write_text_atomic(path, text, overwrite=overwrite)


def episode_path(out: str | Path, task: str, seed: int) -> Path:
    """Where the demonstration of ``seed`` is written."""
    return Path(out) / f"{task}_{int(seed):06d}.mcap"


def record_episodes(
    task: str,
    seeds: Sequence[int],
    out: str | Path,
    config: SimConfig | None = None,
    *,
    pixels: bool = False,
    overwrite: bool = False,
    resume: bool = False,
    keep_failed: bool = False,
    progress: bool = True,
) -> list[Path]:
    """Record one MCAP per seed with the scripted teleoperator, plus ``topics.yaml``.

    Args:
        task: short task name (or gym id / env name).
        seeds: one demonstration per seed (env and operator seed).
        out: output directory.
        config: simulator config.
        pixels: also record the top camera (``MUJOCO_GL=egl``).
        overwrite: replace existing files.
        resume: keep existing files (written whole, atomically) and record the rest.
        keep_failed: also write demonstrations whose operator missed the final stage.
        progress: show a rich progress bar on stderr.

    Returns:
        The MCAP files of ``seeds`` that exist after the call, in seed order.
    """
    from csdw_core.sim import resolve_task

    task = resolve_task(task)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if not (overwrite or resume):
        existing = [
            episode_path(out, task, s) for s in seeds if episode_path(out, task, s).exists()
        ]
        if existing:
            raise OutputExistsError(
                f"{len(existing)} episode file(s) already exist in {out}; pass --overwrite or --resume",
                file=existing[0],
            )
    write_topic_map(out, task, pixels, overwrite=overwrite or resume)
    files = []
    ok = failed = 0
    with progress_bar(f"simulate {task}", len(seeds), enabled=progress) as advance:
        for seed in seeds:
            path = episode_path(out, task, seed)
            if resume and path.exists():
                files.append(path)
            else:
                demo = run_demo(task, int(seed), config, pixels=pixels)
                if demo.success:
                    ok += 1
                else:
                    failed += 1
                if demo.success or keep_failed:
                    write_mcap(demo, path, overwrite=overwrite)
                    files.append(path)
            advance(1, status=f"ok {ok} failed {failed}")
    return files
