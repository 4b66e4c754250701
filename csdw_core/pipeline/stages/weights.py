"""Stage ``weights``: ``weights.parquet`` from the scored chunks, Hybrid at the score percentile."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np

from csdw_core.config import CsdwConfig
from csdw_core.constants import EPISODE_INDEX, INDEX
from csdw_core.pipeline.stages.base import StageParams, StageResult

NAME = "weights"
CODE = (
    "config.py",
    "calibration_model.py",
    "labels.py",
    "io",
    "pipeline/stages/weights.py",
)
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
    """Stream the chunks into ``out/weights.parquet``, marking Hybrid frames (bounded memory)."""
    import pyarrow.parquet as pq

    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.weights_io import WeightsWriter

    cfg = params.scoring
    calib = load_calibration(params.calibration)
    path = out / FILE
    with WeightsWriter(
        path,
        gamma=cfg.gamma,
        percentile=cfg.hybrid_percentile,
        config_hash=cfg.config_hash(),
        train_episodes=calib.episodes,
        positive_only=cfg.hybrid_positive_only,
    ) as writer:
        for part in params.parts:
            for batch in pq.ParquetFile(part).iter_batches():
                table = {c: batch.column(c).to_numpy() for c in batch.schema.names}
                writer.write(table[INDEX], table[EPISODE_INDEX], table["frame_index"], table)
    frame = pq.read_table(path, columns=["weight", "hybrid"]).to_pandas()
    w = frame["weight"].to_numpy()
    return Result(
        weights=path,
        threshold=float(writer.threshold),
        weight_mean=float(w.mean()),
        weight_max=float(w.max()),
        weight_p90=float(np.percentile(w, 90)),
        frac_weight_gt_1_2=float((w > 1.2).mean()),
        hybrid_fraction=float(frame["hybrid"].mean()),
    )
