"""Stage ``ingest``: MCAP logs or a LeRobot dataset -> a LeRobot v3 dataset with both streams."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, ClassVar, Literal

from pydantic import Field

from csdw_core.pipeline.stages.base import StageParams, StageResult

NAME = "ingest"
CODE = ("ingest", "io", "channels.py", "pipeline/stages/ingest.py")
RESUMABLE = False


class McapInput(StageParams):
    """Raw teleop logs and the topic map that reads them."""

    kind: Literal["mcap"] = "mcap"
    files: tuple[Path, ...]
    """MCAP files (one or more demonstrations each)."""
    topic_map: Path
    """Topic map (YAML/JSON)."""
    fps: int = Field(30, ge=1, le=1000)
    """Frame rate of the dataset grid."""
    task_text: str | None = None
    """Task instruction stored with every frame (default: the log's own)."""
    skip_bad: bool = False
    """Ingest the good files and report the bad ones instead of failing."""


class LeRobotInput(StageParams):
    """An existing LeRobot dataset (v2.1 or v3.0)."""

    kind: Literal["lerobot"] = "lerobot"
    root: Path
    """Dataset root."""
    command_key: str = "action"
    """Feature holding the operator's commands."""
    state_key: str = "observation.state"
    """Feature holding the measured joint positions."""
    channel_map: Path | None = None
    """Channel map pairing command and state coordinates."""


class Params(StageParams):
    source: Annotated[McapInput | LeRobotInput, Field(discriminator="kind")]
    """What to ingest."""


class Result(StageResult):
    ARTIFACTS: ClassVar[tuple[str, ...]] = ("report",)

    dataset: Path
    """The LeRobot v3 dataset root."""
    report: Path
    """``ingest_report.json``: episodes kept and rejected, and why."""
    episodes_kept: int
    episodes_rejected: int
    messages: int


def label(params: Params) -> str:
    src = params.source
    return f"{len(src.files)} MCAP files" if isinstance(src, McapInput) else src.root.name


def run(params: Params, out: Path) -> Result:
    """Write ``out/dataset`` and ``out/ingest_report.json``."""
    src = params.source
    if isinstance(src, McapInput):
        from csdw_core.ingest import ingest_mcap

        report = ingest_mcap(
            [str(f) for f in src.files],
            str(src.topic_map),
            out / "dataset",
            fps=int(src.fps),
            task=src.task_text,
            skip_bad=src.skip_bad,
            progress=params.progress,
        )
    else:
        from csdw_core.ingest import ingest_lerobot

        report = ingest_lerobot(
            str(src.root),
            out / "dataset",
            command_key=src.command_key,
            state_key=src.state_key,
            channel_map=None if src.channel_map is None else str(src.channel_map),
            progress=params.progress,
        )
    report_path = out / "ingest_report.json"
    report_path.write_text(report.model_dump_json(indent=2))
    return Result(
        dataset=out / "dataset",
        report=report_path,
        episodes_kept=len(report.kept),
        episodes_rejected=len(report.rejected),
        messages=report.num_messages,
    )
