"""Helpers of the ingest tests: small MCAP streams and datasets built by the tests themselves."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from synth import SynthStream, arm_joint_names

from csdw_core.ingest.topic_map import TopicMap

os.environ.setdefault("HF_HUB_OFFLINE", "1")

FPS = 30
NS = 1_000_000_000
T0_NS = 1_700_000_000 * NS
"""Start of the test recordings (2023-11-14): header stamps must be plausible wall-clock times."""


def lag_streams(n: int = 90, fps: int = FPS, lag: int = 1, seed: int = 0) -> list[SynthStream]:
    """One arm whose measured state is exactly the command ``lag`` frames later.

    Commands and states are both published at the frame times ``k / fps``, so on
    the grid ``state[k] == command[k - lag]``.
    """
    rng = np.random.default_rng(seed)
    t = T0_NS + (np.arange(n, dtype=np.int64) * NS) // fps
    u = np.cumsum(rng.normal(0, 0.05, size=(n, 3)), axis=0)
    s = np.concatenate([np.repeat(u[:1], lag, axis=0), u[:-lag]])
    names = ["arm_shoulder", "arm_elbow", "arm_wrist"]
    return [
        SynthStream("/cmd", "joint", t, u, names),
        SynthStream("/state", "joint", t, s, names),
    ]


def lag_map(**kw) -> TopicMap:
    names = ["arm_shoulder", "arm_elbow", "arm_wrist"]
    return TopicMap.model_validate(
        {
            "command": [
                {"topic": "/cmd", "field": "position", "names_field": "name", "joints": names}
            ],
            "state": [
                {"topic": "/state", "field": "position", "names_field": "name", "joints": names}
            ],
            **kw,
        }
    )


def read_dataset(root: Path) -> dict[str, np.ndarray]:
    """All data columns of a written v3 dataset (pyarrow, no video decoding)."""
    import pyarrow.parquet as pq

    files = sorted((root / "data").rglob("*.parquet"))
    table = (
        pq.read_table(files[0])
        if len(files) == 1
        else __import__("pyarrow").concat_tables([pq.read_table(f) for f in files])
    )
    out = {}
    for name in table.column_names:
        col = table.column(name).to_pylist()
        out[name] = np.asarray(col)
    return out


__all__ = ["FPS", "NS", "arm_joint_names", "lag_map", "lag_streams", "read_dataset"]
