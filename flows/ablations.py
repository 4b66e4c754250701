"""Flow ``ablations`` (deployment ``csdw/ablations``): the controlled sweeps of issue 13.

(No ``from __future__ import annotations``: the served flow resolves its parameter
model from real annotations.)

The sweeps are :func:`csdw_core.ablations.drive`; this module makes every keyed
stage a Prefect task (the pipeline's tasks from :mod:`flows.pipeline`, plus
``replay``) and logs one MLflow run per grid point in one experiment per sweep
(``csdw-ablations/replay``, ``csdw-ablations/mechanism``,
``csdw-ablations/weighting``), whose params are the swept values, so the MLflow
UI's parallel-coordinates and compare views show each sweep. The report's
figures are artifacts of a parent run in ``csdw-ablations``.

    python -m flows.ablations --profile quick        # make ablations PROFILE=quick
"""

import argparse
import logging
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.cache_policies import NO_CACHE

from csdw_core import ablations
from csdw_core.pipeline.stages.base import StageParams, StageResult
from flows.pipeline import TASKS, in_stage_pool, make_task_runner, stage_processes
from flows.tracking import Tracker, git_commit, run_name

EXPERIMENT = "csdw-ablations"
"""Parent experiment (one run per invocation, the report as artifacts); sweeps: ``<this>/<sweep>``."""


def _ablation_stage(
    stage: str, work: str, group: str, params: StageParams, label: str
) -> StageResult:
    """One keyed stage of the sweeps' own (``replay``), in the stage pool like the pipeline's."""
    return in_stage_pool(ablations.execute, stage, work, group, params)


OWN_TASKS = {
    name: task(
        _ablation_stage,
        name=name,
        task_run_name="{label}",
        cache_policy=NO_CACHE,
        persist_result=False,
    )
    for name in ablations.STAGES
    if name not in TASKS
}


def _task_for(stage: str):
    return TASKS.get(stage) or OWN_TASKS[stage]


def _label(stage: str, group: str, params: StageParams) -> str:
    return f"{stage} {group} {ablations.STAGES[stage].label(params)}"


class PrefectExecutor:
    """Every stage a Prefect task run on the flow's task runner (``map`` runs in parallel)."""

    def run(self, stage: str, work: str, group: str, params: StageParams) -> StageResult:
        return _task_for(stage)(stage, work, group, params, _label(stage, group, params))

    def map(self, stage: str, work: str, group: str, params: Sequence[StageParams]) -> list:
        from prefect.utilities.annotations import unmapped

        futures = _task_for(stage).map(
            stage=unmapped(stage),
            work=unmapped(work),
            group=unmapped(group),
            params=list(params),
            label=[_label(stage, group, p) for p in params],
        )
        return [f.result() for f in futures]


class MlflowSweepHooks:
    """One MLflow run per grid point (params = swept values), one experiment per sweep."""

    def __init__(self, plan: ablations.AblationPlan, tracker: Tracker) -> None:
        self.plan = plan
        self.tracker = tracker
        self.stamp = time.strftime("%Y%m%d-%H%M%S")
        self.parent = tracker.start_run(
            EXPERIMENT,
            run_name("ablations", plan.profile, self.stamp),
            tags={"csdw.profile": plan.profile},
        )
        tracker.log_params(
            self.parent,
            {
                "profile": plan.profile,
                "base.profile": plan.base.profile,
                "report_dir": plan.report_dir,
            },
        )

    def point_done(
        self,
        sweep: str,
        point: str,
        params: Mapping[str, Any],
        metrics: Mapping[str, float],
        artifacts: Sequence[Path],
    ) -> None:
        t = self.tracker
        run = t.start_run(
            f"{EXPERIMENT}/{sweep}",
            point,
            tags={
                "csdw.ablations_run": self.parent,
                "csdw.sweep": sweep,
                "csdw.profile": self.plan.profile,
            },
        )
        t.log_params(run, params)
        t.log_metrics(run, metrics)
        for path in artifacts:
            t.log_artifact(run, path)
        t.end_run(run)

    def report_done(self, files: Sequence[Path]) -> None:
        for path in files:
            self.tracker.log_artifact(self.parent, path, "report")

    def finish(self, status: str) -> None:
        self.tracker.end_run(self.parent, status)


@flow(name="csdw-ablation-stages", log_prints=True)
def ablation_body(plan: ablations.AblationPlan, tags: dict) -> dict:
    """The sweeps of ``plan`` on the flow's task runner, tracked in MLflow."""
    tracker = Tracker(tags=tags)
    hooks = MlflowSweepHooks(plan, tracker)
    # trainings and trials in the flow's process pool, as in the pipeline (in the task
    # runner's threads they took turns on one GIL: 170-340 s per quick training instead of ~120)
    with stage_processes(plan.base):
        try:
            _, files = ablations.drive(plan, PrefectExecutor(), hooks)
        except BaseException:
            hooks.finish("FAILED")
            raise
        hooks.finish("FINISHED")
    return {
        "files": [str(f) for f in files],
        "parent_run_id": hooks.parent,
        "parent_run_url": tracker.run_url(hooks.parent),
        "tracking_uri": tracker.tracking_uri,
    }


@flow(name="ablations", log_prints=True)
def ablations_flow(
    plan: ablations.AblationPlan = ablations.AblationPlan(profile="quick"),
) -> dict:
    """The controlled sweeps: mechanism (replay and learned) and weighting; report in ``plan.report_dir``."""
    from prefect.artifacts import create_markdown_artifact
    from prefect.runtime import flow_run

    body = ablation_body.with_options(task_runner=make_task_runner(plan.base))
    tags = {"csdw.git_commit": git_commit()}
    if flow_run.get_id():
        tags["csdw.prefect_flow_run_id"] = str(flow_run.get_id())
    result = body(plan, tags)
    report = Path(plan.report_dir) / "ablations.md"
    if report.is_file():
        create_markdown_artifact(
            report.read_text(), key="csdw-ablations", description="Ablation sweeps"
        )
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flows.ablations", description=__doc__)
    parser.add_argument("--profile", default="quick", choices=sorted(ablations.ABLATION_PROFILES))
    parser.add_argument("--report-dir", help="where ablations.md and the figures go")
    args = parser.parse_args(argv)
    overrides = {"report_dir": args.report_dir} if args.report_dir else {}
    plan = ablations.AblationPlan.from_profile(args.profile, **overrides)
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    logging.getLogger("mlflow").setLevel(logging.ERROR)
    started = time.perf_counter()
    result = ablations_flow(plan)
    print(f"Ablations ({args.profile}) finished in {time.perf_counter() - started:.0f} s")
    print(f"Report: {Path(plan.report_dir) / 'ablations.md'}")
    print(f"MLflow parent run: {result['parent_run_url']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
