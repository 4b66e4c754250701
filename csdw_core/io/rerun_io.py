"""Rerun recordings of one episode: commands, states, CSDW weights and cameras on one timeline.

``csdw view DATASET --weights weights.parquet --episode N --out ep.rrd`` writes an
``.rrd`` file (open it with ``rerun ep.rrd``; no viewer is started here). Every
entity is logged on two timelines, ``frame_index`` (sequence) and ``time``
(the dataset's ``timestamp``, seconds since the episode start); a dataset
ingested from MCAP also gets ``source_time``, the source log's clock (the one
the sidecar MCAP of :mod:`csdw_core.io.sidecar` uses)::

    joints/<channel>/command   Scalars   recorded command u_t of each paired channel
    joints/<channel>/state     Scalars   measured state s_t of the same channel
    csdw/weight                Scalars   w_t = 1 + gamma * score_t
    csdw/score                 Scalars   score_t in [0, 1]
    csdw/terms/<X|E|r|C_r|C_l|C_e>  Scalars   pooled terms and cue profiles
    csdw/hybrid                Scalars   1 where Hybrid takes the command target, else 0
    cameras/<camera>           EncodedImage (PNG/JPEG features) or Image (decoded video)
    csdw/info                  TextDocument (static): dataset, weights, gamma, threshold

Commands and states of a channel share the parent entity, so a time-series view
of ``joints/<channel>`` draws the command-state gap that CSDW scores.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from csdw_core.constants import EPISODE_INDEX, FRAME_INDEX, OBS_IMAGES_PREFIX, TIMESTAMP
from csdw_core.errors import CsdwError, DatasetError, OutputExistsError
from csdw_core.io.atomic import atomic_path, made_by_csdw
from csdw_core.io.sidecar import TERMS, check_weight_values, episode_weight_rows

APPLICATION_ID = "csdw"
TIMELINE_FRAME = "frame_index"
TIMELINE_TIME = "time"
TIMELINE_SOURCE = "source_time"


@dataclass
class RecordingSummary:
    """What :func:`write_episode_recording` logged.

    Attributes:
        path: the ``.rrd`` file.
        episode: the episode index.
        num_frames: frames on the timeline.
        channels: paired channel names (``joints/<name>``).
        cameras: camera names (``cameras/<name>``).
        entities: entity path -> rows logged.
        source_time: whether the ``source_time`` timeline was logged.
    """

    path: Path
    episode: int
    num_frames: int
    channels: list[str]
    cameras: list[str]
    entities: dict[str, int] = field(default_factory=dict)
    source_time: bool = False


def _part(name: str) -> str:
    import rerun as rr

    return rr.escape_entity_path_part(name)


def _source_times(root: Path, episode: int) -> np.ndarray | None:
    """``(T,)`` source-log times of the frames when the dataset came from MCAP with recorded times."""
    from csdw_core.io.sidecar import read_ingest_clocks

    try:
        clock = read_ingest_clocks(root).require([episode])[0]
    except CsdwError:  # not from MCAP, or ingested before start times were recorded
        return None
    return clock.times_ns()


def _camera_features(features: dict[str, dict]) -> dict[str, str]:
    return {
        k.removeprefix(OBS_IMAGES_PREFIX): str(ft["dtype"])
        for k, ft in features.items()
        if k.startswith(OBS_IMAGES_PREFIX) and ft.get("dtype") in ("image", "video")
    }


_MEDIA = {b"\x89PNG\r\n\x1a\n": "image/png", b"\xff\xd8\xff": "image/jpeg"}
_MAGIC = tuple(_MEDIA)


def _media_type(blob: bytes) -> str:
    return next(m for magic, m in _MEDIA.items() if blob.startswith(magic))


def _image_blobs(path: Path, key: str, episode: int, num_frames: int) -> list[bytes]:
    """The encoded image of each frame of ``episode`` (an ``image`` feature stored in the parquet)."""
    import pyarrow as pa

    from csdw_core.io.lerobot_io import episode_rows, read_parquet

    try:
        table = read_parquet(path, [key, EPISODE_INDEX, FRAME_INDEX])
    except (pa.ArrowInvalid, OSError, KeyError) as exc:
        raise DatasetError(f"cannot read camera column: {exc}", file=path, field=key) from exc
    sub = episode_rows(table, episode)
    order = np.argsort(sub.column(FRAME_INDEX).to_numpy(), kind="stable")
    values = sub.column(key).to_pylist()
    blobs = []
    for i in order:
        v = values[int(i)]
        data = v.get("bytes") if isinstance(v, dict) else v
        if not isinstance(data, bytes | bytearray) or not data:
            raise DatasetError(
                f"frame {int(i)} has no embedded image bytes", file=path, episode=episode, field=key
            )
        data = bytes(data)
        if not data.startswith(_MAGIC):
            raise DatasetError(
                f"frame {int(i)} is neither PNG nor JPEG", file=path, episode=episode, field=key
            )
        blobs.append(data)
    if len(blobs) != num_frames:
        raise DatasetError(
            f"{len(blobs)} images for {num_frames} frames", file=path, episode=episode, field=key
        )
    return blobs


def _video_frames(root: Path, keys: list[str], episode: int):
    """Yield ``{key: (H, W, 3) uint8}`` per frame of ``episode``, decoded by lerobot."""
    import os

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    try:
        ds = LeRobotDataset(
            f"local/{root.name}", root=root, episodes=[episode], video_backend="pyav"
        )
    except Exception as exc:  # lerobot raises many kinds on unreadable videos
        raise DatasetError(
            f"lerobot cannot open the dataset's videos: {type(exc).__name__}: {exc}",
            file=root / "videos",
            episode=episode,
        ) from exc
    for i in range(len(ds)):
        item = ds[i]
        out = {}
        for key in keys:
            img = item[key].numpy()  # (C, H, W) float in [0, 1]
            out[key] = np.clip(np.moveaxis(img, 0, -1) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        yield out


def write_episode_recording(
    dataset_root: str | Path,
    weights: str | Path,
    episode: int,
    out: str | Path,
    *,
    channel_map: str | Path | None = None,
    cameras: bool = True,
    overwrite: bool = False,
) -> RecordingSummary:
    """Write one episode's Rerun recording (``.rrd``) atomically.

    Args:
        dataset_root: a LeRobot dataset (v3.0 or v2.1).
        weights: ``weights.parquet`` from ``csdw score`` of that dataset.
        episode: the episode to record.
        out: the ``.rrd`` file.
        channel_map: the channel map that paired commands and states when scoring.
        cameras: also log the camera frames.
        overwrite: replace an existing ``out``.

    Raises:
        DatasetError: the episode is not in the dataset or not in the weights, the
            weights do not fit the episode, or a value is out of range (naming
            file, episode and field).
        OutputExistsError: ``out`` exists and ``overwrite`` is False.
    """
    import rerun as rr

    from csdw_core.io.lerobot_io import iter_episode_frames, paired_episodes, read_info
    from csdw_core.io.weights_io import read_weights

    root, weights, out, episode = Path(dataset_root), Path(weights), Path(out), int(episode)
    if out.exists() and not overwrite:  # before any reading; atomic_path checks again
        raise OutputExistsError(f"{out} already exists; pass --overwrite to replace it", file=out)
    if out.exists() and not made_by_csdw(out):
        raise OutputExistsError(
            f"{out} exists and is not a recording csdw made; --overwrite replaces only csdw's "
            "own outputs, so choose another --out",
            file=out,
        )
    info = read_info(root)
    if episode not in info.episode_lengths:
        raise DatasetError(
            f"episode {episode} is not in the dataset (it has {info.num_episodes} episodes)",
            file=info.root / "meta",
            episode=episode,
            field=EPISODE_INDEX,
        )
    n = info.episode_lengths[episode]
    table, wmeta = read_weights(weights)
    gamma, threshold = float(wmeta["gamma"]), float(wmeta["threshold"])
    rows = episode_weight_rows(table, episode, n, weights)
    check_weight_values(rows, weights, gamma)
    channels, source = paired_episodes(root, channel_map, [episode])
    ep = next(iter(source()))
    _, arrays = next(iter_episode_frames(info, [], [episode]))
    times_s = np.asarray(arrays[TIMESTAMP], dtype=np.float64)
    if times_s.shape != (n,) or not np.isfinite(times_s).all() or (np.diff(times_s) < 0).any():
        raise DatasetError(
            "timestamps are not finite and non-decreasing",
            file=info.episode_files[episode],
            episode=episode,
            field=TIMESTAMP,
        )
    source_ns = _source_times(root, episode)
    cams = _camera_features(info.features) if cameras else {}
    frames = np.arange(n, dtype=np.int64)

    def indexes(sel: np.ndarray | None = None) -> list:
        sel = slice(None) if sel is None else sel
        cols = [
            rr.TimeColumn(TIMELINE_FRAME, sequence=frames[sel]),
            rr.TimeColumn(TIMELINE_TIME, duration=times_s[sel]),
        ]
        if source_ns is not None:
            cols.append(
                rr.TimeColumn(TIMELINE_SOURCE, timestamp=source_ns[sel].astype("datetime64[ns]"))
            )
        return cols

    def set_frame(rec: rr.RecordingStream, k: int) -> None:
        rec.set_time(TIMELINE_FRAME, sequence=int(k))
        rec.set_time(TIMELINE_TIME, duration=float(times_s[k]))
        if source_ns is not None:
            rec.set_time(TIMELINE_SOURCE, timestamp=np.datetime64(int(source_ns[k]), "ns"))

    summary = RecordingSummary(
        path=out,
        episode=episode,
        num_frames=n,
        channels=list(channels.names),
        cameras=sorted(cams),
        source_time=source_ns is not None,
    )
    scalars: dict[str, np.ndarray] = {}
    for j, name in enumerate(channels.names):
        scalars[f"joints/{_part(name)}/command"] = ep.command[:, j]
        scalars[f"joints/{_part(name)}/state"] = ep.state[:, j]
    scalars["csdw/weight"] = rows["weight"].to_numpy(dtype=np.float64)
    scalars["csdw/score"] = rows["score"].to_numpy(dtype=np.float64)
    for term in TERMS:
        scalars[f"csdw/terms/{term}"] = rows[term].to_numpy(dtype=np.float64)
    scalars["csdw/hybrid"] = rows["hybrid"].to_numpy(dtype=bool).astype(np.float64)

    with atomic_path(out, overwrite=overwrite) as tmp:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
        rec.save(tmp)
        try:
            rec.send_recording_name(f"{root.name} episode {episode}")
            if source_ns is not None:
                rec.send_recording_start_time_nanos(int(source_ns[0]))
            info_text = (
                f"dataset: {root.resolve()}\nweights: {weights.resolve()}\nepisode: {episode}\n"
                f"gamma: {gamma:g}\nhybrid threshold: {threshold:g}\n"
                f"config_hash: {wmeta['config_hash']}\n"
                f"w_t = 1 + gamma * clip(C_r/2 + C_l/4 + C_e/4, 0, 1)"
            )
            rec.log("csdw/info", rr.TextDocument(info_text), static=True)
            for name in channels.names:
                for kind in ("command", "state"):
                    rec.log(
                        f"joints/{_part(name)}/{kind}", rr.SeriesLines(names=[kind]), static=True
                    )
            for path, values in scalars.items():
                rec.send_columns(
                    path, indexes=indexes(), columns=rr.Scalars.columns(scalars=values)
                )
                summary.entities[path] = n
            for cam, dtype in sorted(cams.items()):
                if dtype != "image":
                    continue
                key = OBS_IMAGES_PREFIX + cam
                blobs = _image_blobs(info.episode_files[episode], key, episode, n)
                for k, blob in enumerate(blobs):
                    set_frame(rec, k)
                    rec.log(
                        f"cameras/{_part(cam)}",
                        rr.EncodedImage(contents=blob, media_type=_media_type(blob)),
                    )
                summary.entities[f"cameras/{_part(cam)}"] = n
            videos = [OBS_IMAGES_PREFIX + c for c, d in sorted(cams.items()) if d == "video"]
            if videos:
                count = 0
                for k, imgs in enumerate(_video_frames(root, videos, episode)):
                    set_frame(rec, k)
                    for key, img in imgs.items():
                        rec.log(
                            f"cameras/{_part(key.removeprefix(OBS_IMAGES_PREFIX))}", rr.Image(img)
                        )
                    count += 1
                if count != n:
                    raise DatasetError(
                        f"{count} video frames for {n} frames",
                        file=root / "videos",
                        episode=episode,
                        field=videos[0],
                    )
                for key in videos:
                    summary.entities[f"cameras/{_part(key.removeprefix(OBS_IMAGES_PREFIX))}"] = n
            rec.flush()
        finally:
            rec.disconnect()
    return summary


__all__ = [
    "APPLICATION_ID",
    "TIMELINE_FRAME",
    "TIMELINE_SOURCE",
    "TIMELINE_TIME",
    "RecordingSummary",
    "write_episode_recording",
]
