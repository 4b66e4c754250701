"""Reading episodes from a LeRobot v3 dataset: csdw's column reader vs lerobot's per-frame access.

A synthetic v3.0 dataset (default 12 episodes x 1,500 frames, 14-D ``action``
and ``observation.state``) is written once with lerobot's own writer, then:

* **csdw**: :func:`csdw_core.io.lerobot_io.iter_episode_frames` streams every
  episode as ``(T, D)`` arrays (one pyarrow read per data file, NaN/inf check);
  (``metadata_s``, lerobot's ``LeRobotDatasetMetadata``, is timed apart: a
  one-off cost per dataset);
* **baseline**: ``LeRobotDataset(root=...)[i]`` frame by frame (dataset opened
  outside the timer), the usual way
  to read a dataset through lerobot, on a subset of frames (it is slow).

Reported: frames/s of each (wall time), their ratio, and that both return the
same values on the subset. Target: at least 50x the per-frame baseline.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
_TESTS = Path(__file__).resolve().parents[1] / "tests"
if str(_TESTS) not in sys.path:
    sys.path.insert(0, str(_TESTS))

from conftest import make_lerobot_dataset, tracking_episode  # noqa: E402

from csdw_core.io.lerobot_io import iter_episode_frames, read_info  # noqa: E402

TARGET_RATIO = 50.0
KEYS = ["action", "observation.state"]


def main(quick: bool = False) -> dict:
    num_eps, frames, dims = (4, 300, 14) if quick else (12, 1500, 14)
    baseline_frames = 300 if quick else 2000
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    tmp = Path(tempfile.mkdtemp(prefix="csdw_bench_data_"))
    try:
        t0 = time.perf_counter()
        eps = [tracking_episode(frames, dims, seed=i) for i in range(num_eps)]
        root = make_lerobot_dataset(tmp / "ds", eps, fps=30)
        build_s = time.perf_counter() - t0

        t0 = time.perf_counter()
        info = read_info(root)
        meta_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        read = {ep: arrays for ep, arrays in iter_episode_frames(info, KEYS)}
        csdw_s = time.perf_counter() - t0
        total = sum(len(a["index"]) for a in read.values())

        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        ds = LeRobotDataset(repo_id="bench/ds", root=root)
        t0 = time.perf_counter()
        rows = [ds[i] for i in range(baseline_frames)]
        base_s = time.perf_counter() - t0
        got = np.stack([r["action"].numpy() for r in rows])
        ours = np.concatenate([read[e]["action"] for e in sorted(read)])[:baseline_frames]
        same = bool(np.array_equal(got, ours))

        csdw_rate = total / csdw_s
        base_rate = baseline_frames / base_s
        ratio = csdw_rate / base_rate
        return {
            "dataset": f"{num_eps} episodes x {frames} frames x {dims}-D action+state (v3.0)",
            "build_s": round(build_s, 2),
            "metadata_s": round(meta_s, 3),
            "csdw_frames_per_s": round(csdw_rate),
            "lerobot_getitem_frames_per_s": round(base_rate),
            "ratio": round(ratio, 1),
            "target_ratio": TARGET_RATIO,
            "meets_target": ratio >= TARGET_RATIO,
            "same_values_on_subset": same,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    import json

    print(json.dumps(main(quick="--quick" in sys.argv), indent=2))
