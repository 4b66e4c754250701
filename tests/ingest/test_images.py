"""Cameras: CompressedImage topics become image features, each frame the nearest image."""

from __future__ import annotations

import json

import numpy as np
from ingest_helpers import FPS
from synth import teleop_streams, teleop_topic_map, write_synthetic_mcap

from csdw_core.ingest import TopicMap, ingest_mcap


def test_nearest_image_per_frame(tmp_path):
    streams = teleop_streams(1.0, seed=1, image_shape=(8, 12), image_hz=10)
    path = write_synthetic_mcap(tmp_path / "cam.mcap", streams)
    tm = TopicMap.model_validate(teleop_topic_map(with_images=True))
    out = tmp_path / "ds"
    ingest_mcap([path], tm, out, FPS, progress=False)
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.top"]["shape"] == [8, 12, 3]

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/ds", root=out)
    cam = next(s for s in streams if s.kind == "image")
    for k in (0, 1, 2, 5, 14, len(ds) - 1):
        item = ds[k]
        t = float(item["timestamp"])
        grid_ns = int(cam.times_ns[0]) + round(t * 1e9)  # both streams start together here
        want = int(np.argmin(np.abs(cam.times_ns - grid_ns)))
        red = item["observation.images.top"][0].numpy()  # (H, W) in [0, 1]
        assert round(float(red.mean()) * 255) == want % 256
