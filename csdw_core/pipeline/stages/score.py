"""Stage ``score``: per-frame CSDW scores of some episodes (DESIGN 3.2-3.3, paper eqs. 1-5)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from csdw_core.config import CsdwConfig
from csdw_core.constants import EPISODE_INDEX, FRAME_INDEX, INDEX, WEIGHT_COLUMNS
from csdw_core.pipeline.stages.base import StageParams, StageResult

if TYPE_CHECKING:
    from csdw_core.episodes import Episode
    from csdw_core.scoring import FrameScores

NAME = "score"
CODE = (
    "config.py",
    "channels.py",
    "calibration_model.py",
    "scoring.py",
    "episodes.py",
    "io",
    "pipeline/stages/score.py",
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


def episode_scores(params: Params) -> Iterator[tuple[Episode, FrameScores]]:
    """Score ``params.episodes`` one by one: ``(episode, scores)`` per scorable episode.

    The calibration must fit the dataset (channels, fps, and the calibrating
    episodes' fingerprint when they are all scored here). Episodes too short to
    score a frame are skipped with a count and a warning.
    """
    import warnings

    from csdw_core.calibration_model import check_calibration_applies
    from csdw_core.episodes import EpisodeFingerprint, ShortEpisodeWarning
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.lerobot_io import paired_episodes, read_info
    from csdw_core.progress import progress_bar
    from csdw_core.scoring import score_episode, short_episode_reason

    calib = load_calibration(params.calibration)
    episodes = None if params.episodes is None else list(params.episodes)
    info = read_info(params.dataset)
    channels, source = paired_episodes(params.dataset, params.channel_map, episodes, min_frames=1)
    check_calibration_applies(calib, channels.names, info.fps, file=params.dataset)
    wanted = set(calib.episodes)
    fingerprint = EpisodeFingerprint()
    n = len(episodes) if episodes is not None else info.num_episodes
    skipped: list[int] = []
    with progress_bar("score", n, enabled=params.progress) as advance:
        for ep in source():
            if ep.episode_index in wanted:
                fingerprint.add(ep)
            reason = short_episode_reason(ep.num_frames, calib, params.scoring)
            if reason is not None:
                skipped.append(ep.episode_index)
            else:
                yield ep, score_episode(ep, calib, params.scoring)
            advance(1)
    if len(fingerprint) == len(wanted) and wanted:  # every calibrating episode was scored
        check_calibration_applies(
            calib,
            channels.names,
            info.fps,
            fingerprint=fingerprint.hexdigest(),
            file=params.dataset,
        )
    if skipped:
        warnings.warn(
            f"{params.dataset}: skipped {len(skipped)} episode(s) too short to score "
            f"(first {skipped[:5]})",
            ShortEpisodeWarning,
            stacklevel=2,
        )


def score_frame(params: Params) -> pd.DataFrame:
    """The scores of ``params.episodes`` as one table sorted by ``index``."""
    parts: list[dict[str, np.ndarray]] = []
    for ep, fs in episode_scores(params):
        t = ep.num_frames
        part = {
            INDEX: np.asarray(ep.index, dtype=np.int64),
            EPISODE_INDEX: np.full(t, ep.episode_index, dtype=np.int64),
            FRAME_INDEX: np.asarray(ep.frame_index, dtype=np.int64),
        }
        for col in WEIGHT_COLUMNS:
            part[col] = np.asarray(getattr(fs, col), dtype=np.float64)
        parts.append(part)
    if not parts:
        from csdw_core.errors import DatasetError

        raise DatasetError("no episode to score", file=params.dataset, field="episodes")
    table = pd.DataFrame({k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
    return table.sort_values(INDEX, kind="stable").reset_index(drop=True)


def stream_weights(params: Params, out: Path, *, overwrite: bool = False) -> Path:
    """Score and write ``weights.parquet`` at ``out`` in row groups as it goes (bounded memory).

    The same rows and Hybrid rule as stages ``score`` + ``weights`` (the threshold
    is the exact percentile of the training episodes' scores, in a second pass).
    """
    from csdw_core.io.atomic import write_error
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.weights_io import WeightsWriter

    cfg = params.scoring
    calib = load_calibration(params.calibration)
    try:
        writer = WeightsWriter(
            out,
            gamma=cfg.gamma,
            percentile=cfg.hybrid_percentile,
            config_hash=cfg.config_hash(),
            train_episodes=calib.episodes,
            positive_only=cfg.hybrid_positive_only,
            overwrite=overwrite,
        )
        with writer:
            for ep, fs in episode_scores(params):
                writer.write(ep.index, ep.episode_index, ep.frame_index, fs)
    except OSError as exc:  # a full disk, a read-only --out: name the output, not pyarrow
        raise write_error(exc, Path(out)) from exc
    return Path(out)


def run(params: Params, out: Path) -> Result:
    """Score the episodes; write ``out/scores.parquet``."""
    table = score_frame(params)
    path = out / FILE
    table.to_parquet(path, index=False)
    return Result(scores=path, frames=len(table))
