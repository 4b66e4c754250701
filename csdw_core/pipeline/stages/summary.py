"""Stage ``summary``: one policy's trials pooled, stage rates with 95% Wilson intervals."""

from __future__ import annotations

import json
from pathlib import Path
from typing import ClassVar

import pandas as pd

from csdw_core.pipeline.stages.base import StageParams, StageResult

NAME = "summary"
CODE = ("evaluate.py", "pipeline/stages/summary.py")
RESUMABLE = False


class Params(StageParams):
    task: str
    """Benchmark task the trials ran in."""
    parts: tuple[Path, ...]
    """``trials.parquet`` of every evaluation chunk."""


class Result(StageResult):
    ARTIFACTS: ClassVar[tuple[str, ...]] = ("trials", "summary")

    trials: Path
    """All trials, by seed."""
    summary: Path
    """``summary.json``: per task stage, rate and interval."""
    stages: dict[str, dict[str, float]]
    """Per task stage: rate, ci_low, ci_high, trials, successes."""


def label(params: Params) -> str:
    return f"{len(params.parts)} chunks"


def run(params: Params, out: Path) -> Result:
    from csdw_core.evaluate import summarise

    trials = pd.concat([pd.read_parquet(p) for p in params.parts], ignore_index=True)
    trials = trials.sort_values("seed").reset_index(drop=True)
    path = out / "trials.parquet"
    trials.to_parquet(path, index=False)
    stages = summarise(trials, params.task)
    (out / "summary.json").write_text(json.dumps(stages, indent=2))
    return Result(trials=path, summary=out / "summary.json", stages=stages)
