"""The ingest report: every source episode, kept or rejected, and why."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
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
    seed: int | None = Field(default=None, ge=0)
    """The demonstration's seed, when the log records one (the ``episode`` metadata record
    of simulated logs); evaluation refuses trial seeds that repeat it."""
    kind: str | None = None
    """Error code of a rejection (``csdw_core.ingest.errors.KINDS``)."""
    reason: str | None = None
    """The error message of a rejection (names file, topic and time)."""
    topic: str | None = None
    """Topic (or feature) of a rejection."""
    time_s: float | None = None
    """Time of the problem, seconds since the recording's first message."""


class InactiveChannel(BaseModel):
    """A channel CSDW cannot score: its command or state never moves, or the state is the command."""

    model_config = ConfigDict(use_attribute_docstrings=True)

    name: str
    """Channel (command coordinate) name."""
    reasons: list[Literal["constant_command", "constant_state", "command_equals_state"]]
    """Why: the command is constant, the state is constant, or the state equals the command on every frame."""


class ActivityTally:
    """Running per-channel activity over the kept episodes (bounded memory: ``(J,)`` arrays).

    Args:
        names: ``(J,)`` channel names.
    """

    def __init__(self, names: Sequence[str]) -> None:
        j = len(names)
        self.names = list(names)
        self.lo_u, self.hi_u = np.full(j, np.inf), np.full(j, -np.inf)
        self.lo_s, self.hi_s = np.full(j, np.inf), np.full(j, -np.inf)
        self.differs = np.zeros(j, dtype=bool)

    def add(self, command: np.ndarray, state: np.ndarray) -> None:
        """Fold in one episode's paired ``(T, J)`` command and state."""
        if len(command) == 0:
            return
        self.lo_u = np.minimum(self.lo_u, command.min(axis=0))
        self.hi_u = np.maximum(self.hi_u, command.max(axis=0))
        self.lo_s = np.minimum(self.lo_s, state.min(axis=0))
        self.hi_s = np.maximum(self.hi_s, state.max(axis=0))
        self.differs |= (command != state).any(axis=0)

    def inactive(self) -> list[InactiveChannel]:
        """The channels with at least one reason to be inactive, in channel order."""
        out = []
        for j, name in enumerate(self.names):
            reasons = []
            if self.hi_u[j] <= self.lo_u[j]:
                reasons.append("constant_command")
            if self.hi_s[j] <= self.lo_s[j]:
                reasons.append("constant_state")
            if not self.differs[j]:
                reasons.append("command_equals_state")
            if reasons:
                out.append(InactiveChannel(name=name, reasons=reasons))
        return out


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
    inactive_channels: list[InactiveChannel] = Field(default_factory=list)
    """Paired channels whose command is constant, whose state is constant, or whose state equals the command on every frame of the kept episodes (calibration will find them inactive)."""
    unpaired: bool = False
    """True when commands and states could not be paired by name at ingest (no inactivity check was possible; give a channel map to calibrate)."""
    dropped_features: list[str] = Field(default_factory=list)
    """Source features not copied into the output (cameras of ``csdw ingest lerobot``)."""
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

    def notes(self) -> list[str]:
        """One line per finding the user should read (inactive channels, dropped features)."""
        out = []
        if self.inactive_channels:
            listed = ", ".join(f"{c.name} ({'/'.join(c.reasons)})" for c in self.inactive_channels)
            out.append(
                f"{len(self.inactive_channels)} inactive channel(s), calibration cannot use them: "
                + listed
            )
        if self.unpaired:
            out.append("commands and states have different names: pass a channel map to calibrate")
        if self.dropped_features:
            out.append(f"not copied (numeric features only): {', '.join(self.dropped_features)}")
        return out

    def print(self, console: Console | None = None) -> None:
        """Print the table (to stderr unless a console is given)."""
        (console or Console(stderr=True)).print(self.table())
