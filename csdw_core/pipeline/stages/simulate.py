"""Stage ``simulate``: demonstrations of one benchmark task as raw MCAP logs (+ topics.yaml)."""

from __future__ import annotations

from pathlib import Path

from csdw_core.pipeline.stages.base import StageParams, StageResult
from csdw_core.sim.config import SimConfig

NAME = "simulate"
CODE = ("sim", "io", "pipeline/stages/simulate.py")
RESUMABLE = False


class Params(StageParams):
    task: str
    """Benchmark task (csdw_core.constants.TASKS)."""
    seeds: tuple[int, ...]
    """Demonstration seeds; one MCAP per successful demonstration."""
    sim: SimConfig = SimConfig()
    """Controller and geometry of the simulator."""


class Result(StageResult):
    files: list[Path]
    """The MCAP logs, in seed order."""
    topic_map: Path
    """The topic map that ingests them (``topics.yaml``)."""


def label(params: Params) -> str:
    return f"seeds {params.seeds[0]}-{params.seeds[-1]}" if params.seeds else "no seeds"


def run(params: Params, out: Path) -> Result:
    """Record one MCAP per seed with the scripted teleoperator into ``out``."""
    from csdw_core.sim import recorder

    files = recorder.record_episodes(
        params.task, list(params.seeds), out, config=params.sim, progress=params.progress
    )
    return Result(files=[Path(f) for f in files], topic_map=out / "topics.yaml")


def merged(results: list[Result]) -> Result:
    """One Result for the mapped chunks of a task (for reporting)."""
    return Result(
        files=[f for r in results for f in r.files],
        topic_map=results[0].topic_map,
        cached=all(r.cached for r in results),
        seconds=sum(r.seconds for r in results),
    )
