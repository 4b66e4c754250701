"""Scoring throughput at the paper's scale: vectorised CSDW vs the literal per-frame oracle.

A synthetic bimanual dataset (default 1,044 episodes x 1,500 frames x 14 paired
channels: two leader/follower arms of ``tests/core/synthetic.py``, first-order
lag, quantised encoders, steady offset, a gripper hold) is generated episode by
episode while it is scored, so memory stays bounded. Reported:

* channel-frames/s of :func:`csdw_core.scoring.score_episode` on one core with the
  compiled engine (``engine="numba"``; process CPU time, which the other jobs of a
  shared machine inflate less than wall time; the wall-time rate is reported too),
  generation excluded; loading numba (import and machine code) is timed apart;
* the same for the oracle (``tests/core/oracle.py``) on a subset, and the ratio;
* the largest difference between the two on that subset (must be < 1e-9);
* calibration time on the first episodes, and the process's peak RSS;
* the previous implementation (``csdw_core/scoring.py`` at commit
  :data:`PREVIOUS_COMMIT`, loaded with ``git show``) against the current one's two
  engines (numpy and numba) on the same episodes, interleaved, best of 3, in this
  run: the rate ratios and their largest difference (bit-identical expected).
  Skipped when git history is unavailable.
"""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

import numpy as np

_TESTS_CORE = Path(__file__).resolve().parents[1] / "tests" / "core"
if str(_TESTS_CORE) not in sys.path:
    sys.path.insert(0, str(_TESTS_CORE))

import oracle  # noqa: E402
import synthetic as syn  # noqa: E402

from csdw_core.calibration import calibrate  # noqa: E402
from csdw_core.config import CsdwConfig  # noqa: E402
from csdw_core.episodes import Episode  # noqa: E402
from csdw_core.scoring import score_episode  # noqa: E402

NAMES = [f"{arm}_{n}" for arm in ("left", "right") for n in syn.LEADER_FOLLOWER_NAMES]
GRIPPERS = [n.endswith("gripper") for n in NAMES]
TARGET_RATE = 10e6
TARGET_RATIO = 100.0
TARGET_RSS = 2 * 1024**3
PREVIOUS_COMMIT = "11d6b05"
"""The scoring before issue 16 (``git show PREVIOUS_COMMIT:csdw_core/scoring.py``)."""


def _previous_scoring():
    """The previous ``csdw_core.scoring`` as a module, or None without git history."""
    import importlib.util
    import subprocess
    import tempfile

    root = Path(__file__).resolve().parents[1]
    try:
        src = subprocess.run(
            ["git", "show", f"{PREVIOUS_COMMIT}:csdw_core/scoring.py"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.mkdtemp(prefix="csdw_prev_")) / "scoring_previous.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("scoring_previous", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def compare_previous(calib, cfg, num_eps: int, num_frames: int, repeats: int = 3) -> dict:
    """Previous scoring vs the current engines, interleaved, best of ``repeats`` (CPU time)."""
    prev = _previous_scoring()
    if prev is None:
        return {"skipped": "no git history"}
    eps = [bimanual_episode(10_000 + i, num_frames) for i in range(num_eps)]
    runs = {
        "previous": prev.score_episode,
        "numpy": lambda ep, c, f: score_episode(ep, c, f, engine="numpy"),
        "numba": lambda ep, c, f: score_episode(ep, c, f, engine="numba"),
    }
    runs["numba"](eps[0], calib, cfg)  # load numba before timing
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeats):
        for name, fn in runs.items():
            c0 = time.process_time()
            for ep in eps:
                fn(ep, calib, cfg)
            best[name] = min(best[name], time.process_time() - c0)
    diff = 0.0
    for ep in eps:
        want = prev.score_episode(ep, calib, cfg)
        for name in ("numpy", "numba"):
            got = runs[name](ep, calib, cfg)
            diff = max(
                diff,
                *(
                    float(np.max(np.abs(getattr(want, k) - getattr(got, k))))
                    for k in ("X", "E", "r", "C_r", "C_l", "C_e", "score", "weight")
                ),
            )
    cf = num_eps * num_frames * len(NAMES)
    return {
        "episodes": num_eps,
        "repeats": f"best of {repeats}, interleaved",
        "previous_channel_frames_per_s_cpu": round(cf / best["previous"]),
        "numpy_channel_frames_per_s_cpu": round(cf / best["numpy"]),
        "numba_channel_frames_per_s_cpu": round(cf / best["numba"]),
        "numpy_over_previous": round(best["previous"] / best["numpy"], 3),
        "numba_over_previous": round(best["previous"] / best["numba"], 3),
        "max_abs_diff": diff,
    }


def bimanual_episode(index: int, num_frames: int) -> Episode:
    """One ``(T, 14)`` episode: two independent leader/follower arms."""
    left, _, _ = syn.leader_follower(num_frames, seed=2 * index)
    right, _, _ = syn.leader_follower(num_frames, seed=2 * index + 1)
    return Episode(
        episode_index=index,
        command=np.hstack([left.command, right.command]),
        state=np.hstack([left.state, right.state]),
    )


def _peak_rss() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def main(quick: bool = False) -> dict:
    num_eps = 60 if quick else 1044
    num_frames = 1500
    num_cal = 10 if quick else 40
    oracle_frames = 100 if quick else 300
    cfg = CsdwConfig()
    try:
        from rich.progress import Progress
    except ImportError:  # pragma: no cover
        Progress = None

    t0 = time.perf_counter()
    cal_eps = [bimanual_episode(i, num_frames) for i in range(num_cal)]
    c0 = time.process_time()
    calib = calibrate(cal_eps, NAMES, GRIPPERS, syn.FPS, cfg)
    cal_cpu = time.process_time() - c0
    del cal_eps

    c0 = time.process_time()
    score_episode(bimanual_episode(num_eps + 2, 200), calib, cfg, engine="numba")
    numba_load_cpu = time.process_time() - c0
    score_cpu = 0.0
    score_wall = 0.0
    weights_above = 0
    frames = 0
    progress = Progress(transient=True) if Progress else None
    if progress:
        progress.start()
        task = progress.add_task("scoring", total=num_eps)
    for i in range(num_eps):
        ep = bimanual_episode(i, num_frames)
        c0, w0 = time.process_time(), time.perf_counter()
        fs = score_episode(ep, calib, cfg, engine="numba")
        score_cpu += time.process_time() - c0
        score_wall += time.perf_counter() - w0
        weights_above += int((fs.weight > 1.2).sum())
        frames += ep.num_frames
        if progress:
            progress.advance(task)
    if progress:
        progress.stop()
    channel_frames = frames * len(NAMES)

    sub = bimanual_episode(num_eps + 1, num_frames)
    sub = Episode(
        episode_index=sub.episode_index,
        command=sub.command[:oracle_frames],
        state=sub.state[:oracle_frames],
    )
    c0 = time.process_time()
    want = oracle.oracle_frames(sub.command, sub.state, calib, cfg)
    oracle_cpu = time.process_time() - c0
    got = score_episode(sub, calib, cfg, engine="numba")
    max_diff = max(
        float(np.max(np.abs(np.asarray(want[k]) - getattr(got, k))))
        for k in ("X", "E", "r", "C_r", "C_l", "C_e", "score", "weight")
    )
    vs_previous = compare_previous(calib, cfg, 10 if quick else 60, num_frames)
    rate = channel_frames / score_cpu
    oracle_rate = oracle_frames * len(NAMES) / oracle_cpu
    peak = _peak_rss()
    return {
        "episodes": num_eps,
        "frames_per_episode": num_frames,
        "channels": len(NAMES),
        "channel_frames": channel_frames,
        "engine": "numba",
        "numba_load_cpu_s": round(numba_load_cpu, 3),
        "score_cpu_s": round(score_cpu, 3),
        "channel_frames_per_s_cpu": round(rate),
        "channel_frames_per_s_wall": round(channel_frames / score_wall),
        "oracle_channel_frames": oracle_frames * len(NAMES),
        "oracle_channel_frames_per_s_cpu": round(oracle_rate),
        "ratio_vs_oracle": round(rate / oracle_rate, 1),
        "oracle_max_abs_diff": max_diff,
        "calibration_episodes": num_cal,
        "calibration_cpu_s": round(cal_cpu, 3),
        "fraction_weight_above_1.2": round(weights_above / frames, 4),
        "vs_previous_implementation": vs_previous,
        "peak_rss_mb": round(peak / 1024**2, 1),
        "total_wall_s": round(time.perf_counter() - t0, 1),
        "targets": {
            "rate_ge_10M": rate >= TARGET_RATE,
            "ratio_ge_100": rate / oracle_rate >= TARGET_RATIO,
            "peak_rss_lt_2GB": peak < TARGET_RSS,
            "oracle_match_1e-9": max_diff < 1e-9,
        },
    }


if __name__ == "__main__":
    import json

    print(json.dumps(main(quick="--quick" in sys.argv), indent=2))
