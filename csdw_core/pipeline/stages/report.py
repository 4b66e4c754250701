"""Stage ``report``: the Table-1-style table, trials and figures of every evaluated policy.

Not keyed: it is cheap and always reflects the run that called it. It writes
``table.md`` (Table 1 with hierarchical intervals, the paired-difference table
and what they show, all computed), ``table.csv``, ``paired.csv``,
``trials.parquet``, ``gains.png`` and ``seed_rates.png`` into its output
directory (the config's ``report_dir``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd
from pydantic import BaseModel, ConfigDict, Field

from csdw_core.pipeline.stages.base import StageParams, StageResult
from csdw_core.pipeline.stages.diagnostics import Localisation

NAME = "report"
CODE = ("report.py", "stats.py", "pipeline/stages/report.py")
RESUMABLE = False


class PolicyTrials(BaseModel):
    """The pooled trials of one trained policy."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    task: str
    setting: str
    train_seed: int
    trials: Path


class Params(StageParams):
    title: str
    """Heading of the table (e.g. the profile)."""
    policies: tuple[PolicyTrials, ...] = ()
    """Every evaluated policy."""
    localisation: dict[str, Localisation] = Field(default_factory=dict)
    """Per task, where the weight falls (simulated data)."""


class Result(StageResult):
    markdown: str
    files: list[Path]
    report_dir: Path
    table: list[dict[str, Any]]


def label(params: Params) -> str:
    return params.title


def run(params: Params, out: Path) -> Result:
    from csdw_core.io.atomic import write_text_atomic
    from csdw_core.report import (
        cell_table,
        localisation_markdown,
        paired_table,
        plot_gains,
        plot_seed_rates,
        table1_markdown,
    )

    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    table: list[dict[str, Any]] = []
    if params.policies:
        trials = pd.concat(
            [
                pd.read_parquet(p.trials).assign(
                    task=p.task, setting=p.setting, train_seed=p.train_seed
                )
                for p in params.policies
            ],
            ignore_index=True,
        )
        tasks = list(dict.fromkeys(trials["task"]))
        cells = cell_table(trials, tasks)
        paired = paired_table(trials, tasks)
        md = table1_markdown(cells, paired, tasks, title=params.title)
        cells.to_csv(out / "table.csv", index=False)
        paired.to_csv(out / "paired.csv", index=False)
        trials.to_parquet(out / "trials.parquet", index=False)
        files += [
            out / "table.csv",
            out / "paired.csv",
            out / "trials.parquet",
            plot_gains(paired, tasks, out / "gains.png"),
            plot_seed_rates(cells, tasks, out / "seed_rates.png"),
        ]
        table = json.loads(cells.to_json(orient="records"))
    else:
        md = "No rollouts were run (no evaluation task for this data source).\n"
    loc = localisation_markdown({k: v.model_dump() for k, v in params.localisation.items()})
    if loc:
        md += "\n" + loc
    write_text_atomic(out / "table.md", md, overwrite=True)
    files.append(out / "table.md")
    return Result(markdown=md, files=files, report_dir=out, table=table)
