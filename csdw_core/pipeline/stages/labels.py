"""Stage ``labels``: the Command, State and Hybrid targets of every frame (DESIGN 3.4)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np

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
)
from csdw_core.errors import DatasetError
from csdw_core.pipeline.stages.base import StageParams, StageResult

NAME = "labels"
CODE = (
    "config.py",
    "channels.py",
    "calibration_model.py",
    "labels.py",
    "io",
    "pipeline/stages/labels.py",
)
RESUMABLE = False
FILE = "labels.parquet"


class Params(StageParams):
    dataset: Path
    """LeRobot dataset root."""
    calibration: Path
    """``calibration.json`` (response times ``d_j``, stream ranges)."""
    weights: Path
    """``weights.parquet`` (scores and the Hybrid threshold)."""
    scoring: CsdwConfig = CsdwConfig()
    """Scoring config (``hybrid_positive_only``)."""
    channel_map: Path | None = None
    """Channel map used to calibrate."""
    episodes: tuple[int, ...] | None = None
    """Episodes to label (None: every episode in the weights)."""


class Result(StageResult):
    ARTIFACTS: ClassVar[tuple[str, ...]] = ("labels",)

    labels: Path
    """``labels.parquet``."""
    frames: int
    hybrid_fraction: float
    """Fraction of frames with Command targets in the Hybrid setting."""
    state_command_rmse: float
    """RMS difference of the State and Command targets (units of the commands)."""


def label(params: Params) -> str:
    return params.weights.parent.name


def run(params: Params, out: Path) -> Result:
    """Build every target; write ``out/labels.parquet``."""
    from csdw_core.calibration_model import check_calibration_applies
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.lerobot_io import iter_episode_frames, paired_episodes, read_info
    from csdw_core.io.weights_io import LabelTable, read_weights, write_label_table
    from csdw_core.labels import build_targets
    from csdw_core.progress import progress_bar

    root = Path(params.dataset)
    calib = load_calibration(params.calibration)
    weights, meta = read_weights(params.weights)
    if "threshold" not in meta:
        raise DatasetError(
            "weights metadata lacks csdw.threshold", file=params.weights, field="csdw.threshold"
        )
    threshold = float(meta["threshold"])
    info = read_info(root)
    episodes = None if params.episodes is None else list(params.episodes)
    channels, _ = paired_episodes(root, params.channel_map, episodes)
    check_calibration_applies(calib, channels.names, info.fps, file=root)
    scored = {int(k): g for k, g in weights.groupby(EPISODE_INDEX)}
    eps = sorted(scored) if episodes is None else episodes
    keys: dict[str, list[np.ndarray]] = {INDEX: [], EPISODE_INDEX: [], FRAME_INDEX: []}
    out_t: dict[str, list[np.ndarray]] = {ACTION_COMMAND: [], ACTION_STATE: [], ACTION_HYBRID: []}
    masks: list[np.ndarray] = []
    with progress_bar("labels", len(eps), enabled=params.progress) as advance:
        for ep, arrays in iter_episode_frames(info, [ACTION, OBS_STATE], eps):
            rows = scored.get(ep)
            if rows is None or not np.array_equal(np.sort(rows[INDEX].to_numpy()), arrays[INDEX]):
                raise DatasetError(
                    "the weights do not cover this episode frame by frame (score it first)",
                    file=params.weights,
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
                positive_only=params.scoring.hybrid_positive_only,
                episode=ep,
            )
            keys[INDEX].append(arrays[INDEX])
            keys[EPISODE_INDEX].append(np.full(len(score), ep, dtype=np.int64))
            keys[FRAME_INDEX].append(arrays[FRAME_INDEX])
            out_t[ACTION_COMMAND].append(tg.command)
            out_t[ACTION_STATE].append(tg.state)
            out_t[ACTION_HYBRID].append(tg.hybrid)
            masks.append(tg.hybrid_mask)
            advance(1)
    table = LabelTable(
        index=np.concatenate(keys[INDEX]),
        episode_index=np.concatenate(keys[EPISODE_INDEX]),
        frame_index=np.concatenate(keys[FRAME_INDEX]),
        targets={k: np.concatenate(v).astype(np.float32) for k, v in out_t.items()},
        hybrid_mask=np.concatenate(masks).astype(bool),
        metadata={"threshold": threshold, "config_hash": params.scoring.config_hash()},
    )
    path = out / FILE
    write_label_table(path, table)
    state, command = table.targets[ACTION_STATE], table.targets[ACTION_COMMAND]
    return Result(
        labels=path,
        frames=len(table.index),
        hybrid_fraction=float(np.mean(table.hybrid_mask)),
        state_command_rmse=float(np.sqrt(np.mean((state - command) ** 2))),
    )
