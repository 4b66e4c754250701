"""Stage ``evaluate``: rollouts of one trained policy for consecutive trial seeds."""

from __future__ import annotations

from pathlib import Path

import pydantic
from pydantic import Field

from csdw_core.pipeline.stages.base import StageParams, StageResult
from csdw_core.sim.config import SimConfig

NAME = "evaluate"
CODE = ("evaluate.py", "execution.py", "policy", "sim", "pipeline/stages/evaluate.py")
RESUMABLE = False


class Params(StageParams):
    run_dir: Path
    """A training run directory (stage ``train``)."""
    task: str
    """Benchmark task whose env runs the trials."""
    seeds: tuple[int, ...]
    """Consecutive trial seeds (the same for every setting: paired trials)."""
    videos: int = 0
    """MP4s of the first few trials."""
    sim: SimConfig = SimConfig()
    """The simulator's controller and geometry (the demonstrations')."""
    temporal_ensemble: float | None = Field(None, ge=0, le=10, allow_inf_nan=False)
    """Temporal ensembling coefficient (:mod:`csdw_core.execution`); None = receding horizon."""

    @pydantic.field_validator("seeds")
    @classmethod
    def _consecutive(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v or list(v) != list(range(v[0], v[0] + len(v))):
            raise ValueError(f"trial seeds must be consecutive, got {list(v)}")
        return v


class Result(StageResult):
    trials: Path
    """``trials.parquet``: one row per trial (seed, stages reached, duration)."""
    videos: list[Path] = Field(default_factory=list)
    trials_per_min: float


def label(params: Params) -> str:
    return f"{params.run_dir.name} trials {params.seeds[0]}-{params.seeds[-1]}"


def run(params: Params, out: Path) -> Result:
    """Roll the policy out; write ``out/eval/trials.parquet`` (and videos)."""
    from csdw_core.evaluate import evaluate

    summary = evaluate(
        params.run_dir,
        params.task,
        trials=len(params.seeds),
        seed=params.seeds[0],
        workers=1,
        videos=params.videos,
        out_dir=out / "eval",
        sim_config=params.sim.model_dump(),
        temporal_ensemble=params.temporal_ensemble,
        progress=params.progress,
    )
    return Result(
        trials=Path(summary.trials_path),
        videos=[Path(v) for v in summary.videos],
        trials_per_min=float(summary.trials_per_min),
    )
