"""Stage ``weights``: ``weights.parquet`` from the scored chunks, Hybrid at the score percentile."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
import pandas as pd

from csdw_core.config import CsdwConfig
from csdw_core.constants import EPISODE_INDEX, INDEX
from csdw_core.pipeline.stages.base import StageParams, StageResult

NAME = "weights"
CODE = ("config.py", "calibration_model.py", "labels.py", "io", "pipeline/stages/weights.py")
RESUMABLE = False
FILE = "weights.parquet"


class Params(StageParams):
    parts: tuple[Path, ...]
    """``scores.parquet`` of every scored chunk (stage ``score``)."""
    calibration: Path
    """``calibration.json`` (its training episodes set the Hybrid threshold)."""
    scoring: CsdwConfig = CsdwConfig()
    """Scoring config (``gamma``, ``hybrid_percentile``, ``hybrid_positive_only``)."""


class Result(StageResult):
    ARTIFACTS: ClassVar[tuple[str, ...]] = ("weights",)

    weights: Path
    """``weights.parquet``."""
    threshold: float
    """Hybrid threshold on ``score``."""
    weight_mean: float
    weight_max: float
    weight_p90: float
    frac_weight_gt_1_2: float
    """Fraction of frames with ``w_t > 1.2``."""
    hybrid_fraction: float
    """Fraction of frames with Command targets in the Hybrid setting."""


def label(params: Params) -> str:
    return f"{len(params.parts)} chunks"


def run(params: Params, out: Path) -> Result:
    """Merge the chunks, mark Hybrid frames and write ``out/weights.parquet``."""
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.weights_io import write_weights
    from csdw_core.labels import hybrid_mask, training_threshold

    cfg = params.scoring
    frame = pd.concat([pd.read_parquet(p) for p in params.parts], ignore_index=True)
    frame = frame.sort_values(INDEX, kind="stable").reset_index(drop=True)
    calib = load_calibration(params.calibration)
    scores = frame["score"].to_numpy(dtype=np.float64)
    threshold = training_threshold(
        scores, frame[EPISODE_INDEX].to_numpy(), calib.episodes, cfg.hybrid_percentile
    )
    frame["hybrid"] = hybrid_mask(scores, threshold, positive_only=cfg.hybrid_positive_only)
    path = out / FILE
    write_weights(
        path,
        frame,
        threshold=threshold,
        gamma=cfg.gamma,
        percentile=cfg.hybrid_percentile,
        config_hash=cfg.config_hash(),
    )
    w = frame["weight"].to_numpy()
    return Result(
        weights=path,
        threshold=float(threshold),
        weight_mean=float(w.mean()),
        weight_max=float(w.max()),
        weight_p90=float(np.percentile(w, 90)),
        frac_weight_gt_1_2=float((w > 1.2).mean()),
        hybrid_fraction=float(frame["hybrid"].mean()),
    )
