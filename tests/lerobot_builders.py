"""Shared test fixtures: tiny LeRobot datasets built by the tests themselves.

``make_lerobot_dataset(root, episodes, fps, names)`` writes a LeRobot dataset
from per-episode arrays: codebase v3.0 through lerobot's own writer
(``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize``),
or the v2.1 layout (one parquet file per episode, ``meta/*.jsonl``) written
directly, since lerobot 0.6 no longer writes v2.1. Import it with ``from lerobot_builders import make_lerobot_dataset`` (``tests/``
is on pytest's ``pythonpath``) or use the ``lerobot_dataset`` fixture.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

_RESERVED = ("index", "frame_index", "episode_index", "timestamp", "task_index", "task")


def _features(
    episodes: Sequence[Mapping[str, np.ndarray]], names: Mapping[str, Any] | None
) -> dict[str, dict]:
    names = dict(names or {})
    features = {}
    for key, arr in episodes[0].items():
        if key in _RESERVED:
            continue
        arr = np.asarray(arr)
        dim = 1 if arr.ndim == 1 else int(arr.shape[1])
        dtype = "int64" if np.issubdtype(arr.dtype, np.integer) else "float32"
        ft_names = names.get(key, [f"joint_{i}" for i in range(dim)])
        features[key] = {"dtype": dtype, "shape": (dim,), "names": ft_names}
    return features


def _as_2d(arr: np.ndarray) -> np.ndarray:
    arr = np.asarray(arr)
    return arr[:, None] if arr.ndim == 1 else arr


def make_lerobot_dataset(
    root: str | Path,
    episodes: Sequence[Mapping[str, np.ndarray]],
    fps: int = 30,
    names: Mapping[str, Any] | None = None,
    *,
    version: str = "v3.0",
    task: str = "test task",
) -> Path:
    """Write a LeRobot dataset at ``root`` (which must not exist) and return it.

    Args:
        root: where to write the dataset.
        episodes: one dict per episode, feature key -> ``(T, D)`` (or ``(T,)``)
            array; every episode has the same keys and widths. Float arrays are
            stored as float32, integer arrays as int64.
        fps: frames per second.
        names: feature key -> ``names`` as stored in ``info.json`` (flat list,
            nested list or dict); default ``joint_<i>`` (so action and state pair by name).
        version: ``"v3.0"`` (lerobot's writer) or ``"v2.1"`` (legacy layout).
        task: the task text of every frame.
    """
    root = Path(root)
    features = _features(episodes, names)
    if version == "v3.0":
        return _make_v30(root, episodes, fps, features, task)
    if version == "v2.1":
        return _make_v21(root, episodes, fps, features, task)
    raise ValueError(f"version must be v3.0 or v2.1, got {version!r}")


def _make_v30(root, episodes, fps, features, task) -> Path:
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(
        repo_id=f"test/{root.name}", fps=fps, features=features, root=root, use_videos=False
    )
    for ep in episodes:
        arrays = {k: _as_2d(v) for k, v in ep.items() if k in features}
        n = len(next(iter(arrays.values())))
        for t in range(n):
            frame = {
                k: arrays[k][t].astype(
                    np.float32 if features[k]["dtype"] == "float32" else np.int64
                )
                for k in features
            }
            frame["task"] = task
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


def _stats(arr: np.ndarray) -> dict[str, list]:
    arr = np.asarray(arr, dtype=np.float64)
    return {
        "min": arr.min(0).tolist(),
        "max": arr.max(0).tolist(),
        "mean": arr.mean(0).tolist(),
        "std": arr.std(0).tolist(),
        "count": [len(arr)],
    }


def _make_v21(root, episodes, fps, features, task) -> Path:
    import pandas as pd

    root.mkdir(parents=True)
    (root / "meta").mkdir()
    all_features = {
        **{k: {**v, "shape": list(v["shape"])} for k, v in features.items()},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    index = 0
    ep_rows, stat_rows = [], []
    for ep_idx, ep in enumerate(episodes):
        arrays = {k: _as_2d(v) for k, v in ep.items() if k in features}
        n = len(next(iter(arrays.values())))
        cols: dict[str, Any] = {}
        for k, arr in arrays.items():
            dt = np.float32 if features[k]["dtype"] == "float32" else np.int64
            cols[k] = [row.astype(dt) for row in arr]
        cols["timestamp"] = (np.arange(n) / fps).astype(np.float32)
        cols["frame_index"] = np.arange(n, dtype=np.int64)
        cols["episode_index"] = np.full(n, ep_idx, dtype=np.int64)
        cols["index"] = np.arange(index, index + n, dtype=np.int64)
        cols["task_index"] = np.zeros(n, dtype=np.int64)
        path = root / f"data/chunk-000/episode_{ep_idx:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(cols).to_parquet(path, index=False)
        ep_rows.append({"episode_index": ep_idx, "tasks": [task], "length": n})
        stats = {k: _stats(arrays[k]) for k in arrays}
        for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            stats[k] = _stats(np.asarray(cols[k])[:, None])
        stat_rows.append({"episode_index": ep_idx, "stats": stats})
        index += n
    info = {
        "codebase_version": "v2.1",
        "robot_type": None,
        "total_episodes": len(episodes),
        "total_frames": index,
        "total_tasks": 1,
        "total_videos": 0,
        "total_chunks": 1,
        "chunks_size": 1000,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": None,
        "features": all_features,
    }
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    (root / "meta/episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in ep_rows))
    (root / "meta/tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": task}) + "\n")
    (root / "meta/episodes_stats.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in stat_rows)
    )
    return root


def tracking_episode(
    num_frames: int, num_channels: int, *, seed: int = 0, lag: int = 2, noise: float = 1e-3
) -> dict[str, np.ndarray]:
    """One episode where the state follows smooth commands ``lag`` frames late.

    Returns ``{"action": (T, J), "observation.state": (T, J)}`` float arrays.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames + lag)[:, None]
    phase = rng.uniform(0, 2 * np.pi, num_channels)
    freq = rng.uniform(0.02, 0.08, num_channels)
    u = 0.5 + 0.4 * np.sin(freq * t + phase)
    command = u[lag:]  # command[t] = u[t + lag]
    state = u[:num_frames] + rng.normal(
        0.0, noise, (num_frames, num_channels)
    )  # = command[t - lag]
    return {"action": command.astype(np.float64), "observation.state": state}
