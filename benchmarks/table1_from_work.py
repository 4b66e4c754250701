"""Table 1 from the tasks whose evaluations have finished in a pipeline work directory.

A quick or full run takes long on two cores; this builds the report's tables
(``csdw_core.report``: hierarchical bootstrap cells, paired McNemar + Holm over the
rows present, the paper-pattern lines) from the finished ``evaluate`` stage
directories of the tasks where every (setting, training seed) policy has all its
trials, while the run goes on or after it was stopped. Holm's correction then runs
over the present tasks' rows only, so its p-values are not those of the full table.

Usage: ``.venv/bin/python -m benchmarks.table1_from_work WORK_DIR OUT_DIR``
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd

from csdw_core.constants import TASKS
from csdw_core.report import cell_table, paired_table, plot_seed_rates, table1_markdown


def finished_trials(work: Path) -> pd.DataFrame:
    """Every finished evaluate stage's trials, with ``task``, ``setting``, ``train_seed``."""
    frames = []
    for ev in sorted(work.glob("*/evaluate-*/eval/eval.json")):
        if not (ev.parent.parent / "_SUCCESS.json").is_file():
            continue
        meta = json.loads(ev.read_text())
        train_dir = Path(meta["policy_dir"]).parent
        seed = json.loads((train_dir / "train_config.json").read_text())["train_config"]["seed"]
        trials = pd.read_parquet(ev.parent / "trials.parquet")
        frames.append(
            trials.assign(task=meta["task"], setting=meta["setting"], train_seed=int(seed))
        )
    if not frames:
        return pd.DataFrame()
    return pd.concat(frames, ignore_index=True)


def complete_tasks(trials: pd.DataFrame, trials_per_policy: int) -> list[str]:
    """Tasks where every (setting, seed) present has ``trials_per_policy`` trials and all settings ran."""
    counts = trials.groupby(["task", "setting", "train_seed"]).size()
    settings = set(trials.setting)
    done = []
    for task in TASKS:
        if task not in set(trials.task):
            continue
        c = counts.loc[task]
        seeds = set(c.index.get_level_values("train_seed"))
        if (c == trials_per_policy).all() and len(c) == len(settings) * len(seeds):
            done.append(task)
    return done


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    work, out = Path(argv[0]), Path(argv[1])
    trials = finished_trials(work)
    if trials.empty:
        print(f"no finished evaluate stage under {work}", file=sys.stderr)
        return 2
    per_policy = int(trials.groupby(["task", "setting", "train_seed"]).size().max())
    tasks = complete_tasks(trials, per_policy)
    trials = trials[trials.task.isin(tasks)]
    cells = cell_table(trials, tasks)
    paired = paired_table(trials, tasks)
    title = f"finished tasks of {work}: {', '.join(tasks)} (Holm over these tasks' rows only)"
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(table1_markdown(cells, paired, tasks, title=title) + "\n")
    cells.to_csv(out / "cells.csv", index=False)
    paired.to_csv(out / "paired.csv", index=False)
    plot_seed_rates(cells, tasks, out / "seed_rates.png")
    print(out / "table.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
