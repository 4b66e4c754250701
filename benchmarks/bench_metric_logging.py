"""Logging one training curve to MLflow: every step vs :func:`flows.tracking.curve_points`.

Issue 15's quick pair (one task, 12 policies of 32,000 steps) found the flow process's
logging thread 405 s in metric calls, competing with the two stage workers for two cores.
This logs one such curve (``losses.csv``'s five metrics per step) into a fresh sqlite
store both ways, in one run, through the flow's own :class:`flows.tracking.Tracker`:

    .venv/bin/python -m benchmarks metric_logging            # 32,000 steps
    .venv/bin/python -m benchmarks metric_logging --quick    # 4,000 steps
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

METRICS = ("loss", "weight_mean", "weight_max", "pad_fraction", "lr")


def _curve(steps: int) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    return pd.DataFrame(
        {"step": np.arange(1, steps + 1), **{m: rng.random(steps) for m in METRICS}}
    )


def _every_step(losses: pd.DataFrame) -> list[tuple[int, dict[str, float]]]:
    """What the flow logged before (one point per step and metric)."""
    cols = [c for c in losses.columns if c != "step"]
    return [
        (int(r["step"]), {f"train/{k}": float(r[k]) for k in cols}) for _, r in losses.iterrows()
    ]


def main(quick: bool = False) -> dict:
    from flows.tracking import Tracker, curve_points

    steps = 4_000 if quick else 32_000
    losses = _curve(steps)
    with tempfile.TemporaryDirectory(prefix="csdw-bench-metrics-") as tmp:
        os.environ.pop("MLFLOW_TRACKING_URI", None)
        tracker = Tracker(f"sqlite:///{Path(tmp) / 'mlflow.db'}")
        warm = tracker.start_run("bench", "warm-up")  # store creation and migration
        tracker.log_metrics(warm, {"x": 1.0})
        out: dict = {"steps": steps, "metrics per step": len(METRICS)}
        for name, points in (("every step", _every_step), ("curve_points", curve_points)):
            run = tracker.start_run("bench", name)
            t0 = time.perf_counter()
            rows = points(losses)
            tracker.log_metric_history(run, rows)
            out[f"{name}: seconds"] = round(time.perf_counter() - t0, 2)
            out[f"{name}: points logged"] = len(
                tracker.client.get_metric_history(run, "train/loss")
            ) * len(METRICS)
        out["ratio curve_points / every step"] = round(
            out["curve_points: seconds"] / out["every step: seconds"], 4
        )
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(main(), indent=2))
