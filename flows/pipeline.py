"""Flow ``csdw`` (deployment ``full-pipeline``): every stage a Prefect task, every result in MLflow.

(No ``from __future__ import annotations`` here: the served flow resolves its
parameter model from real annotations when the runner loads it by file path.)

The stage sequence is :func:`csdw_core.runner.drive`; this module only supplies
the two things that make it a Prefect flow with MLflow tracking:

- :class:`PrefectExecutor`: each keyed stage of :data:`csdw_core.runner.KEYED`
  becomes a Prefect task (``simulate``, ``ingest``, ...); per-episode and
  per-trial work goes through ``task.map``; only the I/O stages (simulate,
  ingest) retry. Caching is the stage directories' (input fingerprint + config
  hash), so a rerun after a crash or a kill resumes at the first unfinished stage.
- :class:`MlflowHooks`: the run layout of :mod:`flows.tracking`.
"""

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE
from prefect.task_runners import ProcessPoolTaskRunner, ThreadPoolTaskRunner

from csdw_core import runner
from csdw_core.pipeline import PipelineConfig, flatten
from flows.tracking import PIPELINE_EXPERIMENT, Tracker

IO_STAGES = ("simulate", "ingest")
"""Stages that only read and write files: the only ones that retry."""

TASKS = {
    name: task(
        fn,
        name=name,
        cache_policy=NO_CACHE,
        persist_result=False,
        retries=2 if name in IO_STAGES else 0,
        retry_delay_seconds=2,
    )
    for name, fn in runner.KEYED.items()
}
"""One Prefect task per keyed stage."""


def make_task_runner(config: PipelineConfig):
    """The task runner the config asks for: threads, processes, or Dask.

    ``runner: dask`` starts a local Dask cluster of ``max_workers`` processes, or,
    when ``CSDW_DASK_SCHEDULER`` is set (``tcp://host:8786``), uses that existing
    scheduler and its workers (a team's shared cluster).
    """
    if config.runner == "process":
        return ProcessPoolTaskRunner(max_workers=config.max_workers)
    if config.runner == "dask":
        import os

        from prefect_dask import DaskTaskRunner

        address = os.environ.get("CSDW_DASK_SCHEDULER")
        if address:
            return DaskTaskRunner(address=address)
        return DaskTaskRunner(
            cluster_kwargs={
                "n_workers": config.max_workers,
                "threads_per_worker": 1,
                "processes": True,
                "host": "127.0.0.1",
                "dashboard_address": None,
            }
        )
    return ThreadPoolTaskRunner(max_workers=config.max_workers)


class PrefectExecutor:
    """Stages as Prefect task runs on the flow's task runner."""

    def call(self, stage: str, *args: Any) -> dict:
        return TASKS[stage](*args)

    def map(self, stage: str, *args: Any, mapped: Sequence[int]) -> list[dict]:
        from prefect.utilities.annotations import unmapped

        wrapped = [a if i in mapped else unmapped(a) for i, a in enumerate(args)]
        return [f.result() for f in TASKS[stage].map(*wrapped)]


class MlflowHooks:
    """Logs the pipeline to MLflow as DESIGN.md section 6 lays it out.

    ``csdw``: the pipeline run. ``csdw/<task>``: a task run per invocation with
    nested stage runs (``<task>__calibrate`` ...) and one nested run per policy
    (``<task>__<setting>__<seed>``), so the compare view lines up the settings.
    """

    def __init__(self, config: PipelineConfig, tracker: Tracker) -> None:
        self.config = config
        self.tracker = tracker
        self.stamp = time.strftime("%Y%m%d-%H%M%S")
        self.pipeline_run = tracker.start_run(
            PIPELINE_EXPERIMENT,
            f"pipeline__{config.profile}__{self.stamp}",
            tags={"csdw.profile": config.profile},
        )
        tracker.log_params(self.pipeline_run, flatten(config.model_dump(mode="json")))
        self.task_runs: dict[str, str] = {}
        self.datasets: dict[str, tuple[str, str]] = {}

    def _exp(self, task_name: str) -> str:
        return f"csdw/{task_name}"

    def task_started(self, task_name: str) -> None:
        self.task_runs[task_name] = self.tracker.start_run(
            self._exp(task_name),
            f"{task_name}__pipeline__{self.stamp}",
            tags={"csdw.pipeline_run": self.pipeline_run, "csdw.task": task_name},
        )
        self.tracker.log_params(
            self.task_runs[task_name], flatten(self.config.model_dump(mode="json"))
        )

    def stage_done(self, task_name: str, stage: str, result: dict, params: dict | None) -> None:
        t = self.tracker
        run = t.start_run(
            self._exp(task_name),
            f"{task_name}__{stage}",
            parent=self.task_runs[task_name],
            tags={"csdw.stage": stage, "csdw.task": task_name},
        )
        if stage == "simulate":
            from csdw_core.sim.config import SimConfig

            params = {
                **params,
                "controller": SimConfig(**params.get("controller", {})).model_dump(mode="json"),
            }
        if params:
            t.log_params(run, flatten(params))
        t.log_metrics(run, _scalars(result))
        for key in ("report", "calibration", "weights", "labels"):
            if key in result:
                t.log_artifact(run, result[key])
        for fig in result.get("figures", []):
            t.log_artifact(run, fig, "figures")
        if stage == "ingest":
            dataset = str(result["dataset"])
            digest = Path(dataset).parent.name
            self.datasets[task_name] = (dataset, digest)
            t.log_dataset(run, f"{task_name}-demos", dataset, digest, "training")
            t.log_artifact(run, Path(dataset) / "meta", "dataset_meta")
        t.end_run(run)

    def policy_done(self, task_name, setting, seed, trained, summary, evals) -> None:
        t = self.tracker
        run = t.start_run(
            self._exp(task_name),
            f"{task_name}__{setting}__{seed}",
            parent=self.task_runs[task_name],
            tags={"csdw.setting": setting, "csdw.seed": str(seed), "csdw.task": task_name},
        )
        t.log_params(
            run,
            {
                "setting": setting,
                "seed": seed,
                **flatten(trained["config"], "train."),
                **flatten(self.config.scoring_config().model_dump(mode="json"), "scoring."),
            },
        )
        history = Path(trained["history"])
        if history.exists():
            losses = pd.read_csv(history)
            rows = [
                (int(r["step"]), {f"train/{k}": float(r[k]) for k in losses.columns if k != "step"})
                for _, r in losses.iterrows()
            ]
            t.log_metric_history(run, rows)
        t.log_metrics(run, {f"train/{k}": v for k, v in _scalars(trained).items()})
        if task_name in self.datasets:
            dataset, digest = self.datasets[task_name]
            t.log_dataset(run, f"{task_name}-demos", dataset, digest, "training")
        t.log_artifact(run, trained["run_dir"], "checkpoint")
        if summary is not None:
            metrics = {}
            for stage, s in summary["stages"].items():
                for k in ("rate", "ci_low", "ci_high", "trials", "successes"):
                    metrics[f"eval/{stage}/{k}"] = s[k]
            t.log_metrics(run, metrics)
            t.log_artifact(run, summary["trials"], "eval")
            t.log_artifact(run, summary["summary"], "eval")
            for e in evals:
                for v in e.get("videos", []):
                    t.log_artifact(run, v, "eval/videos")
        t.end_run(run)

    def task_done(self, task_name: str) -> None:
        self.tracker.end_run(self.task_runs.pop(task_name))

    def report_done(self, report: dict) -> None:
        for path in report["files"]:
            self.tracker.log_artifact(self.pipeline_run, path, "report")
        create_markdown_artifact(
            report["markdown"],
            key="csdw-table",
            description="Stage success per task and supervision setting",
        )

    def finish(self, status: str) -> None:
        """End the pipeline run, and any task run still open (a task that failed)."""
        for run in self.task_runs.values():
            self.tracker.end_run(run, status)
        self.task_runs.clear()
        self.tracker.end_run(self.pipeline_run, status)


def _scalars(result: dict) -> dict[str, float]:
    out = {
        k: float(v)
        for k, v in result.items()
        if isinstance(v, int | float) and not isinstance(v, bool)
    }
    out["cached"] = float(bool(result.get("cached")))
    return out


@flow(name="csdw-stages", log_prints=True)
def pipeline_body(config: PipelineConfig) -> dict:
    """Every stage for every task of ``config``, tracked in MLflow."""
    tracker = Tracker()
    hooks = MlflowHooks(config, tracker)
    try:
        report = runner.drive(config, PrefectExecutor(), hooks)
    except BaseException:
        hooks.finish("FAILED")
        raise
    hooks.finish("FINISHED")
    return report | {"pipeline_run_id": hooks.pipeline_run, "tracking_uri": tracker.tracking_uri}


@flow(name="csdw", log_prints=True)
def full_pipeline(config: PipelineConfig = PipelineConfig(profile="small")) -> dict:
    """The whole CSDW pipeline: simulate or ingest, calibrate, score, label, train, evaluate, report."""
    return pipeline_body.with_options(task_runner=make_task_runner(config))(config)
