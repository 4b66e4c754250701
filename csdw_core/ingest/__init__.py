"""Ingestion: raw teleop logs (MCAP) and existing LeRobot datasets -> LeRobot v3 datasets.

Both entry points keep the recorded commands (``action``) and the measured
states (``observation.state``) side by side on one frame grid, write through
lerobot's own dataset writer, and appear atomically.

- :func:`ingest_mcap` (``csdw ingest mcap``): ROS 2 CDR, JSON and protobuf MCAP logs.
- :func:`ingest_lerobot` (``csdw ingest lerobot``): leader/follower LeRobot datasets (v2.1, v3.0).
"""

from __future__ import annotations

from typing import Any

from csdw_core.ingest.errors import McapIngestError
from csdw_core.ingest.from_mcap import ingest_mcap, resolve_inputs
from csdw_core.ingest.report import EpisodeEntry, IngestReport, SourceFile
from csdw_core.ingest.topic_map import TopicMap, load_topic_map
from csdw_core.ingest.writer import INGEST_META


def ingest_lerobot(*args: Any, **kwargs: Any) -> IngestReport:
    """See :func:`csdw_core.ingest.from_lerobot.ingest_lerobot` (imported lazily: it loads lerobot)."""
    from csdw_core.ingest.from_lerobot import ingest_lerobot as _impl

    return _impl(*args, **kwargs)


__all__ = [
    "INGEST_META",
    "EpisodeEntry",
    "IngestReport",
    "McapIngestError",
    "SourceFile",
    "TopicMap",
    "ingest_lerobot",
    "ingest_mcap",
    "load_topic_map",
    "resolve_inputs",
]
