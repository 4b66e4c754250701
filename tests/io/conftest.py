"""Fixtures of the viewer tests: a small MCAP-ingested dataset with a camera, calibrated and scored.

Two synthetic bimanual logs (2 s each, a 10 Hz camera of 8x12 images) are
written, ingested, calibrated and scored with ``--sidecar-mcap`` once per module.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

FPS = 30


@dataclass
class Scored:
    logs: list[Path]
    topic_map: dict
    dataset: Path
    calibration: Path
    weights: Path
    sidecars: Path


@pytest.fixture(scope="module")
def scored(tmp_path_factory) -> Scored:
    from synth import teleop_streams, teleop_topic_map, write_synthetic_mcap

    from csdw_core.cli.app import run_app
    from csdw_core.ingest import TopicMap, ingest_mcap

    tmp = tmp_path_factory.mktemp("scored")
    (tmp / "logs").mkdir()
    logs = [
        write_synthetic_mcap(
            tmp / "logs" / f"take{i}.mcap",
            teleop_streams(2.0, seed=i, image_shape=(8, 12), image_hz=10),
        )
        for i in range(2)
    ]
    raw_map = teleop_topic_map(with_images=True)
    ingest_mcap(logs, TopicMap.model_validate(raw_map), tmp / "ds", FPS, progress=False)
    calib, weights, side = tmp / "calibration.json", tmp / "weights.parquet", tmp / "side"
    assert run_app(["calibrate", str(tmp / "ds"), "--out", str(calib)]) == 0
    argv = ["score", str(tmp / "ds"), "--calibration", str(calib), "--out", str(weights)]
    assert run_app([*argv, "--sidecar-mcap", str(side)]) == 0
    return Scored([Path(p) for p in logs], raw_map, tmp / "ds", calib, weights, side)
