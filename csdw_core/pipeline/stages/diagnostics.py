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
CODE = (
    "plots.py",
    "report.py",
    "phases.py",
    "figures.py",
    "io",
    "pipeline/stages/diagnostics.py",
)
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
    phases: list[dict[str, float | int | str]] | None = None
    """Per ground-truth phase: frame share, extra-weight share, AUROC, per-term shares
    (:func:`csdw_core.phases.phase_breakdown`; simulated data only)."""


def label(params: Params) -> str:
    return params.weights.parent.name


def _phases(dataset: Path, index: np.ndarray) -> np.ndarray | None:
    """Ground-truth phase code of each frame ``index`` (None without ground truth)."""
    from csdw_core.io.lerobot_io import iter_episode_frames, read_info

    if GT_PHASE not in read_info(dataset).features:
        return None
    phase = np.concatenate(
        [
            np.stack([f[GT_PHASE].reshape(-1), f["index"].reshape(-1)], axis=1)
            for _, f in iter_episode_frames(dataset, [GT_PHASE])
        ]
    )
    by_index = pd.Series(phase[:, 0], index=phase[:, 1].astype(np.int64))
    return by_index.reindex(index).to_numpy()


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
        ep.command,
        ep.state,
        channels.names,
        rows,
        timeline,
        gamma=float(meta.get("gamma", 1.0)),
        profile_weights=params.scoring.profile_weights,
    )
    hybrid = out / "hybrid_timeline.png"
    first = sorted(int(e) for e in frame["episode_index"].unique())[:8]
    plot_hybrid_timeline(frame, hybrid, episodes=first)
    figures = [timeline, hybrid]
    phase = _phases(params.dataset, frame["index"].to_numpy())
    loc = breakdown = None
    if phase is not None:
        from csdw_core.phases import coefficients_of, phase_breakdown, plot_phase_breakdown
        from csdw_core.report import weight_localisation

        weight = frame["weight"].to_numpy()
        loc = Localisation(**weight_localisation(weight, phase == PHASE_CONSTRAINED))
        table = phase_breakdown(
            weight,
            phase,
            {k: frame[k].to_numpy() for k in ("C_r", "C_l", "C_e")},
            coefficients_of(params.scoring),
        )
        table.to_csv(out / "phase_breakdown.csv", index=False)
        data = params.dataset
        name = data.parent.parent.name if data.name == "dataset" else data.name
        figures.append(plot_phase_breakdown({name: table}, out / "phase_breakdown.png"))
        breakdown = table.to_dict("records")
    return Result(figures=figures, localisation=loc, phases=breakdown)
