"""Stage ``diagnostics``: weight figures and, for simulated data, where the weight falls.

Its own stage (and key) so that editing a plot or the report re-runs this and
the report only, never scoring or training.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict

from csdw_core.config import CsdwConfig
from csdw_core.constants import GT_PHASE, PHASE_CONSTRAINED
from csdw_core.pipeline.stages.base import StageParams, StageResult

NAME = "diagnostics"
CODE = ("plots.py", "report.py", "figures.py", "io", "pipeline/stages/diagnostics.py")
RESUMABLE = False


class Params(StageParams):
    dataset: Path
    """LeRobot dataset root."""
    weights: Path
    """``weights.parquet``."""
    scoring: CsdwConfig = CsdwConfig()
    """Scoring config (the profile coefficients drawn in the figures)."""
    channel_map: Path | None = None
    """Channel map used to calibrate."""
    episode: int | None = None
    """Episode whose weight timeline is drawn (None: the first scored one)."""


class Localisation(BaseModel):
    """How well the frame weights find the simulator's constrained-contact frames."""

    model_config = ConfigDict(extra="forbid")

    auroc: float
    extra_weight_share_in_contact: float
    contact_frame_share: float
    frames: float


class Result(StageResult):
    ARTIFACTS: ClassVar[tuple[str, ...]] = ("figures",)

    figures: list[Path]
    """Weight timeline of one episode (paper Fig. 3/4) and the Hybrid timeline (Fig. 7)."""
    localisation: Localisation | None = None
    """Ground-truth localisation of the weight (simulated data only)."""


def label(params: Params) -> str:
    return params.weights.parent.name


def localisation(dataset: Path, weights: Path) -> Localisation | None:
    """AUROC of ``w_t`` for constrained-contact frames and the extra-weight share there."""
    from csdw_core.io.lerobot_io import iter_episode_frames, read_info
    from csdw_core.io.weights_io import read_weights
    from csdw_core.report import weight_localisation

    if GT_PHASE not in read_info(dataset).features:
        return None
    phase = np.concatenate(
        [
            np.stack([f[GT_PHASE].reshape(-1), f["index"].reshape(-1)], axis=1)
            for _, f in iter_episode_frames(dataset, [GT_PHASE])
        ]
    )
    frame, _ = read_weights(weights)
    by_index = pd.Series(phase[:, 0], index=phase[:, 1].astype(np.int64))
    contact = by_index.reindex(frame["index"].to_numpy()).to_numpy() == PHASE_CONSTRAINED
    return Localisation(**weight_localisation(frame["weight"].to_numpy(), contact))


def run(params: Params, out: Path) -> Result:
    """Write the figures into ``out``; measure the localisation when ground truth exists."""
    from csdw_core.io.lerobot_io import paired_episodes
    from csdw_core.io.weights_io import read_weights
    from csdw_core.plots import plot_episode, plot_hybrid_timeline

    frame, meta = read_weights(params.weights)
    episode = int(frame["episode_index"].iloc[0]) if params.episode is None else params.episode
    channels, source = paired_episodes(params.dataset, params.channel_map, [episode])
    ep = next(iter(source()))
    rows = frame[frame["episode_index"] == episode].sort_values("frame_index")
    timeline = out / f"weights_episode_{episode}.png"
    plot_episode(
        ep.command, ep.state, channels.names, rows, timeline, gamma=float(meta.get("gamma", 1.0))
    )
    hybrid = out / "hybrid_timeline.png"
    first = sorted(int(e) for e in frame["episode_index"].unique())[:8]
    plot_hybrid_timeline(frame, hybrid, episodes=first)
    return Result(
        figures=[timeline, hybrid], localisation=localisation(params.dataset, params.weights)
    )
