"""Stage ``score``: per-frame CSDW scores of some episodes (DESIGN 3.2-3.3, paper eqs. 1-5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from csdw_core.config import CsdwConfig
from csdw_core.constants import EPISODE_INDEX, FRAME_INDEX, INDEX, WEIGHT_COLUMNS
from csdw_core.pipeline.stages.base import StageParams, StageResult

NAME = "score"
CODE = (
    "config.py",
    "channels.py",
    "calibration_model.py",
    "scoring.py",
    "episodes.py",
    "io",
    "pipeline/stages/score.py",
    "pipeline/stages/_common.py",
)
RESUMABLE = False
FILE = "scores.parquet"


class Params(StageParams):
    dataset: Path
    """LeRobot dataset root."""
    calibration: Path
    """``calibration.json`` of the training episodes."""
    scoring: CsdwConfig = CsdwConfig()
    """Scoring config (the one that calibrated)."""
    channel_map: Path | None = None
    """Channel map used to calibrate."""
    episodes: tuple[int, ...] | None = None
    """Episodes to score (None: every episode)."""


class Result(StageResult):
    scores: Path
    """``scores.parquet``: ``index, episode_index, frame_index, X, E, r, C_r, C_l, C_e,
    score, weight`` (no Hybrid mask yet: its threshold needs every training frame)."""
    frames: int
    """Frames scored."""


def label(params: Params) -> str:
    eps = params.episodes
    return "all episodes" if eps is None else f"episodes {eps[0]}-{eps[-1]}" if eps else "none"


def score_frame(params: Params) -> pd.DataFrame:
    """The scores of ``params.episodes`` as one table sorted by ``index``."""
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.lerobot_io import paired_episodes, read_info
    from csdw_core.pipeline.stages._common import check_channels
    from csdw_core.progress import progress_bar
    from csdw_core.scoring import score_episode

    calib = load_calibration(params.calibration)
    episodes = None if params.episodes is None else list(params.episodes)
    info = read_info(params.dataset)
    channels, source = paired_episodes(params.dataset, params.channel_map, episodes)
    check_channels(calib, channels, Path(params.dataset))
    n = len(episodes) if episodes is not None else info.num_episodes
    parts: list[dict[str, np.ndarray]] = []
    with progress_bar("score", n, enabled=params.progress) as advance:
        for ep in source():
            fs = score_episode(ep, calib, params.scoring)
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
    return table.sort_values(INDEX, kind="stable").reset_index(drop=True)


def run(params: Params, out: Path) -> Result:
    """Score the episodes; write ``out/scores.parquet``."""
    table = score_frame(params)
    path = out / FILE
    table.to_parquet(path, index=False)
    return Result(scores=path, frames=len(table))
