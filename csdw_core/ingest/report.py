"""The ingest report: every source episode, kept or rejected, and why."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field
from rich.console import Console
from rich.table import Table


class SourceFile(BaseModel):
    """One source file and its content hash."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    name: str
    """File name (no directory)."""
    path: str
    """Path as given on the command line (resolved)."""
    sha256: str | None = None
    """SHA-256 of the whole file (None when it could not be read)."""
    size_bytes: int = Field(default=0, ge=0)
    """Size of the file in bytes."""


class EpisodeEntry(BaseModel):
    """One source episode (a file, or a segment of a split file) and what became of it."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    source: str
    """Source file name (or source dataset episode)."""
    segment: int = Field(default=0, ge=0)
    """Index of the episode within its source file (0 unless the file was split)."""
    status: Literal["kept", "rejected"]
    """Whether the episode is in the output dataset."""
    episode_index: int | None = None
    """Output ``episode_index`` when kept."""
    num_frames: int = Field(default=0, ge=0)
    """Frames written (0 when rejected)."""
    duration_s: float = Field(default=0.0, ge=0)
    """Episode length on the frame grid, seconds."""
    t_start_ns: int | None = None
    """Source-log time of frame 0, ns, on the topic map's ``time_source`` clock (frame ``k`` is at
    ``t_start_ns + round(k * 1e9 / fps)``); None for LeRobot sources and for datasets ingested
    before it was recorded."""
    task: str | None = None
    """Task text stored with the episode."""
    kind: str | None = None
    """Error code of a rejection (``csdw_core.ingest.errors.KINDS``)."""
    reason: str | None = None
    """The error message of a rejection (names file, topic and time)."""
    topic: str | None = None
    """Topic (or feature) of a rejection."""
    time_s: float | None = None
    """Time of the problem, seconds since the recording's first message."""


class IngestReport(BaseModel):
    """Outcome of one ingest: sources, episodes kept and rejected (``meta/csdw_ingest.json``)."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    source_kind: Literal["mcap", "lerobot"]
    """What was ingested."""
    output: str
    """The dataset root written."""
    fps: int = Field(gt=0)
    """Frame rate of the output dataset."""
    sources: list[SourceFile] = Field(default_factory=list)
    """Every source file, with its SHA-256."""
    episodes: list[EpisodeEntry] = Field(default_factory=list)
    """Every source episode, kept or rejected."""
    num_messages: int = Field(default=0, ge=0)
    """Messages of mapped topics decoded (MCAP)."""
    seconds: float = Field(default=0.0, ge=0)
    """Wall time of the ingest."""

    @property
    def kept(self) -> list[EpisodeEntry]:
        return [e for e in self.episodes if e.status == "kept"]

    @property
    def rejected(self) -> list[EpisodeEntry]:
        return [e for e in self.episodes if e.status == "rejected"]

    def table(self) -> Table:
        """A rich table with one row per source episode."""
        t = Table(
            title=f"ingest: {len(self.kept)} kept, {len(self.rejected)} rejected -> {self.output}"
        )
        for col in ("source", "seg", "status", "episode", "frames", "seconds", "reason"):
            t.add_column(col, overflow="fold")
        for e in self.episodes:
            style = "green" if e.status == "kept" else "red"
            t.add_row(
                e.source,
                str(e.segment),
                f"[{style}]{e.status}[/]",
                "" if e.episode_index is None else str(e.episode_index),
                str(e.num_frames),
                f"{e.duration_s:.2f}",
                "" if e.reason is None else f"{e.kind}: {e.reason}",
            )
        return t

    def print(self, console: Console | None = None) -> None:
        """Print the table (to stderr unless a console is given)."""
        (console or Console(stderr=True)).print(self.table())
