"""Ingest throughput against a bare mcap reader, and peak memory on a long recording.

Baseline: ``mcap.reader.make_reader(...).iter_decoded_messages()`` with the ROS 2
decoder over the same files (decode only, nothing kept). Measured: the whole
``ingest_mcap`` (decode, field extraction, name matching, checks, alignment,
lerobot's writer, parquet, stats). Ratio = ingest MB/s / bare MB/s (target >= 0.3).
Peak memory: the traced Python heap (``tracemalloc``) while ingesting one long
recording, against the file size, shows that the file is streamed.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

_TESTS = Path(__file__).resolve().parents[1] / "tests"
if str(_TESTS) not in sys.path:
    sys.path.insert(0, str(_TESTS))


def _bare_decode(files: list[Path]) -> tuple[float, int]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n = 0
    t0 = time.perf_counter()
    for f in files:
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _ in reader.iter_decoded_messages(log_time_order=False):
                n += 1
    return time.perf_counter() - t0, n


def main(quick: bool = False) -> dict:
    from synth import teleop_streams, teleop_topic_map, write_synthetic_mcap

    from csdw_core.ingest import TopicMap, ingest_mcap

    n_files = 3 if quick else 8
    seconds = 10.0 if quick else 30.0
    long_s = 60.0 if quick else 600.0
    tm = TopicMap.model_validate(teleop_topic_map())
    tmp = Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    try:
        logs = tmp / "logs"
        logs.mkdir()
        files = [
            write_synthetic_mcap(logs / f"ep{i}.mcap", teleop_streams(seconds, seed=i))
            for i in range(n_files)
        ]
        size_mb = sum(f.stat().st_size for f in files) / 1e6
        ingest_mcap(files[:1], tm, tmp / "warm", 30, progress=False)  # imports, caches
        bare_s, n_msgs = _bare_decode(files)
        t0 = time.perf_counter()
        report = ingest_mcap(files, tm, tmp / "ds", 30, progress=False)
        ingest_s = time.perf_counter() - t0
        frames = sum(e.num_frames for e in report.kept)

        long_file = write_synthetic_mcap(logs.parent / "long.mcap", teleop_streams(long_s, seed=99))
        long_mb = long_file.stat().st_size / 1e6
        tracemalloc.start()
        t0 = time.perf_counter()
        long_rep = ingest_mcap([long_file], tm, tmp / "long_ds", 30, progress=False)
        long_ingest_s = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        import psutil

        return {
            "files": n_files,
            "recording_s_per_file": seconds,
            "total_mb": round(size_mb, 2),
            "messages": n_msgs,
            "frames_written": frames,
            "bare_decode_mb_s": round(size_mb / bare_s, 2),
            "bare_decode_msgs_s": round(n_msgs / bare_s),
            "ingest_mb_s": round(size_mb / ingest_s, 2),
            "ingest_msgs_s": round(n_msgs / ingest_s),
            "ratio_ingest_vs_bare": round(bare_s / ingest_s, 3),
            "target_ratio": 0.3,
            "long_recording_s": long_s,
            "long_file_mb": round(long_mb, 2),
            "long_messages": long_rep.num_messages,
            "long_ingest_s": round(long_ingest_s, 2),
            "long_peak_traced_heap_mb": round(peak / 1e6, 2),
            "peak_heap_per_recorded_minute_mb": round(peak / 1e6 / (long_s / 60), 2),
            "process_rss_mb": round(psutil.Process().memory_info().rss / 1e6, 1),
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    import json

    print(json.dumps(main(quick=True), indent=2))
