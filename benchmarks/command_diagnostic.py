"""Command-only validation diagnostic (issue 12): one task, the Command setting, training seed 0.

Builds a one-task ``PipelineConfig`` that trains only the Command policy and rolls it
out on **validation seeds** (``evaluation.seed`` = 50000 by default, disjoint from the
evaluation seeds 10000-10049 of Table 1; ``validation_seed`` moved out of the way), runs it
with the direct driver (no Prefect, no MLflow) and prints the stage success rates and the
stage times as one JSON line. Policy and training hyperparameters are what a diagnostic
varies; whatever it leads to is then set for all four settings in the profile.

    .venv/bin/python -m benchmarks.command_diagnostic TASK WORK_DIR EPISODES STEPS TRIALS \\
        [POLICY_JSON [TRAIN_JSON]]

e.g. ``cable_insertion /tmp/d/c80s32 80 32000 40`` (2-4 min on a quiet core).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

VALIDATION_SEED = 50_000


def run(
    task: str,
    work: str,
    episodes: int,
    steps: int,
    trials: int,
    policy: dict | None = None,
    train: dict | None = None,
    seed: int = VALIDATION_SEED,
) -> dict:
    import pandas as pd

    from csdw_core.pipeline import driver
    from csdw_core.pipeline.config import PipelineConfig

    cfg = PipelineConfig.model_validate(
        {
            "source": {"kind": "sim", "tasks": [task], "episodes": episodes},
            "train": {
                "settings": ["command"],
                "seeds": [0],
                "steps": steps,
                "num_threads": 1,
                "policy": {"state_delta": True, **(policy or {})},
                **(train or {}),
            },
            "evaluation": {
                "trials": trials,
                "videos": 0,
                "chunk": 10,
                "seed": seed,
                "validation_seed": 900_000,
            },
            "chunk_episodes": 10,
            "work_dir": work,
            "report_dir": f"{work}/report",
        }
    )
    t0 = time.perf_counter()
    driver.drive(cfg, driver.InlineExecutor(), driver.NoHooks())
    wall = time.perf_counter() - t0
    trials_df = pd.read_parquet(Path(work) / "report" / "trials.parquet")
    rates = {
        c: round(float(trials_df[c].astype(float).mean()), 3)
        for c in ("alignment", "full_insertion", "pickup", "placement")
        if c in trials_df and trials_df[c].notna().all()
    }
    stage_s: dict[str, float] = {}
    for d in Path(work, task).iterdir():
        done = d / "_SUCCESS.json"
        if done.is_file():
            kind = d.name.split("-")[0]
            stage_s[kind] = round(
                stage_s.get(kind, 0.0) + json.loads(done.read_text())["seconds"], 1
            )
    return {
        "task": task,
        "episodes": episodes,
        "steps": steps,
        "policy": policy or {},
        "train": train or {},
        "seeds": [int(trials_df.seed.min()), int(trials_df.seed.max())],
        "trials": len(trials_df),
        "rates": rates,
        "wall_s": round(wall, 1),
        "stage_s": stage_s,
    }


if __name__ == "__main__":
    if len(sys.argv) not in (6, 7, 8):
        print(__doc__.split("\n\n")[2].strip(), file=sys.stderr)
        sys.exit(2)
    task, work = sys.argv[1], sys.argv[2]
    eps, steps, trials = (int(x) for x in sys.argv[3:6])
    extra = [json.loads(x) for x in sys.argv[6:]]
    print(json.dumps(run(task, work, eps, steps, trials, *extra)))
