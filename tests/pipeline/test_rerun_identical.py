"""Two runs of one config from nothing give byte-identical trials and weights (issue 12 item 2).

The runs differ in everything that must not matter: separate processes with
different ``PYTHONHASHSEED``, separate work directories, and one runs its
mapped stages inline while the other runs them two at a time in threads (what
Prefect's thread runner does), so training and evaluation of different
policies overlap in one process. Training is long enough to write and rotate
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
ex = Threaded() if sys.argv[2] == "threads" else driver.InlineExecutor()
driver.drive(cfg, ex, driver.NoHooks())
"""


def _run(tmp: Path, name: str, executor: str, hash_seed: str) -> Path:
    config = {
        "profile": "tiny",
        "source": {"kind": "sim", "tasks": ["cable_insertion"], "episodes": 3},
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
    a = _run(tmp_path, "a", "inline", "1")
    b = _run(tmp_path, "b", "threads", "2")
    for pattern in (
        "*/train-*/policy/model.safetensors",
        "*/train-*/checkpoints/step_*/*.safetensors",
        "*/evaluate-*/eval/trials.parquet",
        "*/summary-*/trials.parquet",
    ):
        da, db = _digests(a, pattern), _digests(b, pattern)
        assert da, f"the run wrote no {pattern}"
        # the same stage keys (content and code), hence the same relative paths, and the same bytes
        assert da == db, f"{pattern} differs between the runs"
    ta, tb = (p / "report" / "trials.parquet" for p in (a, b))
    assert ta.read_bytes() == tb.read_bytes()
    # two settings x 4 trials, both evaluation chunks of each policy
    assert len(_digests(a, "*/evaluate-*/eval/trials.parquet")) == 4
    timings = [
        json.loads(p.read_text())["trial_wall_s"]
        for p in sorted((a / "work").glob("*/evaluate-*/eval/eval.json"))
    ]
    assert all(len(t) == 2 and all(w > 0 for w in t) for t in timings)
