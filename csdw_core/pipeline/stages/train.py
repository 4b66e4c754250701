"""Stage ``train``: one flow-matching policy under one supervision setting (paper eq. 7)."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from csdw_core.pipeline.stages.base import StageParams, StageResult
from csdw_core.policy.configuration import TrainConfig

NAME = "train"
CODE = ("policy", "settings.py", "io", "pipeline/stages/train.py")
RESUMABLE = True


class Params(StageParams):
    dataset: Path
    """LeRobot dataset root (observations)."""
    labels: Path
    """``labels.parquet`` (targets of every setting)."""
    weights: Path
    """``weights.parquet`` (frame weights of weighted settings)."""
    setting: str
    """Supervision setting (csdw_core.settings)."""
    config: TrainConfig = TrainConfig()
    """Trainer and policy config (shared by every setting; its seed is this run's)."""


class Result(StageResult):
    ARTIFACTS: ClassVar[tuple[str, ...]] = ("history",)

    run_dir: Path
    """The run directory (``policy/``, ``checkpoints/``, ``losses.csv``)."""
    history: Path
    """Loss curve (``losses.csv``)."""
    final_loss: float
    samples_per_s: float
    resumed_from: int
    """Step a killed run resumed from (-1: from scratch)."""
    config: TrainConfig
    """The resolved config it trained with (``num_threads``: the thread count it used)."""


def label(params: Params) -> str:
    return f"{params.setting} seed {params.config.seed}"


def run(params: Params, out: Path) -> Result:
    """Train into ``out``, resuming from its last checkpoint."""
    from csdw_core.policy.trainer import train
    from csdw_core.threads import resolve_threads

    result = train(
        params.dataset,
        params.labels,
        params.weights,
        params.setting,
        out,
        params.config,
        progress=params.progress,
    )
    return Result(
        run_dir=out,
        history=out / "losses.csv",
        final_loss=float(result.final_loss),
        samples_per_s=float(result.samples_per_s),
        resumed_from=-1 if result.resumed_from is None else int(result.resumed_from),
        config=params.config.model_copy(
            update={"num_threads": resolve_threads(params.config.num_threads)}
        ),
    )
