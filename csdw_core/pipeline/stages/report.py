"""Stage ``report``: what every run produced, for any source, as markdown, figures and HTML.

Not keyed: it is cheap and always reflects the run that called it. Into its
output directory (the config's ``report_dir``) it writes, per task (a sim task or
the MCAP / LeRobot source's name):

* the calibration table (per channel: ranges, polarity, response time, noise
  floor, active or why not),
* the weight distribution (``<task>_weights_hist.png`` and its statistics) and the
  Hybrid fraction, per-episode weight timelines with the per-term split
  (``<task>_weight_terms.png``),
* the training curve of every setting and seed (``<task>_training.png``),
* the offline evaluation on held-out episodes when the driver ran one
  (``<task>_offline.png``, ``<task>_offline.csv``),

and, when rollouts were run (sim), Table 1 with hierarchical intervals, the
paired-difference table (``table.csv``, ``paired.csv``, ``trials.parquet``,
``gains.png``, ``seed_rates.png``). Everything is in ``table.md`` and in the one
offline page ``index.html`` (figures beside it, links to MLflow runs when given).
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
CODE = ("report.py", "report_html.py", "stats.py", "pipeline/stages/report.py")
RESUMABLE = False
TIMELINE_EPISODES = 4
"""Episodes drawn in the per-episode weight timelines (the first ones by index)."""


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PolicyTrials(_Frozen):
    """The pooled trials of one trained policy."""

    task: str
    setting: str
    train_seed: int
    trials: Path


class TrainedRun(_Frozen):
    """One training run's loss curve."""

    setting: str
    train_seed: int
    history: Path
    """``losses.csv``."""


class OfflineRun(_Frozen):
    """One policy's held-out errors (stage ``offline_eval``)."""

    setting: str
    train_seed: int
    errors: Path
    """``errors.parquet``."""


class TaskData(_Frozen):
    """What the report shows about one task's data, weights and training."""

    task: str
    calibration: Path
    """``calibration.json``."""
    weights: Path
    """``weights.parquet``."""
    profile_weights: tuple[float, float, float] = (0.5, 0.25, 0.25)
    """``(a_r, a_l, a_e)`` of the score (CsdwConfig.profile_weights)."""
    gamma: float = 1.0
    """Weight scale ``w_t = 1 + gamma * score``."""
    runs: tuple[TrainedRun, ...] = ()
    offline: tuple[OfflineRun, ...] = ()
    held_out: tuple[int, ...] = ()
    """Episodes held out from training (the offline evaluation's)."""
    offline_note: str | None = None
    """Why there is no offline evaluation (None: there is one, or rollouts replace it)."""


class Params(StageParams):
    title: str
    """Heading of the table (e.g. the profile)."""
    policies: tuple[PolicyTrials, ...] = ()
    """Every evaluated policy."""
    localisation: dict[str, Localisation] = Field(default_factory=dict)
    """Per task, where the weight falls (simulated data)."""
    tasks: tuple[TaskData, ...] = ()
    """Per task, its calibration, weights, training curves and offline evaluation."""
    links: dict[str, str] = Field(default_factory=dict)
    """Run name -> MLflow run URI or UI link, listed at the top of ``index.html`` (optional;
    the flow fills it)."""


class Result(StageResult):
    markdown: str
    files: list[Path]
    report_dir: Path
    table: list[dict[str, Any]]
    """Table 1 cells (rollouts)."""
    offline: list[dict[str, Any]] = Field(default_factory=list)
    """Offline evaluation rows (``task, setting, target, subset, mse, ci_low, ci_high, ...``)."""
    html: Path | None = None
    """``index.html``."""


def label(params: Params) -> str:
    return params.title


Section = tuple[str, str, list[tuple[str, str]]]


def _task_sections(data: TaskData, out: Path) -> tuple[list[Section], list[Path], pd.DataFrame]:
    from csdw_core.io.atomic import atomic_path
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.weights_io import read_weights
    from csdw_core.report import (
        calibration_markdown,
        offline_markdown,
        offline_table,
        plot_offline_errors,
        plot_training_curves,
        plot_weight_histogram,
        plot_weight_terms,
        training_curves,
        training_markdown,
        weight_stats,
        weights_markdown,
    )

    t = data.task
    sections: list[Section] = []
    files: list[Path] = []
    calib = load_calibration(data.calibration).model_dump(mode="json")
    sections.append((f"{t}: calibration", calibration_markdown(calib), []))

    frame, meta = read_weights(data.weights)
    stats = weight_stats(frame)
    hist = plot_weight_histogram(frame, out / f"{t}_weights_hist.png", title=f"{t}: w_t")
    eps = sorted(int(e) for e in frame["episode_index"].unique())[:TIMELINE_EPISODES]
    terms = plot_weight_terms(
        frame,
        out / f"{t}_weight_terms.png",
        episodes=eps,
        profile_weights=data.profile_weights,
        gamma=float(meta.get("gamma", data.gamma)),
        title=f"{t}: weight timelines, episodes {eps}",
    )
    files += [hist, terms]
    sections.append(
        (
            f"{t}: weights",
            weights_markdown(stats, float(meta["threshold"])),
            [
                (hist.name, "Distribution of w_t, Hybrid command frames in red (log counts)"),
                (terms.name, "Per-episode score terms (stacked), score and Hybrid frames"),
            ],
        )
    )

    curves = training_curves([(r.setting, r.train_seed, r.history) for r in data.runs])
    if not curves.empty:
        fig = plot_training_curves(curves, out / f"{t}_training.png", title=f"{t}: training")
        files.append(fig)
        sections.append(
            (f"{t}: training", training_markdown(curves), [(fig.name, "Loss per setting")])
        )

    table = pd.DataFrame()
    if data.offline:
        errors = pd.concat(
            [
                pd.read_parquet(r.errors).assign(setting=r.setting, train_seed=r.train_seed)
                for r in data.offline
            ],
            ignore_index=True,
        )
        table = offline_table(errors)
        csv = out / f"{t}_offline.csv"
        with atomic_path(csv, overwrite=True) as tmp:
            table.to_csv(tmp, index=False)
        fig = plot_offline_errors(table, out / f"{t}_offline.png", title=f"{t}: held-out error")
        files += [csv, fig]
        sections.append(
            (
                f"{t}: offline evaluation",
                offline_markdown(table, data.held_out),
                [(fig.name, "Held-out action error per setting and frame subset, 95% CI")],
            )
        )
        table = table.assign(task=t)
    elif data.offline_note:
        sections.append((f"{t}: offline evaluation", data.offline_note + "\n", []))
    return sections, files, table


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
    from csdw_core.report_html import write_html

    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    table: list[dict[str, Any]] = []
    sections: list[Section] = []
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
        seeds = plot_seed_rates(cells, tasks, out / "seed_rates.png")
        files += [out / "table.csv", out / "paired.csv", out / "trials.parquet", seeds]
        figures = [(seeds.name, "Per training seed rates, mean and 95% CI")]
        if not paired.empty:  # one setting alone has no paired difference to draw
            gains = plot_gains(paired, tasks, out / "gains.png")
            files.append(gains)
            figures.insert(0, (gains.name, "Paired differences per task, 95% CI; red: the paper's"))
        table = json.loads(cells.to_json(orient="records"))
        sections.append(("Rollouts: stage success (Table 1)", md, figures))
    else:
        md = (
            "No rollouts were run (no evaluation task for this data source); "
            "settings are compared offline on held-out episodes below.\n"
        )
        sections.append(("Rollouts", md, []))
    loc = localisation_markdown({k: v.model_dump() for k, v in params.localisation.items()})
    if loc:
        md += "\n" + loc
        sections.append(("Where the weights fall", loc, []))
    offline_rows: list[pd.DataFrame] = []
    for data in params.tasks:
        task_sections, task_files, off = _task_sections(data, out)
        sections += task_sections
        files += task_files
        md += "".join(f"\n## {h}\n\n{body}" for h, body, _ in task_sections)
        if not off.empty:
            offline_rows.append(off)
    write_text_atomic(out / "table.md", md, overwrite=True)
    files.append(out / "table.md")
    page = write_html(out, f"CSDW report: {params.title}", sections, params.links)
    files.append(page)
    offline = json.loads(pd.concat(offline_rows).to_json(orient="records")) if offline_rows else []
    return Result(markdown=md, files=files, report_dir=out, table=table, offline=offline, html=page)
