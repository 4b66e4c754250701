"""The typed error of ingestion: names the file, the topic and the time of the problem."""

from __future__ import annotations

from pathlib import Path

from csdw_core.errors import IngestError

TRUNCATED = "truncated"
CORRUPT_CHUNK = "corrupt_chunk"
MISSING_TOPIC = "missing_topic"
JOINT_NAMES = "joint_names"
NON_FINITE = "non_finite"
EMPTY_EPISODE = "empty_episode"
DUPLICATE_TIMESTAMP = "duplicate_timestamp"
BACKWARDS_TIMESTAMP = "backwards_timestamp"
BAD_STAMP = "bad_stamp"
CLOCK_JUMP = "clock_jump"
UNSUPPORTED_ENCODING = "unsupported_encoding"
BAD_FIELD = "bad_field"
SHAPE_MISMATCH = "shape_mismatch"
NO_INPUT = "no_input"
SOURCE_DATASET = "source_dataset"

KINDS = (
    TRUNCATED,
    CORRUPT_CHUNK,
    MISSING_TOPIC,
    JOINT_NAMES,
    NON_FINITE,
    EMPTY_EPISODE,
    DUPLICATE_TIMESTAMP,
    BACKWARDS_TIMESTAMP,
    BAD_STAMP,
    CLOCK_JUMP,
    UNSUPPORTED_ENCODING,
    BAD_FIELD,
    SHAPE_MISMATCH,
    NO_INPUT,
    SOURCE_DATASET,
)
"""Every ``McapIngestError.kind``; the ingest report groups rejections by it."""


class McapIngestError(IngestError):
    """A source file cannot be turned into episodes.

    ``field`` is the topic (or feature) concerned; ``time_ns`` the message time at
    the problem (log time or header stamp, as the topic map selects), shown in the
    message in seconds since the recording's first message when that is known.

    Args:
        message: what is wrong.
        kind: one of :data:`KINDS`, a stable code for reports and tests.
        file: the source file.
        topic: the MCAP topic (stored as ``field``).
        time_ns: the time of the offending message, ns.
        t0_ns: the recording's first message time, ns (for relative times).
        episode: the episode (segment) of the file, when it was split.
    """

    def __init__(
        self,
        message: str,
        *,
        kind: str,
        file: str | Path | None = None,
        topic: str | None = None,
        time_ns: int | None = None,
        t0_ns: int | None = None,
        episode: int | str | None = None,
    ) -> None:
        if kind not in KINDS:
            raise ValueError(f"unknown ingest error kind {kind!r}")
        self.kind = kind
        self.topic = topic
        self.time_ns = None if time_ns is None else int(time_ns)
        self.t0_ns = None if t0_ns is None else int(t0_ns)
        if self.time_ns is not None:
            if self.t0_ns is not None:
                rel = (self.time_ns - self.t0_ns) / 1e9
                message = f"{message} (at t={rel:.3f} s, time {self.time_ns} ns)"
            else:
                message = f"{message} (at time {self.time_ns} ns)"
        super().__init__(message, file=file, episode=episode, field=topic)

    @property
    def time_s(self) -> float | None:
        """Time of the problem in seconds since the recording's first message (or absolute)."""
        if self.time_ns is None:
            return None
        return (self.time_ns - (self.t0_ns or 0)) / 1e9
