"""Camera frames for the policy: LeRobot image/video features -> ``(T, 3, S, S)`` uint8 per episode.

One resize rule for training and rollouts (:func:`resize_frames`: bilinear with
antialiasing to ``S x S``, rounded to uint8), so a policy sees the same pixels
from a dataset and from the simulator's renderer. Frames are kept as uint8 in
memory (``3 * S * S`` bytes each: 12 KiB at ``S = 64``); the batch turns them into
floats in [0, 1].

Feature storage (LeRobot codebase v3.0):

* ``dtype: image``: PNG/JPEG bytes in the data parquet files (column ``{bytes, path}``);
  read with pyarrow, one read per file, decoded with Pillow.
* ``dtype: video``: MP4 files shared by several episodes; episode ``e``'s frames start at
  ``videos/<key>/from_timestamp`` of ``meta/episodes``; decoded with lerobot's own
  ``decode_video_frames`` (PyAV backend) at the frames' ``timestamp`` values.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch
import torch.nn.functional as F

from csdw_core.constants import EPISODE_INDEX, FRAME_INDEX, TIMESTAMP
from csdw_core.errors import DatasetError
from csdw_core.io.lerobot_io import episode_rows, read_parquet


def resize_frames(frames: np.ndarray | torch.Tensor, size: int) -> np.ndarray:
    """``(N, H, W, 3)`` (channel-last) or ``(N, 3, H, W)`` frames -> ``(N, 3, size, size)`` uint8.

    uint8 input is read as 0..255, float input as [0, 1]. Bilinear, antialiased.
    """
    x = torch.from_numpy(np.array(frames))  # a copy: decoded buffers may be read-only
    if x.ndim != 4:
        raise ValueError(f"frames must be (N, H, W, 3) or (N, 3, H, W), got {tuple(x.shape)}")
    if x.shape[-1] == 3 and x.shape[1] != 3:
        x = x.permute(0, 3, 1, 2)
    if x.shape[1] != 3:
        raise ValueError(f"frames must have 3 colour channels, got {tuple(x.shape)}")
    x = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
    if x.shape[-2:] != (size, size):
        x = F.interpolate(
            x, size=(size, size), mode="bilinear", align_corners=False, antialias=True
        )
    return (x.clamp(0, 1) * 255.0).round().to(torch.uint8).numpy()


def camera_keys(features: dict[str, dict]) -> list[str]:
    """Keys of a dataset's camera features (``dtype`` image or video)."""
    return [k for k, ft in features.items() if ft.get("dtype") in ("image", "video")]


def _decode_image(value: dict | None, *, file: Path, episode: int, key: str) -> np.ndarray:
    from PIL import Image

    if not value or not value.get("bytes"):
        raise DatasetError("image cell holds no bytes", file=file, episode=episode, field=key)
    try:
        img = Image.open(io.BytesIO(value["bytes"])).convert("RGB")
    except OSError as exc:
        raise DatasetError(
            f"image cannot be decoded: {exc}", file=file, episode=episode, field=key
        ) from exc
    return np.asarray(img)


def _image_frames(path: Path, key: str, ep: int, size: int) -> np.ndarray:
    try:
        table = read_parquet(path, [key, EPISODE_INDEX, FRAME_INDEX])
    except (pa.ArrowInvalid, OSError, KeyError) as exc:
        raise DatasetError(f"cannot read {key}: {exc}", file=path, episode=ep, field=key) from exc
    sub = episode_rows(table, ep)
    order = np.argsort(sub.column(FRAME_INDEX).to_numpy(), kind="stable")
    cells = sub.column(key).to_pylist()
    out = [
        resize_frames(_decode_image(cells[i], file=path, episode=ep, key=key)[None], size)[0]
        for i in order
    ]
    return np.stack(out) if out else np.zeros((0, 3, size, size), np.uint8)


def _video_frames(
    root: Path, meta, key: str, ep: int, timestamps: np.ndarray, fps: float, size: int
) -> np.ndarray:
    from lerobot.datasets.video_utils import decode_video_frames

    path = root / meta.get_video_file_path(ep, key)
    if not path.is_file():
        raise DatasetError("video file is missing", file=path, episode=ep, field=key)
    start = float(meta.episodes[ep][f"videos/{key}/from_timestamp"])
    query = [start + float(t) for t in timestamps]
    try:
        frames = decode_video_frames(path, query, tolerance_s=0.5 / fps, backend="pyav")
    except (AssertionError, RuntimeError, OSError, ValueError) as exc:
        raise DatasetError(
            f"video frames cannot be decoded: {exc}", file=path, episode=ep, field=key
        ) from exc
    return np.concatenate(
        [resize_frames(frames[i : i + 256], size) for i in range(0, len(frames), 256)]
    )


def with_camera_frames(
    root: str | Path,
    frames: Iterable[tuple[int, dict[str, np.ndarray]]],
    keys: Sequence[str],
    size: int,
) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Add each camera's frames ``(T, 3, size, size)`` uint8 to per-episode numeric arrays.

    Args:
        root: a LeRobot v3.0 dataset.
        frames: ``(episode, arrays)`` from :func:`csdw_core.io.lerobot_io.iter_episode_frames`
            (rows in frame order, with ``timestamp``).
        keys: camera feature keys (``observation.images.<cam>``).
        size: ``S``, the policy's ``image_size``.

    Raises:
        DatasetError: a key that is not a camera feature, a v2.1 dataset, a missing or
            undecodable file, a frame count that disagrees with the episode length.
    """
    from csdw_core.io import lerobot_io

    root = Path(root)
    info = lerobot_io.read_info(root)
    for key in keys:
        ft = info.features.get(key)
        if ft is None or ft.get("dtype") not in ("image", "video"):
            raise DatasetError(
                f"{key!r} is not an image or video feature of the dataset; cameras: "
                f"{camera_keys(info.features)}",
                file=info.info_file,
                field=key,
            )
    if keys and info.codebase_version != "v3.0":
        raise DatasetError(
            f"camera features are read from codebase v3.0 datasets only (this one is "
            f"{info.codebase_version}; convert it with lerobot's convert_dataset_v21_to_v30)",
            file=info.info_file,
            field="codebase_version",
        )
    meta = None
    if any(info.features[k]["dtype"] == "video" for k in keys):
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    for ep, arrays in frames:
        n = len(arrays[FRAME_INDEX])
        out = dict(arrays)
        for key in keys:
            if info.features[key]["dtype"] == "image":
                img = _image_frames(info.episode_files[ep], key, ep, size)
            else:
                ts = np.asarray(arrays[TIMESTAMP], dtype=np.float64).reshape(-1)
                img = _video_frames(root, meta, key, ep, ts, info.fps, size)
            if len(img) != n:
                raise DatasetError(
                    f"{key} has {len(img)} frames, the episode {n}", episode=ep, field=key
                )
            out[key] = img
        yield ep, out
