"""Flow ``csdw`` (deployment ``full-pipeline``): every stage a Prefect task, every result in MLflow.

(No ``from __future__ import annotations`` here: the served flow resolves its
parameter model from real annotations when the runner loads it by file path.)

The stage sequence is :func:`csdw_core.pipeline.driver.drive`; this module only supplies
the two things that make it a Prefect flow with MLflow tracking:

- :class:`PrefectExecutor`: each keyed stage of :data:`csdw_core.pipeline.driver.STAGES`
  becomes a Prefect task (``simulate``, ``ingest``, ...); per-episode and
  per-trial work goes through ``task.map``; only the I/O stages (simulate,
  ingest) retry. Caching is the stage directories' (input fingerprint + config
  hash), so a rerun after a crash or a kill resumes at the first unfinished stage.
- :class:`MlflowHooks`: the run layout of :mod:`flows.tracking`.
"""

import contextlib
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from prefect import flow, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE
from prefect.task_runners import ProcessPoolTaskRunner, ThreadPoolTaskRunner

from csdw_core.pipeline import driver, workers
from csdw_core.pipeline.config import PipelineConfig
from csdw_core.pipeline.stages.base import StageParams, StageResult
from csdw_core.pipeline.store import flatten
from flows.progress import RunProgress
from flows.tracking import (
    PIPELINE_EXPERIMENT,
    Tracker,
    curve_points,
    git_commit,
    run_name,
    short_task,
)

IO_STAGES = ("simulate", "ingest")
"""Stages that only read and write files: the only ones that retry."""


STAGE_GATE_ENV = "CSDW_STAGE_GATE"
"""``<stage>:<directory>``: hold the first task run of ``<stage>`` at a gate (fault-injection tests).

The first run of that stage to arrive claims the gate (``<dir>/claimed`` holds its
label), appends the PID of the process it runs in to ``<dir>/attempts`` (one line
per attempt: a rerun after a killed worker adds a line) and waits, before the stage
starts, until ``<dir>/go`` exists. Every other task run passes straight through.
So a test knows for certain which process holds a running stage (no timing
guess), can kill it, see the rerun arrive, and release it. Unset: no effect."""
STAGE_GATE_TIMEOUT_S = 900.0
"""A held stage fails after this long without ``go`` (a test that died must not hang a worker)."""


def stage_gate(stage: str, label: str) -> None:
    """Wait at the gate of :data:`STAGE_GATE_ENV` when it names ``stage`` (else return at once)."""
    import os

    spec = os.environ.get(STAGE_GATE_ENV)
    if not spec:
        return
    gated, sep, directory = spec.partition(":")
    if not sep or gated != stage:
        return
    gate = Path(directory)
    claimed = gate / "claimed"
    try:
        fd = os.open(claimed, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        if claimed.read_text() != label:
            return  # another run of the stage holds the gate
    else:
        with os.fdopen(fd, "w") as f:
            f.write(label)
    with open(gate / "attempts", "a") as f:
        f.write(f"{os.getpid()}\n")
        f.flush()
        os.fsync(f.fileno())
    deadline = time.monotonic() + STAGE_GATE_TIMEOUT_S
    while not (gate / "go").exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{STAGE_GATE_ENV}: no {gate / 'go'} after {STAGE_GATE_TIMEOUT_S} s")
        time.sleep(0.1)


STAGE_PROCESSES_ENV = "CSDW_STAGE_PROCESSES"
"""``0``: run the heavy stages in the task runner's threads too (default ``1``: in processes)."""

_STAGE_POOL: list = []
"""The flow run's stage process pool while ``pipeline_body`` runs (empty: run inline)."""


def stage_pool(config: PipelineConfig):
    """The process pool for the heavy stages of one flow run (``workers.HEAVY_STAGES``), or None.

    With the thread runner every task run is a thread of the flow process, next to
    Prefect's engine, its API client and event threads and MLflow's logging; the heavy
    stages run in ``max_workers`` stage worker processes instead (started once per flow
    run, warmed while the first stages run), each on a core of its own, while the Prefect
    task run, its states and retries stay in the flow. None unless the runner is
    ``thread`` (process and Dask runners already run each task in a worker process) and
    :data:`STAGE_PROCESSES_ENV` is not ``0``.
    """
    import os

    if config.runner != "thread" or os.environ.get(STAGE_PROCESSES_ENV, "1") == "0":
        return None
    return workers.start_pool(config.max_workers)


@contextlib.contextmanager
def stage_processes(config: PipelineConfig):
    """While inside: the heavy stages of this flow run go to :func:`stage_pool`'s
    processes (a flow body that maps trainings or trials enters it once)."""
    pool = stage_pool(config)
    if pool is not None:
        _STAGE_POOL.append(pool)
    try:
        yield pool
    finally:
        if pool is not None:
            _STAGE_POOL.remove(pool)
            pool.shutdown(cancel_futures=True)


def _stage_task(stage: str, work: str, group: str, params: StageParams, label: str) -> StageResult:
    """One stage run (``label`` names the task run, e.g. ``train cable_insertion csdw seed 0``)."""
    stage_gate(stage, label)
    return in_stage_pool(driver.execute, stage, work, group, params)


_IN_FLOW_PROCESS = threading.Lock()
"""Held by a stage run that stays in the flow process while a stage pool is open."""


def in_stage_pool(execute, stage: str, work: str, group: str, params: StageParams) -> StageResult:
    """``execute(stage, ...)`` in this flow run's stage pool when the run is heavy
    (``workers.in_pool``) and a pool is open (:func:`stage_processes`), else here.

    With a pool open, the runs that stay here go one at a time, in the order the task
    runner starts them, as :class:`csdw_core.pipeline.workers.ProcessExecutor` runs them:
    two threads of a mapped stage (the tiny profile's two simulation chunks, the score
    parts) would take turns on the GIL, each slower than alone and together more CPU
    than in turn, on the cores the stage workers and MLflow's logging thread need.
    """
    if not _STAGE_POOL:
        return execute(stage, work, group, params)
    if workers.in_pool(stage, params):
        return _STAGE_POOL[-1].submit(execute, stage, work, group, params).result()
    with _IN_FLOW_PROCESS:
        return execute(stage, work, group, params)


TASKS = {
    name: task(
        _stage_task,
        name=name,
        task_run_name="{label}",
        cache_policy=NO_CACHE,
        persist_result=False,
        retries=2 if name in IO_STAGES else 0,
        retry_delay_seconds=2,
    )
    for name in driver.STAGES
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
                # None still starts the scheduler's HTTP server on :8787; a random
                # loopback port keeps two flows (or another Dask) from colliding.
                "dashboard_address": "127.0.0.1:0",
            }
        )
    return ThreadPoolTaskRunner(max_workers=config.max_workers)


class PrefectExecutor:
    """Stages as Prefect task runs on the flow's task runner."""

    def run(self, stage: str, work: str, group: str, params: StageParams) -> StageResult:
        return TASKS[stage](stage, work, group, params, driver.task_label(stage, group, params))

    def map(
        self, stage: str, work: str, group: str, params: Sequence[StageParams]
    ) -> list[StageResult]:
        from prefect.utilities.annotations import unmapped

        futures = TASKS[stage].map(
            stage=unmapped(stage),
            work=unmapped(work),
            group=unmapped(group),
            params=list(params),
            label=[driver.task_label(stage, group, p) for p in params],
        )
        return [f.result() for f in futures]


RESUME_STATE = "checkpoints"
"""The training run directory's resumable state (model + AdamW moments of the kept steps)."""


def log_checkpoint(tracker: Tracker, run: str, run_dir: Path) -> None:
    """A training run's directory as artifact ``checkpoint/``, its resume state by reference.

    The final policy (``policy/``: config, safetensors, stats), losses, configs and
    plot are copied; :data:`RESUME_STATE` (three times the policy's size per kept
    step, read only by a resume in the same work directory) is not: tag
    ``csdw.train_dir`` names the directory that holds it.
    """
    for entry in sorted(run_dir.iterdir()):
        if entry.name == RESUME_STATE or entry.name.startswith("."):
            continue
        tracker.log_artifact(
            run, entry, f"checkpoint/{entry.name}" if entry.is_dir() else "checkpoint"
        )
    tracker.client.set_tag(run, "csdw.train_dir", str(run_dir))


class MlflowHooks:
    """Logs the pipeline to MLflow as DESIGN.md section 6 lays it out.

    ``csdw``: the pipeline run. ``csdw/<task>``: a task run per invocation with
    nested stage runs (``calibrate · cable``, ...) and one nested run per policy
    (``csdw · cable · s0``), so the compare view lines up the settings;
    ``csdw/summary``: one run per setting whose metrics are its whole Table 1
    row (``cable_insertion/full_insertion/rate``, ...), to compare settings across
    tasks. Every run carries the git commit and the Prefect flow run (id and UI
    link) as tags.
    """

    def __init__(
        self, config: PipelineConfig, tracker: Tracker, progress: RunProgress | None = None
    ) -> None:
        self.config = config
        self.tracker = tracker
        self.progress = progress
        self.stamp = time.strftime("%Y%m%d-%H%M%S")
        self.pipeline_run = tracker.start_run(
            PIPELINE_EXPERIMENT,
            run_name("pipeline", config.profile, self.stamp),
            tags={"csdw.profile": config.profile},
        )
        tracker.log_params(self.pipeline_run, flatten(config.model_dump(mode="json")))
        self.task_runs: dict[str, str] = {}
        self.datasets: dict[str, tuple[str, str]] = {}
        self.offline: dict[tuple[str, str, int], StageResult] = {}
        self.rates: dict[str, list[tuple[str, str, float]]] = {}
        """Per task: (run id, setting, final-stage rate) of each evaluated policy."""
        self.links: dict[str, str] = {}
        """Run name -> MLflow UI link of every run ended so far (for the report's page)."""

    def _exp(self, task_name: str) -> str:
        return f"csdw/{task_name}"

    def _advance(self, label: str, seconds: float | None) -> None:
        if self.progress is not None:
            self.progress.advance(label, seconds)

    def task_started(self, task_name: str) -> None:
        self.task_runs[task_name] = self.tracker.start_run(
            self._exp(task_name),
            run_name(short_task(task_name), "pipeline", self.stamp),
            tags={"csdw.pipeline_run": self.pipeline_run, "csdw.task": task_name},
        )
        self.tracker.log_params(
            self.task_runs[task_name], flatten(self.config.model_dump(mode="json"))
        )

    def stage_done(
        self, task_name: str, stage: str, result: StageResult, params: dict[str, Any] | None
    ) -> None:
        t = self.tracker
        run = t.start_run(
            self._exp(task_name),
            run_name(stage, short_task(task_name)),
            parent=self.task_runs[task_name],
            tags={"csdw.stage": stage, "csdw.task": task_name},
        )
        if params:
            t.log_params(run, flatten(params))
        metrics = result.metrics()
        localisation = getattr(result, "localisation", None)
        if localisation is not None:
            metrics |= {f"loc_{k}": v for k, v in localisation.model_dump().items()}
        t.log_metrics(run, metrics)
        for path in result.artifacts():
            t.log_artifact(run, path, "figures" if stage == "diagnostics" else None)
        if stage == "ingest":
            dataset = str(result.dataset)
            digest = Path(dataset).parent.name
            self.datasets[task_name] = (dataset, digest)
            t.log_dataset(run, f"{task_name}-demos", dataset, digest, "training")
            t.log_artifact(run, Path(dataset) / "meta", "dataset_meta")
        t.end_run(run)
        self._advance(f"{stage} {task_name}{' (cached)' if result.cached else ''}", result.seconds)

    def policy_done(self, task_name, setting, seed, trained, summary, evals) -> None:
        t = self.tracker
        run = t.start_run(
            self._exp(task_name),
            run_name(setting, short_task(task_name), f"s{seed}"),
            parent=self.task_runs[task_name],
            tags={"csdw.setting": setting, "csdw.seed": str(seed), "csdw.task": task_name},
        )
        t.log_params(
            run,
            {
                "setting": setting,
                "seed": seed,
                **flatten(trained.config.model_dump(mode="json"), "train."),
                **flatten(self.config.scoring.model_dump(mode="json"), "scoring."),
            },
        )
        history = Path(trained.history)
        if history.exists():  # at most MAX_CURVE_POINTS window means per metric
            t.log_metric_history(run, curve_points(pd.read_csv(history)))
        t.log_metrics(
            run,
            {f"train/{k}": v for k, v in trained.metrics().items()}
            | {"train/wall_time_s": trained.seconds},
        )
        dataset, digest = self.datasets.get(task_name, (None, "unknown"))
        # the policy as an MLflow model (pyfunc: observation -> action chunk), with its dataset
        from flows.models import log_policy_model  # imports mlflow: on the logging thread

        log_policy_model(
            t,
            run,
            trained.run_dir,
            f"{task_name}-demos",
            digest,
            dataset_source=dataset,
            task=task_name,
            setting=setting,
            temporal_ensemble=self.config.evaluation.temporal_ensemble,
        )
        log_checkpoint(t, run, Path(trained.run_dir))
        offline = self.offline.pop((task_name, setting, seed), None)
        if offline is not None:
            t.log_metrics(run, {f"offline/{k}": v for k, v in offline.metrics().items()})
            for path in offline.artifacts():
                t.log_artifact(run, path, "offline")
        if summary is not None:
            metrics = {}
            for stage, s in summary.stages.items():
                for k in ("rate", "ci_low", "ci_high", "trials", "successes"):
                    metrics[f"eval/{stage}/{k}"] = s[k]
            t.log_metrics(run, metrics)
            if summary.stages:  # stages in task order: the last is the task's success
                rate = summary.stages[list(summary.stages)[-1]]["rate"]
                self.rates.setdefault(task_name, []).append((run, setting, rate))
            for path in summary.artifacts():
                t.log_artifact(run, path, "eval")
            for e in evals:
                for v in e.videos:
                    t.log_artifact(run, v, "eval/videos")
        t.end_run(run)
        self.links[run_name(setting, short_task(task_name), f"s{seed}")] = t.run_url(run)
        self._advance(f"{setting} {task_name} seed {seed}", trained.seconds)

    def offline_done(self, task_name: str, setting: str, seed: int, result: StageResult) -> None:
        self.offline[(task_name, setting, seed)] = result

    def run_links(self) -> dict[str, str]:
        return {"pipeline": self.tracker.run_url(self.pipeline_run), **self.links}

    def task_done(self, task_name: str) -> None:
        rates = self.rates.pop(task_name, [])
        if rates:  # the best setting's policy becomes version N of model csdw-<task>, alias best
            from flows.models import register_best

            register_best(self.tracker, task_name, rates)
        self.tracker.end_run(self.task_runs.pop(task_name))

    def report_done(self, report) -> None:
        for path in report.files:
            self.tracker.log_artifact(self.pipeline_run, path, "report")
        self.log_summary(report.table)

    def log_summary(self, table: list[dict[str, Any]]) -> None:
        """One ``csdw/summary`` run per setting: its Table 1 row as metrics."""
        for setting in dict.fromkeys(row["setting"] for row in table):
            run = self.tracker.start_run(
                "csdw/summary",
                run_name(setting, "summary", self.config.profile, self.stamp),
                tags={"csdw.setting": setting, "csdw.pipeline_run": self.pipeline_run},
            )
            metrics = {}
            for row in table:
                if row["setting"] == setting:
                    for key in ("rate", "ci_low", "ci_high"):
                        metrics[f"{row['task']}/{row['stage']}/{key}"] = row[key]
            self.tracker.log_params(run, {"setting": setting, "profile": self.config.profile})
            self.tracker.log_metrics(run, metrics)
            self.tracker.end_run(run)

    def finish(self, status: str) -> None:
        """End the pipeline run, and any task run still open (a task that failed)."""
        for run in self.task_runs.values():
            self.tracker.end_run(run, status)
        self.task_runs.clear()
        self.tracker.end_run(self.pipeline_run, status)


class BackgroundHooks:
    """:class:`MlflowHooks`' calls on one background thread, in call order.

    The driver hands a finished stage's results over and submits the next stage at once
    instead of waiting for MLflow (runs, params, metrics, artifact copies, the policy
    model): the logging overlaps the stages, which run in task-runner threads or worker
    processes. ``run_links``, ``report_done`` and ``finish`` wait for everything before
    them; an exception of a logging call is raised by the next call.

    ``make`` builds the hooks, on that thread too: creating the MLflow store (a fresh
    sqlite store is created and migrated, about 3 s) and the pipeline run overlap the
    first stages instead of delaying them; a store that cannot be reached fails the
    run at the next hook call, as a failed logging call does.
    """

    def __init__(self, make: Callable[[], MlflowHooks]) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="csdw-mlflow")
        self._made = self._pool.submit(make)
        self._pending: list = [self._made]

    @property
    def hooks(self) -> MlflowHooks:
        """The hooks ``make`` built (waits for it; raises its exception if it failed)."""
        return self._made.result()

    def _raise_failed(self) -> None:
        done = [f for f in self._pending if f.done()]
        self._pending = [f for f in self._pending if not f.done()]
        for f in done:
            f.result()

    def _call(self, name: str, *args) -> None:
        getattr(self.hooks, name)(*args)

    def _submit(self, name: str, *args) -> None:
        self._raise_failed()
        self._pending.append(self._pool.submit(self._call, name, *args))

    def drain(self) -> None:
        """Wait for every submitted call; raise the first one's exception."""
        pending, self._pending = self._pending, []
        for f in pending:
            f.result()

    def task_started(self, task_name: str) -> None:
        self._submit("task_started", task_name)

    def stage_done(self, task_name, stage, result, params) -> None:
        self._submit("stage_done", task_name, stage, result, params)

    def policy_done(self, task_name, setting, seed, trained, summary, evals) -> None:
        self._submit("policy_done", task_name, setting, seed, trained, summary, evals)

    def offline_done(self, task_name, setting, seed, result) -> None:
        self._submit("offline_done", task_name, setting, seed, result)

    def task_done(self, task_name: str) -> None:
        self._submit("task_done", task_name)

    def run_links(self) -> dict[str, str]:
        self.drain()
        return self.hooks.run_links()

    def report_done(self, report) -> None:
        self.drain()
        self.hooks.report_done(report)

    def finish(self, status: str) -> None:
        """Wait for the logging (its errors ignored when the run failed anyway), end the runs."""
        try:
            self.drain()
        except Exception:
            if self._made.exception() is not None:  # no MLflow run was started: none to end
                self._pool.shutdown()
                if status == "FINISHED":
                    raise
                return
            if status == "FINISHED":
                self.hooks.finish("FAILED")
                self._pool.shutdown()
                raise
        self.hooks.finish(status)
        self._pool.shutdown()


def _flow_run_tags() -> dict[str, str]:
    """The git commit and the current (top) Prefect flow run: id and UI link."""
    from prefect.runtime import flow_run
    from prefect.settings import PREFECT_UI_URL

    tags = {"csdw.git_commit": git_commit()}
    run_id = flow_run.get_id()
    if run_id:
        tags["csdw.prefect_flow_run_id"] = str(run_id)
        ui = PREFECT_UI_URL.value()
        if ui:
            tags["csdw.prefect_flow_run_url"] = f"{ui.rstrip('/')}/runs/flow-run/{run_id}"
    return tags


@flow(name="csdw-stages", log_prints=True)
def pipeline_body(config: PipelineConfig, tags: dict[str, str] | None = None) -> dict:
    """Every stage for every task of ``config``, tracked in MLflow (``tags`` on every run)."""
    from prefect import get_run_logger

    with stage_processes(config):
        log = get_run_logger().info
        # the tracker too (importing mlflow, opening the store) on the logging thread
        hooks = BackgroundHooks(
            lambda: MlflowHooks(config, Tracker(tags=tags), RunProgress(config, log))
        )
        try:
            report = driver.drive(config, PrefectExecutor(), hooks)
        except BaseException:
            hooks.finish("FAILED")
            raise
        hooks.finish("FINISHED")
    made = hooks.hooks
    return report.model_dump(mode="json") | {
        "pipeline_run_id": made.pipeline_run,
        "pipeline_run_url": made.tracker.run_url(made.pipeline_run),
        "tracking_uri": made.tracker.tracking_uri,
    }


@flow(name="csdw", log_prints=True)
def full_pipeline(config: PipelineConfig = PipelineConfig(profile="small")) -> dict:
    """The whole CSDW pipeline: simulate or ingest, calibrate, score, label, train, evaluate, report.

    The results table and a link to the MLflow pipeline run are artifacts of this
    (top) flow run; the stages run in the subflow ``csdw-stages`` on the task
    runner the config asks for.
    """
    from prefect.artifacts import create_link_artifact

    body = pipeline_body.with_options(task_runner=make_task_runner(config))
    result = body(config, _flow_run_tags())
    create_markdown_artifact(
        result["markdown"]
        + f"\n\nMLflow pipeline run: [{result['pipeline_run_id']}]({result['pipeline_run_url']})"
        + f"\n\nReport page (offline HTML): `{result['report_dir']}/index.html`\n",
        key="csdw-table",
        description="Stage success per task and supervision setting",
    )
    create_link_artifact(
        result["pipeline_run_url"], link_text="MLflow pipeline run", key="csdw-mlflow-run"
    )
    return result
