"""MLflow tracking for the pipeline: one parent run per invocation, nested children.

Uses :class:`mlflow.MlflowClient` with explicit run ids (no fluent active-run
stack), so stages running in Prefect worker threads log to the right run.

Layout (DESIGN.md section 6):
- experiment ``csdw``: the pipeline's parent run (full resolved config as params,
  the final table, the gain figure).
- experiment ``csdw/<task>`` per task: a task run nested under nothing but tagged
  with the pipeline run, holding nested stage runs (``<task>__ingest``,
  ``<task>__calibrate``, ...) and one run per ``<task>__<setting>__<seed>``, so
  the MLflow compare view lines up the four settings directly.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mlflow.tracking import MlflowClient

# mlflow is imported where it is used, not here: importing it takes about 3 s alone (most
# of it mlflow.genai), about 1 s after Prefect's, and the flow builds its tracker on the
# MLflow logging thread (flows.pipeline.BackgroundHooks), so the import overlaps the first
# stages (tests/team/test_background_hooks.py checks that importing the flow loads none).

DEFAULT_ROOT = Path("mlruns")
PIPELINE_EXPERIMENT = "csdw"
MAX_PARAM_LEN = 6000
UI_DEFAULT = "http://127.0.0.1:5000"
"""Where ``mlflow ui`` serves a local sqlite store (the command ``make run`` prints)."""


def git_commit(repo: Path | None = None) -> str:
    """The checkout's commit (``+dirty`` with uncommitted changes), or ``unknown``."""
    import subprocess

    repo = repo or Path(__file__).resolve().parents[1]
    try:
        sha = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (sha + ("+dirty" if dirty else "")) if sha else "unknown"


def short_task(task: str) -> str:
    """``cable_insertion`` -> ``cable``: names stay readable when the UI truncates them."""
    return task.split("_")[0]


def run_name(*parts: object) -> str:
    """``csdw · cable · s0``: the distinguishing part first."""
    return " · ".join(str(p) for p in parts)


def default_tracking_uri(root: Path = DEFAULT_ROOT) -> str:
    """``MLFLOW_TRACKING_URI`` if set, else ``sqlite:///mlruns/mlflow.db`` (absolute)."""
    uri = os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return uri
    root = root.resolve()
    root.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{root / 'mlflow.db'}"


def default_artifact_root(tracking_uri: str) -> str | None:
    """Artifact root for experiments created against a local sqlite store.

    ``sqlite:///dir/mlflow.db`` keeps artifacts in ``dir/artifacts``; a tracking
    server (http, databricks, ...) decides for itself (mlflow-artifacts: or S3).
    """
    if not tracking_uri.startswith("sqlite:///"):
        return None
    path = (Path(tracking_uri.removeprefix("sqlite:///")).parent / "artifacts").resolve()
    path.mkdir(parents=True, exist_ok=True)
    return path.as_uri()


class Tracker:
    """Thin, thread-safe wrapper over MlflowClient for the pipeline's run layout."""

    def __init__(
        self,
        tracking_uri: str | None = None,
        artifact_root: str | None = None,
        tags: Mapping[str, str] | None = None,
    ) -> None:
        self.tracking_uri = tracking_uri or default_tracking_uri()
        self.artifact_root = (
            artifact_root if artifact_root is not None else default_artifact_root(self.tracking_uri)
        )
        from mlflow.tracking import MlflowClient

        self.client = MlflowClient(tracking_uri=self.tracking_uri)
        self.tags: dict[str, str] = dict(tags or {})
        """Tags put on every run this tracker starts (git commit, Prefect flow run)."""
        self._experiments: dict[str, str] = {}
        """Experiment name -> id, as found or created by this tracker."""
        self._run_experiments: dict[str, str] = {}
        """Run id -> experiment id of the runs this tracker started (for their UI links)."""

    # ----------------------------------------------------------- experiments
    def experiment(self, name: str) -> str:
        """The id of experiment ``name``, created when missing (looked up once per tracker:
        a pipeline run starts some forty runs in four experiments)."""
        if name not in self._experiments:
            self._experiments[name] = self._find_or_create_experiment(name)
        return self._experiments[name]

    def _find_or_create_experiment(self, name: str) -> str:
        from mlflow.exceptions import MlflowException

        exp = self.client.get_experiment_by_name(name)
        if exp is not None:
            return exp.experiment_id
        location = None
        if self.artifact_root is not None:
            location = f"{self.artifact_root}/{name.replace('/', '_')}"
        try:
            return self.client.create_experiment(name, artifact_location=location)
        except MlflowException:  # created concurrently
            return self.client.get_experiment_by_name(name).experiment_id

    # ------------------------------------------------------------------ runs
    def start_run(
        self,
        experiment: str,
        name: str,
        *,
        parent: str | None = None,
        tags: Mapping[str, str] | None = None,
    ) -> str:
        all_tags = {"mlflow.runName": name, **self.tags, **(tags or {})}
        if parent is not None:
            all_tags["mlflow.parentRunId"] = parent
        experiment_id = self.experiment(experiment)
        run = self.client.create_run(experiment_id, run_name=name, tags=all_tags)
        self._run_experiments[run.info.run_id] = experiment_id
        return run.info.run_id

    def run_url(self, run_id: str) -> str:
        """Where a browser shows the run: the tracking server, or ``mlflow ui`` on :5000 for sqlite."""
        experiment_id = self._run_experiments.get(run_id)
        if experiment_id is None:
            experiment_id = self.client.get_run(run_id).info.experiment_id
        base = self.tracking_uri if self.tracking_uri.startswith("http") else UI_DEFAULT
        return f"{base.rstrip('/')}/#/experiments/{experiment_id}/runs/{run_id}"

    def end_run(self, run_id: str, status: str = "FINISHED") -> None:
        self.client.set_terminated(run_id, status=status)

    def log_params(self, run_id: str, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(k, _param_value(v)) for k, v in sorted(params.items())]
        for i in range(0, len(items), 100):
            self.client.log_batch(run_id, params=items[i : i + 100])

    def log_metrics(self, run_id: str, metrics: Mapping[str, float], step: int = 0) -> None:
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        items = [
            Metric(k, float(v), ts, step)
            for k, v in sorted(metrics.items())
            if v is not None and math.isfinite(float(v))
        ]
        for i in range(0, len(items), 1000):
            self.client.log_batch(run_id, metrics=items[i : i + 1000])

    def log_metric_history(self, run_id: str, rows: list[tuple[int, Mapping[str, float]]]) -> None:
        """Log many steps at once (loss curves): one batch call per 1000 points."""
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        items = [
            Metric(k, float(v), ts, int(step))
            for step, values in rows
            for k, v in values.items()
            if v is not None and math.isfinite(float(v))
        ]
        for i in range(0, len(items), 1000):
            self.client.log_batch(run_id, metrics=items[i : i + 1000])

    def log_artifact(self, run_id: str, path: str | Path, artifact_path: str | None = None) -> None:
        path = Path(path)
        if path.is_dir():
            self.client.log_artifacts(run_id, str(path), artifact_path)
        elif path.exists():
            self.client.log_artifact(run_id, str(path), artifact_path)

    def log_dataset(self, run_id: str, name: str, source: str, digest: str, context: str) -> None:
        """Record a dataset as a run input (shown in the MLflow UI's Datasets column)."""
        from mlflow.entities import Dataset, DatasetInput, InputTag

        ds = Dataset(name=name, digest=digest[:36], source_type="local", source=source)
        log_inputs(
            self.client,
            run_id,
            [DatasetInput(ds, tags=[InputTag("mlflow.data.context", context)])],
        )


_DUPLICATE_KEY = ("duplicate key", "UniqueViolation", "UNIQUE constraint failed")


def log_inputs(client: MlflowClient, run_id: str, datasets: list, attempts: int = 4) -> None:
    """``client.log_inputs``, retried when two runs created the same dataset at once.

    The tracking server gets-or-creates a dataset row keyed by (experiment, name,
    digest) without a lock: two flow runs logging the same dataset at the same moment
    (two runs of one config on a team server) can both try the insert, and the loser
    gets a unique-key violation from Postgres or sqlite. On retry the row exists and
    the server links it; any other error is raised at once.
    """
    retry_duplicate(client.log_inputs, run_id, datasets=datasets, attempts=attempts)


def retry_duplicate(fn: Any, *args: Any, attempts: int = 4, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``, retried while the server reports a unique-key race.

    For the tracking server's get-or-create and upsert calls (dataset inputs, a
    registered model's alias) that two concurrent flow runs can make at once.
    """
    from mlflow.exceptions import MlflowException

    for attempt in range(attempts):
        try:
            return fn(*args, **kwargs)
        except MlflowException as err:
            if attempt == attempts - 1 or not any(k in str(err) for k in _DUPLICATE_KEY):
                raise
            time.sleep(0.2 * (attempt + 1))
    return None


MAX_CURVE_POINTS = 1000
"""Points per metric of a training curve logged to MLflow (:func:`curve_points`)."""


def curve_points(
    losses: Any, prefix: str = "train/", max_points: int = MAX_CURVE_POINTS
) -> list[tuple[int, dict[str, float]]]:
    """A per-step training curve (``losses.csv``: ``step`` + one column per metric) as at
    most ``max_points`` points per metric: the mean over each window of
    ``ceil(n / max_points)`` consecutive steps, logged at the window's last step.

    Every step of the quick profile's 32,000-step trainings, five metrics each, is 1.9 M
    points for 12 policies: 405 s of the flow process's logging thread into the sqlite
    store, competing with the two stage workers for two cores (issue 15's quick pair). The
    per-step curve stays in the run as artifact ``checkpoint/losses.csv``.
    """
    if max_points < 1:
        raise ValueError(f"max_points must be >= 1, got {max_points}")
    n = len(losses)
    if n == 0:
        return []
    every = math.ceil(n / max_points)
    cols = [c for c in losses.columns if c != "step"]
    frame = losses.reset_index(drop=True)
    groups = frame.index // every
    means = frame[cols].groupby(groups).mean()
    steps = frame["step"].groupby(groups).max()
    return [
        (int(step), {f"{prefix}{c}": float(v) for c, v in row.items()})
        for step, row in zip(steps.tolist(), means.to_dict("records"), strict=True)
    ]


def _param_value(v: Any) -> str:
    s = str(v)
    return s if len(s) <= MAX_PARAM_LEN else s[: MAX_PARAM_LEN - 3] + "..."
