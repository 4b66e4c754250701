"""Fixtures of the ingest tests: small MCAP recordings written by the tests themselves."""

from __future__ import annotations

import os

import pytest
from synth import SynthStream, teleop_streams, teleop_topic_map

from csdw_core.ingest.topic_map import TopicMap

os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture
def teleop() -> list[SynthStream]:
    """A 2 s bimanual recording (commands 30 Hz, states 100 Hz, poses, phase)."""
    return teleop_streams(2.0, seed=3)


@pytest.fixture
def teleop_map() -> TopicMap:
    return TopicMap.model_validate(teleop_topic_map())
