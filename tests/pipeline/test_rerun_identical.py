"""Two runs of one config from nothing give byte-identical trials and weights (issue 12 item 2).

The runs differ in everything that must not matter: separate processes with
different ``PYTHONHASHSEED``, separate work directories, and one runs its
mapped stages inline, another two at a time in threads (what Prefect's thread
runner does), so training and evaluation of different policies overlap in one
process, and a third in two spawned stage worker processes (the flow's stage
pool, and ``run_direct(processes=2)``), simulation included. Training is long enough to write and rotate
checkpoints, and the evaluation is cut into chunks as the quick profile does.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]

_SCRIPT = r"""
import json, sys
from concurrent.futures import ThreadPoolExecutor
from csdw_core.pipeline.config import PipelineConfig
from csdw_core.pipeline import driver

class Threaded(driver.InlineExecutor):
    def __init__(self):
        self.pool = ThreadPoolExecutor(2)
    def map(self, stage, work, group, params):
        futures = [self.pool.submit(driver.execute, stage, work, group, p) for p in params]
        return [f.result() for f in futures]

cfg = PipelineConfig(**json.loads(sys.argv[1]))
if sys.argv[2] == "processes":  # training and rollouts in two spawned stage workers
    driver.run_direct(cfg, processes=2)
else:
    ex = Threaded() if sys.argv[2] == "threads" else driver.InlineExecutor()
    driver.drive(cfg, ex, driver.NoHooks())
"""


def _run(tmp: Path, name: str, executor: str, hash_seed: str) -> Path:
    config = {
        "profile": "tiny",
        # one chunk of MIN_POOLED_SEEDS demonstrations: the processes run simulates in a worker
        "source": {"kind": "sim", "tasks": ["cable_insertion"], "episodes": 5},
        "chunk_episodes": 5,
        "train": {
            "settings": ["command", "csdw"],
            "steps": 60,
            "batch_size": 16,
            "checkpoint_every": 20,
            "keep_checkpoints": 1,
        },
        "evaluation": {"trials": 4, "chunk": 2, "videos": 0},
        "work_dir": str(tmp / name / "work"),
        "report_dir": str(tmp / name / "report"),
    }
    env = {**os.environ, "PYTHONHASHSEED": hash_seed, "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, json.dumps(config), executor],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return tmp / name


def _digests(root: Path, pattern: str) -> dict[str, str]:
    """Stage-relative path -> sha256 of every file matching ``pattern`` under the work dir."""
    work = root / "work"
    return {
        str(p.relative_to(work)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(work.glob(pattern))
    }


def test_two_runs_from_nothing_give_byte_identical_trials_and_weights(tmp_path):
    from csdw_core.pipeline import workers

    assert workers.MIN_POOLED_SEEDS <= 5, "the config's chunk must go to a worker"
    a = _run(tmp_path, "a", "inline", "1")
    b = _run(tmp_path, "b", "threads", "2")
    c = _run(tmp_path, "c", "processes", "3")
    for pattern in (
        "*/simulate-*/**/*.mcap",
        "*/train-*/policy/model.safetensors",
        "*/train-*/checkpoints/step_*/*.safetensors",
        "*/evaluate-*/eval/trials.parquet",
        "*/summary-*/trials.parquet",
    ):
        da = _digests(a, pattern)
        assert da, f"the run wrote no {pattern}"
        # the same stage keys (content and code), hence the same relative paths, and the same bytes
        for other in (b, c):
            assert _digests(other, pattern) == da, f"{pattern} differs in run {other.name}"
    ta = (a / "report" / "trials.parquet").read_bytes()
    assert all((p / "report" / "trials.parquet").read_bytes() == ta for p in (b, c))
    # two settings x 4 trials, both evaluation chunks of each policy
    assert len(_digests(a, "*/evaluate-*/eval/trials.parquet")) == 4
    timings = [
        json.loads(p.read_text())["trial_wall_s"]
        for p in sorted((a / "work").glob("*/evaluate-*/eval/eval.json"))
    ]
    assert all(len(t) == 2 and all(w > 0 for w in t) for t in timings)
