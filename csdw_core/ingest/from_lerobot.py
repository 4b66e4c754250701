"""A leader/follower LeRobot dataset (v2.1 or v3.0) -> a LeRobot v3 dataset (``csdw ingest lerobot``).

The source's command feature (``--command-key``, default ``action``) becomes
``action`` and its measured state (``--state-key``, default
``observation.state``) becomes ``observation.state``, each with its own length
and names; ``observation.environment_state`` and other numeric per-frame
features are carried over. The command/state pairing is checked up front with
:func:`csdw_core.channels.pair_channels` (vectors of different lengths need a
channel map) and stored in ``meta/csdw_ingest.json`` with the source files'
SHA-256. Camera features of the source are not copied (numeric features only):
they are listed in the report (``dropped_features``) and on stdout, and
``cameras="refuse"`` (``--cameras refuse``) makes their presence an error.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Literal

from csdw_core.channels import ChannelMap, pair_channels
from csdw_core.constants import (
    ACTION,
    EPISODE_INDEX,
    FRAME_INDEX,
    INDEX,
    OBS_ENV_STATE,
    OBS_STATE,
    TIMESTAMP,
)
from csdw_core.errors import DatasetError
from csdw_core.ingest.report import ActivityTally, EpisodeEntry, IngestReport, SourceFile
from csdw_core.ingest.staging import ingest_output
from csdw_core.ingest.writer import DatasetSink, iter_frames, vector_feature
from csdw_core.io.configs import load_channel_map
from csdw_core.io.lerobot_io import iter_episode_frames, read_info
from csdw_core.progress import progress_bar

_SKIP = {INDEX, FRAME_INDEX, EPISODE_INDEX, TIMESTAMP, "task_index"}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def ingest_lerobot(
    src_root: str | Path,
    out: str | Path,
    command_key: str = ACTION,
    state_key: str = OBS_STATE,
    channel_map: ChannelMap | str | Path | None = None,
    overwrite: bool = False,
    progress: bool = True,
    cameras: Literal["drop", "refuse"] = "drop",
) -> IngestReport:
    """Re-write a leader/follower LeRobot dataset as a v3 dataset that keeps commands and states.

    Args:
        src_root: the source dataset root (codebase v2.1 or v3.0).
        out: dataset root to create.
        command_key: source feature holding the recorded commands ``(D_u,)``.
        state_key: source feature holding the measured states ``(D_s,)``.
        channel_map: which command coordinate pairs with which state one (a
            :class:`ChannelMap` or its YAML/JSON path); required when the names differ.
        overwrite: replace an existing dataset at ``out``.
        progress: show a rich progress bar on stderr.
        cameras: ``"drop"`` leaves the source's image/video features out (listed in
            the report's ``dropped_features``); ``"refuse"`` raises instead.

    Raises:
        DatasetError: missing source, key or data file, NaN/inf in a frame.
        ChannelMapError: command and state cannot be paired.
        OutputExistsError: ``out`` exists and ``overwrite`` is False.
    """
    started = time.perf_counter()
    info = read_info(src_root)
    for key in (command_key, state_key):
        if key not in info.features:
            raise DatasetError(
                f"the dataset has no feature {key!r}; features: {sorted(info.features)}",
                file=info.info_file,
                field=key,
            )
    cmap = load_channel_map(channel_map) if isinstance(channel_map, str | Path) else channel_map
    channels = pair_channels(
        info.names[command_key],
        info.names[state_key],
        cmap,
        file=channel_map if isinstance(channel_map, str | Path) else info.info_file,
    )
    extra_keys = [
        k
        for k, ft in info.features.items()
        if k not in _SKIP
        and k not in (command_key, state_key)
        and ft.get("dtype") not in ("image", "video", "string")
        and k not in (ACTION, OBS_STATE)
    ]
    camera_keys = [k for k, ft in info.features.items() if ft.get("dtype") in ("image", "video")]
    if camera_keys and cameras == "refuse":
        raise DatasetError(
            f"the source has camera features {camera_keys}, which csdw ingest lerobot does not "
            "copy (numeric features only); pass --cameras drop to ingest without them",
            file=info.info_file,
            field=camera_keys[0],
        )
    out = Path(out)
    fps = round(info.fps)
    report = IngestReport(
        source_kind="lerobot", output=str(out), fps=fps, dropped_features=camera_keys
    )
    data_files = sorted(set(info.episode_files.values()))
    for f in [info.info_file, *data_files]:
        report.sources.append(
            SourceFile(
                name=str(f.relative_to(info.root)),
                path=str(f),
                sha256=_sha256(f) if f.is_file() else None,
                size_bytes=f.stat().st_size if f.is_file() else 0,
            )
        )
    features = {
        ACTION: vector_feature(info.names[command_key]),
        OBS_STATE: vector_feature(info.names[state_key]),
    }
    dtypes = {ACTION: "float32", OBS_STATE: "float32"}
    for k in extra_keys:
        ft = info.features[k]
        dt = "int64" if str(ft.get("dtype", "")).startswith(("int", "uint")) else "float32"
        if ft.get("dtype") == "bool":
            dt = "bool"
        features[k] = {"dtype": dt, "shape": (len(info.names[k]),), "names": ft.get("names")}
        dtypes[k] = dt
    if OBS_ENV_STATE in features:
        features[OBS_ENV_STATE]["names"] = info.names[OBS_ENV_STATE]

    keys = [command_key, state_key, *extra_keys]
    task_keys = ["task_index"] if "task_index" in info.features else []
    with (
        ingest_output(out, overwrite=overwrite) as tmp,
        DatasetSink(tmp, fps) as sink,
        progress_bar(
            f"ingest {Path(src_root).name}, episodes", info.num_episodes, enabled=progress
        ) as bar,
    ):
        tally = ActivityTally(channels.names)
        for ep, arrays in iter_episode_frames(info, keys + task_keys):
            tally.add(*channels.select(arrays[command_key], arrays[state_key]))
            task = "teleoperated demonstration"
            if task_keys:
                ti = int(arrays["task_index"][0, 0])
                task = info.tasks.get(ti, task)
            cols = {ACTION: arrays[command_key], OBS_STATE: arrays[state_key]}
            cols.update({k: arrays[k] for k in extra_keys})
            index = sink.write_episode(
                features,
                iter_frames(cols, dtypes),
                task,
                file=info.episode_files.get(ep),
                episode=ep,
            )
            n = int(arrays[command_key].shape[0])
            report.episodes.append(
                EpisodeEntry(
                    source=f"episode_{ep:06d}",
                    status="kept",
                    episode_index=index,
                    num_frames=n,
                    duration_s=(n - 1) / fps if n else 0.0,
                    task=task,
                )
            )
            bar(1)
        report.inactive_channels = tally.inactive()
        report.seconds = time.perf_counter() - started
        meta = {
            "source_kind": "lerobot",
            "source_root": str(Path(src_root).resolve()),
            "source_codebase_version": info.codebase_version,
            "command_key": command_key,
            "state_key": state_key,
            "sources": [s.model_dump(mode="json") for s in report.sources],
            "channel_map": None if cmap is None else cmap.model_dump(mode="json"),
            "channels": {
                "names": channels.names,
                "command_index": channels.command_index.tolist(),
                "state_index": channels.state_index.tolist(),
                "is_gripper": channels.is_gripper.tolist(),
                "arms": list(channels.arms),
            },
            "grippers": [n for n, g in zip(channels.names, channels.is_gripper, strict=True) if g],
            "fps": fps,
        }
        sink.finalize(meta, report)
    return report
