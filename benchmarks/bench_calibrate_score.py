"""``csdw calibrate`` + ``csdw score`` through the CLI as the dataset grows (issue 16).

Synthetic bimanual datasets (1,500 frames x 14 paired channels per episode: the
leader/follower arms of ``benchmarks/bench_scoring.py``; 50 distinct episodes,
cycled) in the LeRobot v2.1 layout (one parquet file per episode, written
directly with pyarrow so that building 5,000 episodes takes seconds, not the
hours lerobot's frame-by-frame writer would), at each size:

* ``csdw calibrate`` and ``csdw score`` run as the console script in a fresh
  process each: wall time and peak RSS (``ru_maxrss`` of that child alone);
* ``stream-score``: the same scoring through
  :class:`csdw_core.io.weights_io.WeightsWriter` (row groups as it goes), the
  change ``csdw score`` needs to stop holding the whole weights table;
* wall and CPU time (user + system of that child) per frame of each, so linearity
  can be read across sizes (CPU time is the figure to compare on a loaded machine);
* the fixed cost, measured in the same run: the same three commands on a
  1-episode dataset (:data:`BASE_EPISODES`), and beside each raw per-frame figure the
  marginal one net of it, ``(cpu(n) - cpu(1)) / (frames(n) - frames(1))``.

Each command runs :data:`REPEATS` times at 1, 10 and 100 episodes (interleaved:
calibrate, score, stream-score, then again), once above; the least CPU time is kept
(the median is reported beside it).

At the largest size up to 1,000 episodes, the calibration is also compared with
the previous one that held every value (``tests/core/calibration_reference.py``)
on the same episodes: largest weight difference on 20 episodes.

Run: ``python -m benchmarks calibrate_score [--quick]``; sizes by
``CSDW_BENCH_SIZES=10,100,1000,5000`` (default 10,100,1000; quick: 10,100). ``csdw
score`` streams its weights too (its output is checked equal to stream-score's), so it
runs at every size; ``CSDW_BENCH_CLI_SCORE_MAX`` caps it if wanted. The acceptance
figure is calibrate + ``csdw score`` net per frame (stream-score's where score was capped).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
FRAMES = 1500
DISTINCT = 50
TARGET_RSS_MB = 500
BASE_EPISODES = 1
"""The fixed-cost baseline: the same commands on a dataset of this many episodes."""
REPEATS = {BASE_EPISODES: 9, 10: 9, 100: 3}
"""Repeats (least CPU time kept) by size; once above 100 episodes. The fixed cost and the
10-episode row are differences of about 0.1 s of work against 0.8 s of start-up whose
run-to-run spread is 0.05-0.1 s: nine repeats each keep that noise out of the net figure."""
COMMANDS = ("calibrate", "score", "stream_score")
_RUSAGE = (
    "import resource, subprocess, sys, time; t = time.perf_counter(); "
    "rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL).returncode; "
    "w = time.perf_counter() - t; "
    "u = resource.getrusage(resource.RUSAGE_CHILDREN); "
    "print(rc, w, u.ru_maxrss, u.ru_utime + u.ru_stime)"
)


def _list_column(values: np.ndarray) -> pa.Array:
    return pa.FixedSizeListArray.from_arrays(
        pa.array(values.astype(np.float32).ravel()), values.shape[1]
    )


def build_dataset(root: Path, num_episodes: int, fps: int = 30) -> Path:
    """A v2.1 dataset of ``num_episodes`` x :data:`FRAMES` frames x 14 channels."""
    from benchmarks.bench_scoring import NAMES, bimanual_episode

    root.mkdir(parents=True)
    (root / "meta").mkdir()
    data = root / "data" / "chunk-000"
    distinct = [bimanual_episode(i, FRAMES) for i in range(min(DISTINCT, num_episodes))]
    index = 0
    rows = []
    chunks_size = max(1000, num_episodes)
    for ep in range(num_episodes):
        src = distinct[ep % len(distinct)]
        n = src.num_frames
        table = pa.table(
            {
                "action": _list_column(src.command),
                "observation.state": _list_column(src.state),
                "timestamp": pa.array((np.arange(n) / fps).astype(np.float32)),
                "frame_index": pa.array(np.arange(n, dtype=np.int64)),
                "episode_index": pa.array(np.full(n, ep, dtype=np.int64)),
                "index": pa.array(np.arange(index, index + n, dtype=np.int64)),
                "task_index": pa.array(np.zeros(n, dtype=np.int64)),
            }
        )
        data.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, data / f"episode_{ep:06d}.parquet")
        rows.append({"episode_index": ep, "tasks": ["bench"], "length": n})
        index += n
    vec = {"dtype": "float32", "shape": [len(NAMES)], "names": list(NAMES)}
    scalar = {"shape": [1], "names": None}
    info = {
        "codebase_version": "v2.1",
        "total_episodes": num_episodes,
        "total_frames": index,
        "total_tasks": 1,
        "chunks_size": chunks_size,
        "fps": fps,
        "splits": {"train": f"0:{num_episodes}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": None,
        "features": {
            "action": vec,
            "observation.state": vec,
            "timestamp": {"dtype": "float32", **scalar},
            "frame_index": {"dtype": "int64", **scalar},
            "episode_index": {"dtype": "int64", **scalar},
            "index": {"dtype": "int64", **scalar},
            "task_index": {"dtype": "int64", **scalar},
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "meta" / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "bench"}))
    return root


def _measure(cmd: list[str]) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _RUSAGE, *cmd], capture_output=True, text=True, check=True
    )
    rc, wall, rss_kb, cpu = out.stdout.split()
    if rc != "0":
        raise RuntimeError(f"{cmd} exited {rc}")
    return {
        "wall_s": round(float(wall), 2),
        "cpu_s": round(float(cpu), 3),
        "peak_rss_mb": round(int(rss_kb) / 1024, 1),
    }


def stream_score(root: str, calibration: str, out: str) -> None:
    """Score ``root`` episode by episode into ``out`` with :class:`WeightsWriter`."""
    from csdw_core.config import CsdwConfig
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.lerobot_io import paired_episodes
    from csdw_core.io.weights_io import WeightsWriter
    from csdw_core.scoring import score_episode

    calib = load_calibration(calibration)
    cfg = CsdwConfig()
    _, source = paired_episodes(root)
    with WeightsWriter(
        out,
        gamma=cfg.gamma,
        percentile=cfg.hybrid_percentile,
        config_hash=cfg.config_hash(),
        train_episodes=calib.episodes,
        positive_only=cfg.hybrid_positive_only,
    ) as writer:
        for ep in source():
            writer.write(ep.index, ep.episode_index, ep.frame_index, score_episode(ep, calib, cfg))


def _compare_reference(root: Path, calib_path: Path, num_eps: int) -> dict:
    """Largest weight difference: this calibration vs the one that held every value."""
    sys.path.insert(0, str(ROOT / "tests" / "core"))
    import calibration_reference as ref

    from csdw_core.calibration import calibrate
    from csdw_core.config import CsdwConfig
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.lerobot_io import paired_episodes
    from csdw_core.scoring import score_episode

    cfg = CsdwConfig()
    channels, source = paired_episodes(root)
    got = load_calibration(calib_path)
    t0 = time.process_time()
    want = ref.calibrate(source, channels.names, channels.is_gripper, 30.0, cfg)
    ref_cpu = time.process_time() - t0
    t0 = time.process_time()
    again = calibrate(source, channels.names, channels.is_gripper, 30.0, cfg)
    new_cpu = time.process_time() - t0
    diff = 0.0
    for i, ep in enumerate(source()):
        if i >= 20:
            break
        a, b = score_episode(ep, got, cfg).weight, score_episode(ep, want, cfg).weight
        diff = max(diff, float(np.abs(a - b).max()))
    rel = {
        key: abs(got.cue_scales[key] - want.cue_scales[key]) / want.cue_scales[key]
        for key in got.cue_scales
    }
    return {
        "episodes": num_eps,
        "quantile_rank_error_bound": got.quantile_rank_error,
        "max_weight_diff_vs_holding_all": diff,
        "cue_scale_rel_diff": {k: round(v, 5) for k, v in rel.items()},
        "in_process_cpu_s_streaming": round(new_cpu, 2),
        "in_process_cpu_s_holding_all": round(ref_cpu, 2),
        "same_as_cli": again == got,
    }


def _best(runs: list[dict]) -> dict:
    best = min(runs, key=lambda r: r["cpu_s"])
    if len(runs) == 1:
        return best
    median = float(np.median([r["cpu_s"] for r in runs]))
    return {**best, "repeats": len(runs), "cpu_s_median": round(median, 3)}


def _commands(tmp: Path, root: Path, n: int, cli_score_max: int) -> dict[str, list[str]]:
    cal, w, w2 = tmp / f"cal{n}.json", tmp / f"w{n}.parquet", tmp / f"ws{n}.parquet"
    csdw = str(BIN / "csdw")
    commands = {
        "calibrate": [csdw, "calibrate", str(root), "--out", str(cal), "--overwrite"],
        "score": [csdw, "score", str(root), "--calibration", str(cal), "--out", str(w)],
        "stream_score": [
            sys.executable,
            "-m",
            "benchmarks.bench_calibrate_score",
            "--stream-score",
            str(root),
            str(cal),
            str(w2),
        ],
    }
    if n > cli_score_max:
        del commands["score"]
    return commands


def _outputs(tmp: Path, n: int) -> tuple[Path, Path]:
    return tmp / f"w{n}.parquet", tmp / f"ws{n}.parquet"


def _measure_key(tmp: Path, n: int, key: str, cmd: list[str]) -> dict:
    w, w2 = _outputs(tmp, n)
    for out, owner in ((w, "score"), (w2, "stream_score")):
        if key == owner and out.exists():
            out.unlink()
    return _measure(cmd)


def _run_size(tmp: Path, n: int, cli_score_max: int, base: dict | None = None) -> dict:
    """Build an ``n``-episode dataset and measure the three commands on it.

    ``base``: the 1-episode dataset's ``{"root", "commands", "runs"}``. Where ``n`` is
    repeated, each repeat of a command runs right after the same command on the base
    dataset, and the net figure is the median of those paired differences: the shared
    machine's speed drifts over minutes, which a baseline measured once, earlier, would
    put into the small sizes' net figures (0.1-0.2 s of work at 10 episodes).
    """
    t0 = time.perf_counter()
    root = build_dataset(tmp / f"ds{n}", n)
    build_s = time.perf_counter() - t0
    commands = _commands(tmp, root, n, cli_score_max)
    runs: dict[str, list[dict]] = {key: [] for key in commands}
    paired: dict[str, list[float]] = {key: [] for key in commands}
    for _ in range(REPEATS.get(n, 1)):
        for key, cmd in commands.items():
            if base is not None and REPEATS.get(n, 1) > 1:
                b = _measure_key(tmp, BASE_EPISODES, key, base["commands"][key])
                base["runs"][key].append(b)
            runs[key].append(_measure_key(tmp, n, key, cmd))
            if base is not None and REPEATS.get(n, 1) > 1:
                paired[key].append(runs[key][-1]["cpu_s"] - b["cpu_s"])
    row: dict = {"build_s": round(build_s, 1)}
    row.update({key: _best(r) for key, r in runs.items()})
    frames = n * FRAMES
    extra = (n - BASE_EPISODES) * FRAMES
    for key in commands:
        row[key]["wall_us_per_frame"] = round(row[key]["wall_s"] / frames * 1e6, 2)
        row[key]["cpu_us_per_frame"] = round(row[key]["cpu_s"] / frames * 1e6, 2)
        if base is not None and extra > 0:
            if paired[key]:
                diff = float(np.median(paired[key]))
                row[key]["net_from"] = f"median of {len(paired[key])} paired differences"
                q25, q75 = np.percentile(paired[key], [25, 75]) / extra * 1e6
                row[key]["net_cpu_us_per_frame_iqr"] = [round(q25, 2), round(q75, 2)]
            else:
                diff = row[key]["cpu_s"] - float(np.median([r["cpu_s"] for r in base["runs"][key]]))
                row[key]["net_from"] = "one run minus the baseline's median"
            row[key]["net_cpu_us_per_frame"] = round(diff / extra * 1e6, 2)
    w, w2 = _outputs(tmp, n)
    if w.exists():
        import pandas as pd

        a, b = pd.read_parquet(w), pd.read_parquet(w2)
        row["stream_score_equals_score"] = bool(a.equals(b))
        w.unlink()
    if base is not None:  # the baseline's dataset stays for the next size
        shutil.rmtree(root)
    w2.unlink(missing_ok=True)
    return row


def main(quick: bool = False) -> dict:
    default = "10,100" if quick else "10,100,1000"
    sizes = [int(x) for x in os.environ.get("CSDW_BENCH_SIZES", default).split(",")]
    cli_score_max = int(os.environ.get("CSDW_BENCH_CLI_SCORE_MAX", str(10**9)))
    tmp = Path(tempfile.mkdtemp(prefix="csdw_bench_cs_"))
    results: dict = {"frames_per_episode": FRAMES, "channels": 14, "layout": "v2.1", "sizes": {}}
    try:
        fixed = _run_size(tmp, BASE_EPISODES, cli_score_max)
        base_root = tmp / f"ds{BASE_EPISODES}"
        base_commands = _commands(tmp, base_root, BASE_EPISODES, cli_score_max)
        base = {"commands": base_commands, "runs": {k: [] for k in base_commands}}
        for n in sizes:
            row = _run_size(tmp, n, cli_score_max, base)
            results["sizes"][n] = row
            print(json.dumps({n: row}), flush=True)
        for key, runs in base["runs"].items():  # every baseline run of the whole benchmark
            if runs:
                cpu = [r["cpu_s"] for r in runs]
                fixed[key]["cpu_s_median_all_runs"] = round(float(np.median(cpu)), 3)
                fixed[key]["runs_all"] = len(runs) + fixed[key].get("repeats", 1)
        results["fixed_cost"] = {"episodes": BASE_EPISODES, **fixed}
        print(json.dumps({"fixed_cost": fixed}), flush=True)
        ref_n = max((n for n in sizes if n <= 1000), default=None)
        if ref_n:
            root = build_dataset(tmp / "ref", ref_n)
            cal = tmp / f"cal{ref_n}.json"
            results["vs_holding_all"] = _compare_reference(root, cal, ref_n)
        largest = results["sizes"][max(sizes)]
        rows = results["sizes"].values()
        raw = [r["calibrate"]["cpu_us_per_frame"] for r in rows]
        net = [r["calibrate"]["net_cpu_us_per_frame"] for r in rows]
        score_key = "score" if all("score" in r for r in rows) else "stream_score"
        both = [
            r["calibrate"]["net_cpu_us_per_frame"] + r[score_key]["net_cpu_us_per_frame"]
            for r in rows
        ]
        results["net_cpu_us_per_frame"] = {
            "calibrate": dict(zip(results["sizes"], net, strict=True)),
            f"calibrate_plus_{score_key}": dict(zip(results["sizes"], both, strict=True)),
            "calibrate_max_over_min": round(max(net) / min(net), 3) if min(net) > 0 else None,
            f"calibrate_plus_{score_key}_max_over_min": (
                round(max(both) / min(both), 3) if min(both) > 0 else None
            ),
        }
        results["targets"] = {
            "calibrate_rss_lt_500MB_at_largest": largest["calibrate"]["peak_rss_mb"]
            < TARGET_RSS_MB,
            "stream_score_rss_lt_500MB_at_largest": largest["stream_score"]["peak_rss_mb"]
            < TARGET_RSS_MB,
            "calibrate_cpu_per_frame_within_1.5x_all_sizes": max(raw) / min(raw) <= 1.5,
            "calibrate_net_cpu_per_frame_within_1.5x_all_sizes": (
                max(net) / min(net) <= 1.5 if min(net) > 0 else None
            ),
            f"calibrate_plus_{score_key}_net_within_1.5x_all_sizes": (
                max(both) / min(both) <= 1.5 if min(both) > 0 else None
            ),
        }
        return results
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--stream-score":
        stream_score(*sys.argv[2:])
    else:
        print(json.dumps(main(quick="--quick" in sys.argv), indent=2))
