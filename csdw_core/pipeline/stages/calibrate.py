"""Stage ``calibrate``: ``calibration.json`` from a dataset's training episodes (DESIGN 3.1)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from pydantic import Field

from csdw_core.config import CsdwConfig
from csdw_core.pipeline.stages.base import StageParams, StageResult

NAME = "calibrate"
CODE = (
    "config.py",
    "channels.py",
    "calibration.py",
    "calibration_model.py",
    "scoring.py",
    "episodes.py",
    "io",
    "pipeline/stages/calibrate.py",
)
RESUMABLE = False
FILE = "calibration.json"


class Params(StageParams):
    dataset: Path
    """LeRobot dataset root."""
    scoring: CsdwConfig = CsdwConfig()
    """Calibration and scoring config."""
    channel_map: Path | None = None
    """Channel map (YAML/JSON) pairing command and state coordinates."""
    episodes: tuple[int, ...] | None = None
    """Training episodes (None: every episode)."""


class Result(StageResult):
    ARTIFACTS: ClassVar[tuple[str, ...]] = ("calibration",)

    calibration: Path
    """``calibration.json``."""
    k_bar: float
    """Median response time over active channels (frames)."""
    channels: int
    """Paired channels."""
    inactive_channels: int
    """Channels whose range is below epsilon (weight contribution 0)."""
    inactive: list[str] = Field(default_factory=list)
    """Their names."""
    inactive_reasons: dict[str, str] = Field(default_factory=dict)
    """Why each inactive channel is inactive (constant command, constant state, ...)."""
    training_episodes: int = 0
    """Episodes calibrated on."""
    skipped_episodes: list[int] = Field(default_factory=list)
    """Episodes too short to calibrate on (skipped with a warning)."""


def label(params: Params) -> str:
    return params.dataset.parent.name if params.dataset.name == "dataset" else params.dataset.name


def run(params: Params, out: Path) -> Result:
    """Calibrate every paired channel; write ``out/calibration.json``."""
    from csdw_core.calibration import calibrate
    from csdw_core.io.calibration_io import save_calibration
    from csdw_core.io.lerobot_io import paired_episodes, read_info
    from csdw_core.progress import progress_bar

    info = read_info(params.dataset)
    episodes = None if params.episodes is None else list(params.episodes)
    channels, source = paired_episodes(params.dataset, params.channel_map, episodes, min_frames=1)
    n = len(episodes) if episodes is not None else info.num_episodes
    with progress_bar("calibrate", 3 * n, enabled=params.progress) as advance:
        calib = calibrate(
            source, channels.names, channels.is_gripper, info.fps, params.scoring, progress=advance
        )
    path = out / FILE
    save_calibration(calib, path)
    return Result(
        calibration=path,
        k_bar=float(calib.k_bar),
        channels=len(calib.channels),
        inactive_channels=len(calib.inactive),
        inactive=list(calib.inactive),
        inactive_reasons=dict(calib.inactive_reasons),
        training_episodes=len(calib.episodes),
        skipped_episodes=list(calib.skipped_episodes),
    )
