"""Dataset-level orchestration of the core: calibrate, score and label a LeRobot dataset.

Plain functions over a dataset root (no Prefect, no MLflow): they pair the
channels (:mod:`csdw_core.channels`), stream the episodes
(:mod:`csdw_core.io.lerobot_io`), call the numerical core
(:mod:`csdw_core.calibration`, :mod:`csdw_core.scoring`, :mod:`csdw_core.labels`)
and return tables; the CLI and the flows write them with
:mod:`csdw_core.io.weights_io`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from csdw_core.calibration import Calibration, calibrate
from csdw_core.channels import ChannelMap, PairedChannels
from csdw_core.config import CsdwConfig
from csdw_core.constants import (
    ACTION,
    ACTION_COMMAND,
    ACTION_HYBRID,
    ACTION_STATE,
    EPISODE_INDEX,
    FRAME_INDEX,
    INDEX,
    OBS_STATE,
    WEIGHT_COLUMNS,
)
from csdw_core.errors import ChannelMapError, DatasetError
from csdw_core.io.lerobot_io import iter_episode_frames, paired_episodes, read_info
from csdw_core.io.weights_io import LabelTable
from csdw_core.labels import build_targets
from csdw_core.progress import progress_bar
from csdw_core.scoring import hybrid_mask, hybrid_threshold, score_episode


def calibrate_dataset(
    root: str | Path,
    cfg: CsdwConfig,
    channel_map: ChannelMap | str | Path | None = None,
    episodes: Sequence[int] | None = None,
    *,
    progress: bool = True,
) -> tuple[Calibration, PairedChannels]:
    """Calibrate the paired channels of a dataset from its training ``episodes`` (default all)."""
    info = read_info(root)
    channels, source = paired_episodes(root, channel_map, episodes)
    n = len(episodes) if episodes is not None else info.num_episodes
    with progress_bar("calibrate", 3 * n, enabled=progress) as advance:
        calib = calibrate(
            source, channels.names, channels.is_gripper, info.fps, cfg, progress=advance
        )
    return calib, channels


def _check_channels(calib: Calibration, channels: PairedChannels, root: Path) -> None:
    if list(calib.names) != list(channels.names):
        raise ChannelMapError(
            f"the calibration's channels {calib.names} are not the dataset's paired channels "
            f"{channels.names}: score with the channel map used to calibrate",
            file=root,
            field="channels",
        )


def score_dataset(
    root: str | Path,
    calib: Calibration,
    cfg: CsdwConfig,
    channel_map: ChannelMap | str | Path | None = None,
    episodes: Sequence[int] | None = None,
    progress: bool = True,
) -> pd.DataFrame:
    """Score every frame of ``episodes`` (default all) and mark the Hybrid frames.

    The Hybrid threshold is ``cfg.hybrid_percentile`` of the scores of the
    calibration's training episodes among those scored (of all scored frames
    when none of them is); ``hybrid = score >= threshold`` (and ``score > 0``
    with ``cfg.hybrid_positive_only``).

    Returns:
        One row per frame, sorted by ``index``: ``index, episode_index,
        frame_index, X, E, r, C_r, C_l, C_e, score, weight, hybrid``.
        ``df.attrs`` holds ``threshold``, ``gamma``, ``percentile`` and
        ``config_hash`` (what :func:`csdw_core.io.weights_io.write_weights` stores).
    """
    root = Path(root)
    info = read_info(root)
    channels, source = paired_episodes(root, channel_map, episodes)
    _check_channels(calib, channels, root)
    n = len(episodes) if episodes is not None else info.num_episodes
    parts: list[dict[str, np.ndarray]] = []
    with progress_bar("score", n, enabled=progress) as advance:
        for ep in source():
            fs = score_episode(ep, calib, cfg)
            t = ep.num_frames
            part = {
                INDEX: np.asarray(ep.index, dtype=np.int64),
                EPISODE_INDEX: np.full(t, ep.episode_index, dtype=np.int64),
                FRAME_INDEX: np.asarray(ep.frame_index, dtype=np.int64),
            }
            for col in WEIGHT_COLUMNS:
                part[col] = np.asarray(getattr(fs, col), dtype=np.float64)
            parts.append(part)
            advance(1)
    table = pd.DataFrame({k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
    table = table.sort_values(INDEX, kind="stable").reset_index(drop=True)
    threshold = mark_hybrid(table, calib, cfg)
    table.attrs.update(
        threshold=float(threshold),
        gamma=float(cfg.gamma),
        percentile=float(cfg.hybrid_percentile),
        config_hash=cfg.config_hash(),
    )
    return table


def mark_hybrid(table: pd.DataFrame, calib: Calibration, cfg: CsdwConfig) -> float:
    """Set ``table["hybrid"]`` in place; return the threshold.

    The threshold is ``cfg.hybrid_percentile`` of the scores of the
    calibration's training episodes in ``table`` (of all its frames when none of
    them is there); ``hybrid = score >= threshold`` (and ``score > 0`` with
    ``cfg.hybrid_positive_only``).
    """
    scores = table["score"].to_numpy(dtype=np.float64)
    train = table[EPISODE_INDEX].isin(set(calib.episodes)).to_numpy()
    threshold = hybrid_threshold([scores[train] if train.any() else scores], cfg.hybrid_percentile)
    table["hybrid"] = hybrid_mask(scores, threshold, positive_only=cfg.hybrid_positive_only)
    return float(threshold)


def label_dataset(
    root: str | Path,
    calib: Calibration,
    cfg: CsdwConfig,
    weights: pd.DataFrame,
    threshold: float,
    channel_map: ChannelMap | str | Path | None = None,
    episodes: Sequence[int] | None = None,
    progress: bool = True,
) -> LabelTable:
    """Targets of the four settings for every frame of ``episodes`` (default: all in ``weights``).

    Args:
        root: the dataset root.
        calib: the calibration (response times ``d_j``, stream ranges).
        cfg: the config (``hybrid_positive_only``).
        weights: ``weights.parquet`` rows (``index``, ``episode_index``, ``score``).
        threshold: the Hybrid threshold stored with the weights.

    Returns:
        A :class:`~csdw_core.io.weights_io.LabelTable` with ``action.command``,
        ``action.state``, ``action.hybrid`` ``(N, D_u)`` and ``hybrid_mask`` ``(N,)``
        (write it with :func:`csdw_core.io.weights_io.write_label_table`).

    Raises:
        DatasetError: the weights do not cover a labelled episode frame by frame.
    """
    root = Path(root)
    info = read_info(root)
    channels, _ = paired_episodes(root, channel_map, episodes)
    _check_channels(calib, channels, root)
    scored = {int(k): g for k, g in weights.groupby(EPISODE_INDEX)}
    eps = sorted(scored) if episodes is None else list(episodes)
    keys: dict[str, list[np.ndarray]] = {INDEX: [], EPISODE_INDEX: [], FRAME_INDEX: []}
    out: dict[str, list[np.ndarray]] = {ACTION_COMMAND: [], ACTION_STATE: [], ACTION_HYBRID: []}
    masks: list[np.ndarray] = []
    with progress_bar("labels", len(eps), enabled=progress) as advance:
        for ep, arrays in iter_episode_frames(info, [ACTION, OBS_STATE], eps):
            rows = scored.get(ep)
            if rows is None or not np.array_equal(np.sort(rows[INDEX].to_numpy()), arrays[INDEX]):
                raise DatasetError(
                    "the weights do not cover this episode frame by frame (score it first)",
                    file=root,
                    episode=ep,
                    field=INDEX,
                )
            score = rows.sort_values(INDEX)["score"].to_numpy(dtype=np.float64)
            tg = build_targets(
                arrays[ACTION],
                arrays[OBS_STATE],
                channels.command_index,
                channels.state_index,
                channels.is_gripper,
                calib,
                score,
                threshold,
                positive_only=cfg.hybrid_positive_only,
                episode=ep,
            )
            keys[INDEX].append(arrays[INDEX])
            keys[EPISODE_INDEX].append(np.full(len(score), ep, dtype=np.int64))
            keys[FRAME_INDEX].append(arrays[FRAME_INDEX])
            out[ACTION_COMMAND].append(tg.command)
            out[ACTION_STATE].append(tg.state)
            out[ACTION_HYBRID].append(tg.hybrid)
            masks.append(tg.hybrid_mask)
            advance(1)
    return LabelTable(
        index=np.concatenate(keys[INDEX]),
        episode_index=np.concatenate(keys[EPISODE_INDEX]),
        frame_index=np.concatenate(keys[FRAME_INDEX]),
        targets={k: np.concatenate(v).astype(np.float32) for k, v in out.items()},
        hybrid_mask=np.concatenate(masks).astype(bool),
        metadata={"threshold": float(threshold), "config_hash": cfg.config_hash()},
    )
