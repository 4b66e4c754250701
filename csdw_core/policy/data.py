"""Training examples of one supervision setting: observation at frame t, chunk targets t..t+H-1.

For a setting of the registry :mod:`csdw_core.settings` (the paper's four below) the targets are

=========  =============================================  ==================
setting    chunk targets (``action`` in the batch)         target weight
=========  =============================================  ==================
state      ``action.state``  (future measured positions)   1
command    ``action.command`` (recorded commands)          1
hybrid     ``action.hybrid``  (command above P60, else state) 1
csdw       ``action.command``                              ``w`` of the target's own frame
=========  =============================================  ==================

A chunk starting at row ``i`` (frame ``t`` of episode ``e``) holds the targets of
frames ``t, ..., t+H-1``; targets past the episode end repeat the last frame,
have ``action_is_pad = True`` and weight 0. A target's weight is looked up by its
own frame (``q_bn = t + n``), so the same frame has the same weight in every
chunk that contains it (paper eq. 7). Everything lives in memory as flat
``(N, D)`` arrays; a batch is one vectorised gather.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from csdw_core.constants import (
    ACTION,
    EPISODE_INDEX,
    FRAME_INDEX,
    INDEX,
    OBS_ENV_STATE,
    OBS_STATE,
)
from csdw_core.errors import ConfigError, DatasetError
from csdw_core.io.weights_io import LabelTable
from csdw_core.policy.chunks import chunk_positions, chunk_weights
from csdw_core.policy.modeling import ACTION_IS_PAD, ACTION_WEIGHT, OBS_STATE_DELTA, NormStats
from csdw_core.settings import get_setting

TARGET_INDEX = "target_index"
"""Batch key: ``(B, H)`` global frame index ``q_bn`` of each target (clipped at the episode end)."""


class TrainingSet:
    """In-memory chunked training examples of one setting.

    Args:
        setting: a registered setting (:func:`csdw_core.settings.get_setting`).
        chunk_size: ``H``.
        episode_index, index, frame_index: ``(N,)`` keys of each row (frame), rows
            grouped by episode and in frame order.
        observations: feature key -> ``(N, D)`` (or ``(N, 3, h, w)`` uint8 images).
        targets: ``(N, D_u)`` the setting's per-frame targets.
        weight: ``(N,)`` per-frame weights (all 1 except for ``csdw``).
    """

    def __init__(
        self,
        *,
        setting: str,
        chunk_size: int,
        episode_index: np.ndarray,
        index: np.ndarray,
        frame_index: np.ndarray,
        observations: dict[str, np.ndarray],
        targets: np.ndarray,
        weight: np.ndarray,
    ) -> None:
        get_setting(setting)
        self.setting = setting
        self.chunk_size = int(chunk_size)
        self.episode_index = np.asarray(episode_index, dtype=np.int64)
        self.index = np.asarray(index, dtype=np.int64)
        self.frame_index = np.asarray(frame_index, dtype=np.int64)
        n = len(self.index)
        if n == 0:
            raise DatasetError("the training split holds no frames", field=EPISODE_INDEX)
        self.targets = np.asarray(targets, dtype=np.float32)
        self.weight = np.asarray(weight, dtype=np.float32)
        self.observations = {k: np.asarray(v) for k, v in observations.items()}
        for name, arr in [
            ("targets", self.targets),
            ("weight", self.weight),
            *list(self.observations.items()),
        ]:
            if len(arr) != n:
                raise DatasetError(f"{name} has {len(arr)} rows, expected {n}", field=name)
        # last row of each row's episode (rows of an episode are contiguous)
        starts = np.flatnonzero(np.r_[True, self.episode_index[1:] != self.episode_index[:-1]])
        ends = np.r_[starts[1:], n] - 1
        if len(np.unique(self.episode_index[starts])) != len(starts):
            raise DatasetError("rows of an episode must be contiguous", field=EPISODE_INDEX)
        self.episode_end = np.repeat(ends, np.diff(np.r_[starts, n]))
        if OBS_STATE in self.observations and OBS_STATE_DELTA not in self.observations:
            self.observations[OBS_STATE_DELTA] = state_deltas(self.observations[OBS_STATE], starts)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def episodes(self) -> list[int]:
        return sorted(set(self.episode_index.tolist()))

    @property
    def action_dim(self) -> int:
        return int(self.targets.shape[1])

    def norm_stats(self, std_floor: float = 1e-3) -> NormStats:
        """Mean/std of every vector observation and of the targets over this (training) split."""
        arrays = {k: v for k, v in self.observations.items() if v.ndim == 2}
        arrays[ACTION] = self.targets
        return NormStats.compute(arrays, std_floor=std_floor)

    def chunk_rows(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows of the chunk targets ``(B, H)`` (clipped at the episode end) and ``is_pad (B, H)``."""
        rows = np.asarray(rows, dtype=np.int64)
        return chunk_positions(rows, self.episode_end[rows], self.chunk_size)

    def get_batch(self, rows: np.ndarray | Sequence[int]) -> dict[str, torch.Tensor]:
        """The batch for example rows ``(B,)``.

        Returns:
            observations ``(B, D)``, ``action`` ``(B, H, D_u)``, ``action_is_pad`` ``(B, H)``,
            ``action_weight`` ``(B, H)`` (0 on padding), ``index`` ``(B,)``,
            ``target_index`` ``(B, H)``.
        """
        rows = np.asarray(rows, dtype=np.int64)
        r, is_pad = self.chunk_rows(rows)
        batch: dict[str, torch.Tensor] = {}
        for key, arr in self.observations.items():
            x = torch.from_numpy(np.ascontiguousarray(arr[rows]))
            batch[key] = x.float() / 255.0 if x.dtype == torch.uint8 else x.float()
        batch[ACTION] = torch.from_numpy(self.targets[r])
        batch[ACTION_IS_PAD] = torch.from_numpy(is_pad)
        batch[ACTION_WEIGHT] = torch.from_numpy(chunk_weights(self.weight, r, is_pad))
        batch[INDEX] = torch.from_numpy(self.index[rows])
        batch[TARGET_INDEX] = torch.from_numpy(self.index[r])
        return batch


def state_deltas(state: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """``state[t] - state[t-1]`` within each episode, 0 on its first frame.

    Args:
        state: ``(N, D)`` joint positions, rows grouped by episode in frame order.
        starts: ``(E,)`` first row of each episode.

    Returns:
        ``(N, D)`` float32 (the ``observation.state_delta`` the policy may condition on).
    """
    state = np.asarray(state, dtype=np.float32)
    delta = np.zeros_like(state)
    delta[1:] = state[1:] - state[:-1]
    delta[np.asarray(starts, dtype=np.int64)] = 0.0
    return delta


def _label_lookup(
    labels: LabelTable | pd.DataFrame | str | Path, column: str, setting: str
) -> tuple[pd.Index, np.ndarray, Path | None]:
    """``(index, (N, D_u) targets of column, file)`` from a LabelTable, a DataFrame or labels.parquet."""
    file = None
    if isinstance(labels, (str, Path)):
        file = Path(labels)
        if not file.exists():
            raise DatasetError(f"labels file {file} does not exist", file=file)
        from csdw_core.io.weights_io import read_labels

        labels = read_labels(file)
    if isinstance(labels, pd.DataFrame):
        for col in (INDEX, column):
            if col not in labels.columns:
                raise DatasetError(
                    f"labels lack column {col!r} (needed by setting {setting!r})", field=col
                )
        index = labels[INDEX].to_numpy(dtype=np.int64)
        targets = _stack_column(labels, column, file)
    else:
        if column not in labels.targets:
            raise DatasetError(
                f"labels lack target {column!r} (needed by setting {setting!r})",
                file=file,
                field=column,
            )
        index = np.asarray(labels.index, dtype=np.int64)
        targets = np.asarray(labels.targets[column], dtype=np.float32)
    pidx = pd.Index(index)
    if not pidx.is_unique:
        raise DatasetError("labels hold duplicate frame indices", file=file, field=INDEX)
    return pidx, targets, file


def _weight_lookup(weights: pd.DataFrame | str | Path) -> tuple[pd.Series, Path | None]:
    """Frame weight ``w`` keyed by ``index`` from a DataFrame or weights.parquet."""
    file = None
    if isinstance(weights, (str, Path)):
        file = Path(weights)
        if not file.exists():
            raise DatasetError(f"weights file {file} does not exist", file=file)
        from csdw_core.io.weights_io import read_weights

        weights = read_weights(file)[0]
    for col in (INDEX, "weight"):
        if col not in weights.columns:
            raise DatasetError(f"weights lack column {col!r}", file=file, field=col)
    series = pd.Series(
        weights["weight"].to_numpy(dtype=np.float64), index=weights[INDEX].to_numpy(dtype=np.int64)
    )
    if not series.index.is_unique:
        raise DatasetError("weights hold duplicate frame indices", file=file, field=INDEX)
    return series, file


def _stack_column(frame: pd.DataFrame, column: str, file: Path | None) -> np.ndarray:
    values = frame[column].to_numpy()
    if len(values) and isinstance(values[0], (list, tuple, np.ndarray)):
        try:
            return np.stack([np.asarray(v, dtype=np.float32) for v in values])
        except ValueError as exc:
            raise DatasetError(
                f"rows of {column} differ in length: {exc}", file=file, field=column
            ) from exc
    return np.asarray(values, dtype=np.float32)[:, None]


def build_training_set(
    observations: Iterable[tuple[int, dict[str, np.ndarray]]],
    labels: LabelTable | pd.DataFrame | str | Path,
    weights: pd.DataFrame | str | Path | None,
    setting: str,
    chunk_size: int,
    episodes: Sequence[int] | None = None,
    obs_keys: Sequence[str] = (OBS_STATE, OBS_ENV_STATE),
) -> TrainingSet:
    """Join per-episode observations with the labels (and weights) of ``setting``.

    Args:
        observations: ``(episode_index, {key: (T, D), 'index': (T,), 'frame_index': (T,)})``
            per episode (what :func:`csdw_core.io.lerobot_io.iter_episode_frames` yields).
        labels: labels (:class:`LabelTable`, labels.parquet, or a DataFrame with ``index`` and
            list columns ``action.command``/``action.state``/``action.hybrid``).
        weights: weights table (``index``, ``weight``); required for ``csdw`` only.
        setting: a registered setting (:func:`csdw_core.settings.get_setting`).
        chunk_size: ``H``.
        episodes: the training split (None = every episode yielded).
        obs_keys: observation features to keep when present.
    """
    spec = get_setting(setting)
    column = spec.target
    lab_index, lab_targets, lab_file = _label_lookup(labels, column, setting)
    wt = None
    wt_file = None
    if spec.weighted:
        if weights is None:
            raise ConfigError(
                f"setting {setting!r} needs the weights (weights.parquet)", field="weights"
            )
        wt, wt_file = _weight_lookup(weights)
    wanted = None if episodes is None else set(int(e) for e in episodes)

    cols: dict[str, list[np.ndarray]] = {"ep": [], "index": [], "frame": [], "target": [], "w": []}
    obs: dict[str, list[np.ndarray]] = {}
    for ep, frames in observations:
        ep = int(ep)
        if wanted is not None and ep not in wanted:
            continue
        idx = np.asarray(frames[INDEX], dtype=np.int64).reshape(-1)
        t = len(idx)
        if t == 0:
            raise DatasetError("empty episode", episode=ep, field=INDEX)
        pos = lab_index.get_indexer(idx)
        missing = pos < 0
        if missing.any():
            raise DatasetError(
                f"labels miss {int(missing.sum())} of {t} frames (first index {idx[missing][0]})",
                file=lab_file,
                episode=ep,
                field=column,
            )
        target = lab_targets[pos]
        if not np.isfinite(target).all():
            raise DatasetError("non-finite target values", file=lab_file, episode=ep, field=column)
        if wt is not None:
            w = wt.reindex(idx).to_numpy(dtype=np.float64)
            if not np.isfinite(w).all():
                raise DatasetError(
                    f"weights miss or hold non-finite values for {int((~np.isfinite(w)).sum())} frames",
                    file=wt_file,
                    episode=ep,
                    field="weight",
                )
            if (w < 0).any():
                raise DatasetError("negative weights", file=wt_file, episode=ep, field="weight")
        else:
            w = np.ones(t)
        for key in obs_keys:
            if key not in frames:
                continue
            arr = np.asarray(frames[key])
            if arr.ndim == 1:
                arr = arr[:, None]
            if len(arr) != t:
                raise DatasetError(
                    f"{key} has {len(arr)} frames, index has {t}", episode=ep, field=key
                )
            if arr.dtype != np.uint8 and not np.isfinite(arr).all():
                raise DatasetError("non-finite observation values", episode=ep, field=key)
            obs.setdefault(key, []).append(arr if arr.dtype == np.uint8 else arr.astype(np.float32))
        fi = frames.get(FRAME_INDEX)
        cols["ep"].append(np.full(t, ep, dtype=np.int64))
        cols["index"].append(idx)
        cols["frame"].append(
            np.arange(t) if fi is None else np.asarray(fi, dtype=np.int64).reshape(-1)
        )
        cols["target"].append(target)
        cols["w"].append(w.astype(np.float32))
    if not cols["ep"]:
        raise DatasetError(
            f"no episode of the training split {sorted(wanted or [])} was found",
            field=EPISODE_INDEX,
        )
    if OBS_STATE not in obs:
        raise DatasetError(f"the dataset has no {OBS_STATE}", field=OBS_STATE)
    n_eps = len(cols["ep"])
    for key, parts in obs.items():
        if len(parts) != n_eps:
            raise DatasetError(f"{key} is present in some episodes only", field=key)
    return TrainingSet(
        setting=setting,
        chunk_size=chunk_size,
        episode_index=np.concatenate(cols["ep"]),
        index=np.concatenate(cols["index"]),
        frame_index=np.concatenate(cols["frame"]),
        observations={k: np.concatenate(v) for k, v in obs.items()},
        targets=np.concatenate(cols["target"]),
        weight=np.concatenate(cols["w"]),
    )


def load_training_set(
    dataset_root: str | Path,
    labels: pd.DataFrame | str | Path,
    weights: pd.DataFrame | str | Path | None,
    setting: str,
    chunk_size: int,
    episodes: Sequence[int] | None = None,
    image_keys: Sequence[str] = (),
    image_size: int = 64,
) -> TrainingSet:
    """:func:`build_training_set` over a LeRobot dataset read through ``csdw_core.io.lerobot_io``.

    Camera features in ``image_keys`` (image or video, :mod:`csdw_core.policy.images`) are
    stored as ``(N, 3, image_size, image_size)`` uint8, the same for every setting.
    """
    from csdw_core.io import lerobot_io
    from csdw_core.policy.images import with_camera_frames

    root = Path(dataset_root)
    info = lerobot_io.read_info(root)
    features = set(info.features)
    keys = [OBS_STATE] + [k for k in (OBS_ENV_STATE,) if k in features]
    for key in image_keys:
        if key not in features:
            raise DatasetError(f"the dataset has no image feature {key!r}", file=root, field=key)
    frames = lerobot_io.iter_episode_frames(
        root, keys, episodes=None if episodes is None else list(episodes)
    )
    if image_keys:
        frames = with_camera_frames(root, frames, list(image_keys), image_size)
    return build_training_set(
        frames,
        labels,
        weights,
        setting,
        chunk_size,
        episodes=episodes,
        obs_keys=[*keys, *image_keys],
    )
