"""Write episodes as a LeRobot v3 dataset with lerobot's own writer.

The dataset-port pattern of LeRobot (``examples/port_datasets``): a features
dict, then ``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` /
``finalize``. The features are fixed by the first episode; a later episode with
other shapes or names is rejected (``shape_mismatch``). The caller writes into
a temporary root given by :func:`csdw_core.ingest.staging.ingest_output`, so a failed
ingest leaves nothing behind.

``meta/csdw_ingest.json`` records the source files (name, SHA-256), the topic map
(or channel map) and the ingest report.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from csdw_core.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES_PREFIX, OBS_STATE
from csdw_core.ingest import errors as E
from csdw_core.ingest.errors import McapIngestError
from csdw_core.ingest.report import IngestReport

INGEST_META = "meta/csdw_ingest.json"
"""Where the ingest metadata lives inside the dataset root."""
FORMAT = "csdw_ingest/1"

_DTYPES = {
    "float32": np.float32,
    "float64": np.float64,
    "int64": np.int64,
    "int32": np.int32,
    "bool": np.bool_,
}


def vector_feature(names: list[str], dtype: str = "float32") -> dict[str, Any]:
    """A LeRobot feature entry for a ``(D,)`` vector with channel names."""
    return {"dtype": dtype, "shape": (len(names),), "names": list(names)}


def image_feature(shape: tuple[int, ...], use_videos: bool) -> dict[str, Any]:
    """A LeRobot feature entry for an ``(H, W, 3)`` camera stream."""
    return {
        "dtype": "video" if use_videos else "image",
        "shape": tuple(int(s) for s in shape),
        "names": ["height", "width", "channels"],
    }


@contextlib.contextmanager
def _no_image_embedding(features: dict[str, dict[str, Any]] | None) -> Iterator[None]:
    """Skip lerobot's per-row image embedding while saving an episode that has no image feature.

    lerobot 0.6.1's ``save_episode`` always runs ``io_utils.embed_images``, a
    row-by-row ``datasets.map`` (about 2 ms per frame here) that only changes
    ``image`` columns; without one it returns the same table. Skipping it there
    makes the writer ~5x faster and the parquet identical. Scoped to the call,
    restored afterwards; datasets with image features keep the original path.
    """
    if features is None or any(f["dtype"] == "image" for f in features.values()):
        yield
        return
    from lerobot.datasets import dataset_writer

    original = dataset_writer.embed_images
    dataset_writer.embed_images = lambda dataset: dataset
    try:
        yield
    finally:
        dataset_writer.embed_images = original


class DatasetSink:
    """Lazily created LeRobot dataset: features come from the first episode written.

    Args:
        root: the (not yet existing) dataset root, normally ``ingest_output``'s temp path.
        fps: frames per second of the grid.
        use_videos: store cameras as MP4 videos (else PNG images).
        robot_type: stored in ``info.json``.
    """

    def __init__(
        self, root: Path, fps: int, *, use_videos: bool = False, robot_type: str | None = None
    ) -> None:
        self.root = Path(root)
        self.fps = int(fps)
        self.use_videos = use_videos
        self.robot_type = robot_type
        self.features: dict[str, dict[str, Any]] | None = None
        self.dataset: Any = None
        self.num_episodes = 0
        self.num_frames = 0

    def __enter__(self) -> DatasetSink:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()

    def abort(self) -> None:
        """Close lerobot's writer after a failure, so nothing writes into the root afterwards.

        (lerobot's writer finalizes itself when garbage-collected, which would
        recreate files in a root ``ingest_output`` has already removed.)
        """
        ds, self.dataset = self.dataset, None
        if ds is None:
            return
        try:
            if ds.has_pending_frames():
                ds.clear_episode_buffer()
            ds.finalize()
        except Exception:  # the failure being handled matters more than a close error
            pass

    def check(
        self, features: dict[str, dict[str, Any]], *, file: str | Path, episode: int | None = None
    ) -> None:
        """Raise ``shape_mismatch`` when ``features`` differ from the dataset's."""
        if self.features is None:
            return
        for key in sorted(set(features) | set(self.features)):
            a, b = self.features.get(key), features.get(key)
            if (
                a is None
                or b is None
                or tuple(a["shape"]) != tuple(b["shape"])
                or a["names"] != b["names"]
                or a["dtype"] != b["dtype"]
            ):
                have = None if a is None else (a["dtype"], tuple(a["shape"]))
                got = None if b is None else (b["dtype"], tuple(b["shape"]))
                raise McapIngestError(
                    f"feature {key} is {got} with names "
                    f"{None if b is None else b['names']}, but earlier episodes have {have} "
                    f"with names {None if a is None else a['names']}",
                    kind=E.SHAPE_MISMATCH,
                    file=file,
                    topic=key,
                    episode=episode,
                )

    def _open(self, features: dict[str, dict[str, Any]]) -> None:
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.features = features
        self.dataset = LeRobotDataset.create(
            repo_id=f"local/{self.root.name}",
            fps=self.fps,
            features={k: dict(v) for k, v in features.items()},
            root=self.root,
            robot_type=self.robot_type,
            use_videos=self.use_videos,
            video_backend="pyav",
        )

    def write_episode(
        self,
        features: dict[str, dict[str, Any]],
        frames: Iterable[dict[str, Any]],
        task: str,
        *,
        file: str | Path,
        episode: int | None = None,
    ) -> int:
        """Add every frame, save the episode and return its ``episode_index``.

        ``frames`` yields dicts of feature key -> value (no ``task``). If it raises,
        the partial episode is discarded and the error propagates.
        """
        self.check(features, file=file, episode=episode)
        if self.dataset is None:
            self._open(features)
        ds = self.dataset
        n = 0
        try:
            for frame in frames:
                frame["task"] = task
                ds.add_frame(frame)
                n += 1
            if n == 0:
                raise McapIngestError(
                    "empty episode: no frames", kind=E.EMPTY_EPISODE, file=file, episode=episode
                )
            with _no_image_embedding(self.features):
                ds.save_episode(parallel_encoding=False)
        except BaseException:
            # lerobot's buffer cleanup can fail after a failed write (after ENOSPC it
            # raises KeyError('size')); that must not replace the error being raised.
            with contextlib.suppress(Exception):
                if ds.has_pending_frames():
                    ds.clear_episode_buffer()
            raise
        index = self.num_episodes
        self.num_episodes += 1
        self.num_frames += n
        return index

    def finalize(self, meta: dict[str, Any], report: IngestReport) -> None:
        """Close lerobot's writer and write ``meta/csdw_ingest.json``."""
        if self.dataset is None:
            raise McapIngestError("no episode was written", kind=E.EMPTY_EPISODE, file=self.root)
        self.dataset.finalize()
        _order_stats(self.root)
        body = {"format": FORMAT, **meta, "report": report.model_dump(mode="json")}
        (self.root / INGEST_META).write_text(json.dumps(body, indent=2))


def _order_stats(root: Path) -> None:
    """Rewrite ``meta/stats.json`` with its features in ``info.json`` order.

    lerobot 0.6 aggregates the per-episode stats through a set, so the top-level
    key order of ``stats.json`` changes from run to run (same content). Ordering
    the keys as the features of ``info.json`` (then any others, sorted) makes two
    ingests of the same input byte-identical; the values and the serializer
    (lerobot's ``write_json``) are unchanged.
    """
    from lerobot.utils.io_utils import write_json

    path = root / "meta" / "stats.json"
    if not path.is_file():
        return
    stats = json.loads(path.read_text())
    order = list(json.loads((root / "meta" / "info.json").read_text()).get("features", {}))
    keys = [k for k in order if k in stats] + sorted(k for k in stats if k not in order)
    write_json({k: stats[k] for k in keys}, path)


def episode_features(
    action_names: list[str],
    state_names: list[str],
    env_names: list[str] | None = None,
    extras: dict[str, tuple[str, int, list[str] | None]] | None = None,
    images: dict[str, tuple[int, ...]] | None = None,
    *,
    use_videos: bool = False,
) -> dict[str, dict[str, Any]]:
    """The LeRobot features dict of an episode.

    Args:
        action_names: ``(D_u,)`` command channel names -> ``action``.
        state_names: ``(D_s,)`` state channel names -> ``observation.state``.
        env_names: ``(D_e,)`` -> ``observation.environment_state`` when given.
        extras: name -> (dtype, width, names).
        images: camera -> ``(H, W, 3)``.
    """
    feats: dict[str, dict[str, Any]] = {
        ACTION: vector_feature(action_names),
        OBS_STATE: vector_feature(state_names),
    }
    if env_names is not None:
        feats[OBS_ENV_STATE] = vector_feature(env_names)
    for name, (dtype, width, names) in (extras or {}).items():
        feats[name] = {"dtype": dtype, "shape": (int(width),), "names": names}
    for cam, shape in (images or {}).items():
        feats[OBS_IMAGES_PREFIX + cam] = image_feature(shape, use_videos)
    return feats


def iter_frames(
    arrays: dict[str, np.ndarray],
    dtypes: dict[str, str],
    images: Iterator[dict[str, np.ndarray]] | None = None,
) -> Iterator[dict[str, Any]]:
    """Frame dicts from ``(T, D)`` arrays (cast to their feature dtype) and a per-frame image iterator."""
    cast = {k: np.ascontiguousarray(v, dtype=_DTYPES[dtypes[k]]) for k, v in arrays.items()}
    n = len(next(iter(cast.values())))
    for t in range(n):
        frame = {k: v[t] for k, v in cast.items()}
        if images is not None:
            try:
                imgs = next(images)
            except StopIteration:
                raise RuntimeError(f"image stream ended at frame {t} of {n}") from None
            for cam, img in imgs.items():
                frame[OBS_IMAGES_PREFIX + cam] = img
        yield frame
