"""Orchestration overhead: the pipeline through the Prefect flow + MLflow vs the same stages direct.

Both runs start from empty work directories in fresh Python processes (same
import costs), on the same profile: the baseline calls
:func:`csdw_core.pipeline.driver.run_direct` (no Prefect, no MLflow); the measured run
calls flow ``csdw`` with an ephemeral Prefect API and a sqlite MLflow store.
Both execute the same stage sequence (:func:`csdw_core.pipeline.driver.drive`), so the
ratio is what Prefect's task runs, the temporary API and MLflow logging cost.
The two runs must also produce identical trial outcomes.

    .venv/bin/python -m benchmarks orchestration            # profile small
    .venv/bin/python -m benchmarks orchestration --quick    # profile tiny
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]

_SCRIPT = r"""
import json, sys, time
from csdw_core.pipeline import PipelineConfig
cfg = PipelineConfig(**json.loads(sys.argv[2]))
t = time.perf_counter()
if sys.argv[1] == "direct":
    from csdw_core.pipeline.driver import run_direct
    run_direct(cfg)
else:
    from flows.pipeline import full_pipeline
    full_pipeline(cfg)
print(json.dumps({"seconds": time.perf_counter() - t}))
"""


def _run(mode: str, profile: str, root: Path) -> float:
    cfg = {
        "profile": profile,
        "work_dir": str(root / mode / "work"),
        "report_dir": str(root / mode / "report"),
        "evaluation": {"videos": 0},
    }
    env = dict(
        os.environ,
        PREFECT_HOME=str(root / mode / "prefect"),
        MLFLOW_TRACKING_URI=f"sqlite:///{root / mode / 'mlruns' / 'mlflow.db'}",
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="120",
    )
    (root / mode / "mlruns").mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, mode, json.dumps(cfg)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{mode} run failed:\n{proc.stderr[-4000:]}")
    return wall


def main(quick: bool = False) -> dict:
    profile = "tiny" if quick else "small"
    with tempfile.TemporaryDirectory(prefix="csdw-bench-orch-") as tmp:
        root = Path(tmp)
        direct = _run("direct", profile, root)
        flow = _run("flow", profile, root)
        a = pd.read_parquet(root / "direct" / "report" / "trials.parquet")
        b = pd.read_parquet(root / "flow" / "report" / "trials.parquet")
        same = a.drop(columns=["wall_s"], errors="ignore").equals(
            b.drop(columns=["wall_s"], errors="ignore")
        )
    return {
        "profile": profile,
        "direct_wall_s": round(direct, 1),
        "flow_wall_s": round(flow, 1),
        "ratio_flow_over_direct": round(flow / direct, 3),
        "target": "< 1.10",
        "identical_trial_outcomes": bool(same),
    }


if __name__ == "__main__":
    print(json.dumps(main(quick="--quick" in sys.argv), indent=2))
