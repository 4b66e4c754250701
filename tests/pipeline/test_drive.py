"""drive() on the tiny profile end to end, in one process, without Prefect or MLflow."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

_SCRIPT = r"""
import json, sys
from csdw_core.pipeline.config import PipelineConfig
from csdw_core.pipeline.driver import InlineExecutor, NoHooks, drive

class Recorder(NoHooks):
    def __init__(self):
        self.cached = []
    def stage_done(self, task, stage, result, params):
        self.cached.append(result.cached)
    def policy_done(self, task, setting, seed, trained, summary, evals):
        self.cached += [trained.cached, summary.cached] + [e.cached for e in evals]

cfg = PipelineConfig(**json.loads(sys.argv[1]))
runs = []
for _ in range(2):
    hooks = Recorder()
    report = drive(cfg, InlineExecutor(), hooks)
    runs.append({"report": report.model_dump(mode="json"), "cached": hooks.cached})
heavy = sorted(m for m in ("prefect", "mlflow", "prefect_dask") if m in sys.modules)
print(json.dumps({"first": runs[0], "again": runs[1], "imported": heavy}))
"""


def test_drive_tiny_without_prefect_or_mlflow(tmp_path):
    config = {
        "profile": "tiny",
        "source": {"kind": "sim", "tasks": ["package_transfer"], "episodes": 2},
        "train": {"steps": 4, "batch_size": 8},
        "evaluation": {"trials": 1},
        "work_dir": str(tmp_path / "work"),
        "report_dir": str(tmp_path / "report"),
    }
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, json.dumps(config)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["imported"] == [], f"the direct run imported {out['imported']}"
    first, again = out["first"]["report"], out["again"]["report"]
    assert not any(out["first"]["cached"]), "a fresh work dir reused a stage"
    # 6 data stages + 4 policies x (train, one evaluation chunk, summary)
    assert all(out["again"]["cached"]) and len(out["again"]["cached"]) == 6 + 4 * 3
    # every (task, setting) evaluated, on the same trial seed for every setting
    trials = __import__("pandas").read_parquet(tmp_path / "report" / "trials.parquet")
    assert sorted(set(zip(trials.task, trials.setting, strict=True))) == sorted(
        (t, s) for t in ("package_transfer",) for s in ("state", "command", "hybrid", "csdw")
    )
    assert trials.groupby("task")["seed"].nunique().eq(1).all()
    assert {r["setting"] for r in first["table"]} == {"state", "command", "hybrid", "csdw"}
    assert (tmp_path / "report" / "table.md").read_text() == again["markdown"]
    # the second run reused every stage: same table, no stage directory added
    assert again["table"] == first["table"]
    work = tmp_path / "work" / "package_transfer"
    stages = {p.name.split("-")[0] for p in work.iterdir() if not p.name.startswith(".")}
    assert stages == {
        "simulate",
        "ingest",
        "calibrate",
        "score",
        "weights",
        "diagnostics",
        "labels",
        "train",
        "evaluate",
        "summary",
    }
    assert len(list(work.glob("train-*"))) == 4


def test_stage_pool_and_direct_processes_refuse_bad_counts(tmp_path):
    import pytest

    from csdw_core.pipeline import PipelineConfig, workers
    from csdw_core.pipeline.driver import run_direct

    with pytest.raises(ValueError, match="at least one worker"):
        workers.start_pool(0)
    cfg = PipelineConfig(profile="tiny", work_dir=str(tmp_path / "w"))
    with pytest.raises(ValueError, match="processes must be >= 0"):
        run_direct(cfg, processes=-1)
    assert not (tmp_path / "w").exists()


def test_process_executor_sends_only_heavy_stages_to_the_pool():
    from concurrent.futures import Future
    from types import SimpleNamespace

    from csdw_core.pipeline import workers

    class Pool:
        def __init__(self):
            self.stages, self.down = [], False

        def submit(self, fn, stage, *args):
            self.stages.append(stage)
            f = Future()
            f.set_result(stage)
            return f

        def shutdown(self, cancel_futures=False):
            self.down = True

    pool, calls = Pool(), []
    inline = lambda stage, *a: calls.append(stage) or stage  # noqa: E731
    with workers.ProcessExecutor(inline, pool=pool) as ex:
        assert ex.map("train", "w", "g", [1, 2]) == ["train", "train"]
        assert ex.run("evaluate", "w", "g", 1) == "evaluate"
        assert ex.map("score", "w", "g", [1, 2]) == ["score", "score"]
        assert ex.run("calibrate", "w", "g", 1) == "calibrate"
        # simulation and replays go from MIN_POOLED_SEEDS seeds a run (a tiny chunk stays here)
        big, small = (SimpleNamespace(seeds=tuple(range(n))) for n in (workers.MIN_POOLED_SEEDS, 2))
        assert ex.map("simulate", "w", "g", [big, small]) == ["simulate", "simulate"]
        assert ex.run("replay", "w", "g", small) == "replay"
    assert pool.stages == ["train", "train", "evaluate", "simulate"]
    assert calls == ["score", "score", "calibrate", "simulate", "replay"]
    assert pool.down
