"""A hand-built MCAP in each encoding (ROS 2 CDR, JSON, protobuf) where the state is the
command one frame later: ingested, then calibrated, the response time is exactly one frame."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ingest_helpers import FPS, lag_map, lag_streams, read_dataset
from synth import write_synthetic_mcap

from csdw_core.constants import ACTION, OBS_STATE
from csdw_core.episodes import Episode
from csdw_core.ingest import ingest_mcap
from csdw_core.ingest.writer import INGEST_META


@pytest.mark.parametrize("encoding", ["cdr", "json", "protobuf"])
def test_one_frame_lag_survives_ingest_and_calibrates_to_one_frame(tmp_path, encoding):
    from csdw_core.calibration import calibrate
    from csdw_core.config import CsdwConfig

    logs = tmp_path / "logs"
    logs.mkdir()
    sources = {}
    for seed in range(2):
        streams = lag_streams(n=150, seed=seed)
        sources[seed] = streams
        write_synthetic_mcap(logs / f"ep{seed}.mcap", streams, encoding=encoding)
    tm = lag_map(time_source="header_stamp" if encoding != "json" else "log_time")
    out = tmp_path / "ds"
    report = ingest_mcap([logs], tm, out, FPS, task="reach", progress=False)
    assert [e.status for e in report.episodes] == ["kept", "kept"]

    data = read_dataset(out)
    episodes = []
    for ep in (0, 1):
        rows = data["episode_index"] == ep
        u = np.stack(data[ACTION][rows]).astype(np.float64)
        s = np.stack(data[OBS_STATE][rows]).astype(np.float64)
        # exact: the grid keeps the recorded values (float32), state = command one frame later
        np.testing.assert_array_equal(s[1:], u[:-1])
        np.testing.assert_allclose(u, sources[ep][0].values, rtol=0, atol=1e-6)
        episodes.append(Episode(episode_index=ep, command=u, state=s))

    names = json.loads((out / "meta" / "info.json").read_text())["features"][ACTION]["names"]
    assert names == ["arm_shoulder", "arm_elbow", "arm_wrist"]
    calib = calibrate(episodes, names, [False] * 3, FPS, CsdwConfig())
    assert [c.response_frames for c in calib.channels] == [1, 1, 1]
    meta = json.loads((out / INGEST_META).read_text())
    assert meta["topic_map"]["command"][0]["topic"] == "/cmd"
    assert len(meta["sources"]) == 2 and all(len(s["sha256"]) == 64 for s in meta["sources"])
