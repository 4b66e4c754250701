"""The whole pipeline as plain stage functions, with one config.

Each stage is a function of paths and configs that writes its outputs into a
directory keyed by a fingerprint of its inputs and its config (:func:`stage_key`),
and marks it complete last (``_SUCCESS.json``). A stage whose marked directory
already exists returns its recorded result without recomputing, so a run killed
anywhere resumes at the first unfinished stage.

``flows/`` wraps these functions as Prefect tasks and logs them to MLflow;
:func:`run_direct` calls the same functions in one process (the baseline of the
orchestration benchmark, and a way to run without Prefect).

Timeline of one task (per simulated task or per real data source)::

    simulate (mapped over episode chunks) -> ingest -> calibrate -> score (mapped)
      -> labels -> train (mapped over setting x seed) -> evaluate (mapped) -> report
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import pydantic
from pydantic import BaseModel, ConfigDict, Field

from csdw_core.constants import SETTINGS, TASKS
from csdw_core.errors import ConfigError

SUCCESS = "_SUCCESS.json"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)


class SimSource(_Model):
    """Demonstrations recorded from the MuJoCo benchmark's scripted teleoperator."""

    kind: Literal["sim"] = "sim"
    tasks: tuple[str, ...] = TASKS
    """Benchmark tasks to simulate (short names, csdw_core.constants.TASKS)."""
    episodes: dict[str, int] | int = 20
    """Demonstrations per task: one count for all, or a mapping task -> count."""
    seed: int = 0
    """Seed of the first demonstration; demo i uses seed + i."""
    controller: dict[str, Any] = Field(default_factory=dict)
    """Overrides of the simulator config (stiffness, latch force, latency, ...)."""

    @pydantic.field_validator("tasks")
    @classmethod
    def _known_tasks(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [t for t in v if t not in TASKS]
        if unknown:
            raise ValueError(f"unknown task(s) {unknown}; choose from {list(TASKS)}")
        if not v:
            raise ValueError("at least one task is needed")
        return v

    @pydantic.field_validator("episodes")
    @classmethod
    def _positive(cls, v: dict[str, int] | int) -> dict[str, int] | int:
        counts = v.values() if isinstance(v, dict) else [v]
        if any(c < 1 for c in counts):
            raise ValueError("episode counts must be >= 1")
        return v

    def episodes_for(self, task: str) -> int:
        if isinstance(self.episodes, dict):
            if task not in self.episodes:
                raise ConfigError(f"no episode count for task {task}", field="source.episodes")
            return self.episodes[task]
        return self.episodes


class McapSource(_Model):
    """Raw teleop logs (one MCAP per demonstration) and the topic map that reads them."""

    kind: Literal["mcap"] = "mcap"
    name: str = "mcap"
    """Name of this data source (the MLflow experiment is csdw/<name>)."""
    paths: tuple[str, ...]
    """MCAP files, directories or globs."""
    topic_map: str
    """Path of the topic map (YAML or JSON)."""
    fps: int = 30
    """Frame rate of the dataset grid."""
    task_text: str | None = None
    """Task instruction stored with every frame."""
    skip_bad: bool = False
    """Ingest the good files and report the bad ones instead of failing."""
    eval_task: str | None = None
    """Benchmark task to evaluate policies in (None: no rollouts, as with a real robot)."""


class LeRobotSource(_Model):
    """An existing LeRobot dataset (codebase v2.1 or v3.0) with commands and states."""

    kind: Literal["lerobot"] = "lerobot"
    name: str = "lerobot"
    """Name of this data source (the MLflow experiment is csdw/<name>)."""
    root: str
    """Local dataset root."""
    command_key: str = "action"
    """Feature holding the operator's commands."""
    state_key: str = "observation.state"
    """Feature holding the measured joint positions."""
    channel_map: str | None = None
    """Channel map (YAML/JSON) when command and state names differ."""
    eval_task: str | None = None
    """Benchmark task to evaluate policies in (None: no rollouts)."""


Source = Annotated[SimSource | McapSource | LeRobotSource, Field(discriminator="kind")]


class TrainingPlan(_Model):
    """What to train: settings x seeds, all other hyperparameters shared."""

    settings: tuple[str, ...] = SETTINGS
    """Supervision settings to train (state, command, hybrid, csdw)."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds; each (setting, seed) is one MLflow child run."""
    steps: int = 2000
    """Optimisation steps per training run."""
    overrides: dict[str, Any] = Field(default_factory=dict)
    """Overrides of the trainer / policy config fields."""

    @pydantic.field_validator("settings")
    @classmethod
    def _known_settings(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [s for s in v if s not in SETTINGS]
        if unknown or not v:
            raise ValueError(
                f"settings must be a non-empty subset of {list(SETTINGS)}, got {list(v)}"
            )
        return v

    @pydantic.field_validator("steps")
    @classmethod
    def _steps(cls, v: int) -> int:
        if v < 1:
            raise ValueError("steps must be >= 1")
        return v


class EvalPlan(_Model):
    """How to evaluate: rollouts with the same seeds for every setting (paired)."""

    trials: dict[str, int] | int = 10
    """Rollouts per task: one count for all, or task -> count."""
    seed: int = 10_000
    """Seed of the first trial (kept apart from demonstration seeds)."""
    videos: int = 1
    """MP4 videos of the first few trials per run (0: none)."""
    video_settings: tuple[str, ...] = SETTINGS
    """Settings whose runs record videos (a video costs about a minute of CPU)."""
    chunk: int = 5
    """Trials per mapped evaluation task."""

    @pydantic.field_validator("trials")
    @classmethod
    def _trials(cls, v: dict[str, int] | int) -> dict[str, int] | int:
        counts = v.values() if isinstance(v, dict) else [v]
        if any(c < 1 for c in counts):
            raise ValueError("trial counts must be >= 1")
        return v

    @pydantic.field_validator("chunk")
    @classmethod
    def _chunk(cls, v: int) -> int:
        if v < 1:
            raise ValueError("chunk must be >= 1")
        return v

    @pydantic.field_validator("videos")
    @classmethod
    def _videos(cls, v: int) -> int:
        if v < 0:
            raise ValueError("videos must be >= 0")
        return v

    def trials_for(self, task: str) -> int:
        if isinstance(self.trials, dict):
            if task not in self.trials:
                raise ConfigError(f"no trial count for task {task}", field="evaluation.trials")
            return self.trials[task]
        return self.trials


class PipelineConfig(_Model):
    """Everything one pipeline invocation does; the parameter of flow ``csdw``."""

    profile: str = "custom"
    """Name of the profile this config came from (for run names)."""
    source: Source = Field(default_factory=SimSource)
    """Where demonstrations come from: sim, mcap or lerobot."""
    scoring: dict[str, Any] = Field(default_factory=dict)
    """Overrides of the CSDW scoring config (csdw_core.config.CsdwConfig fields)."""
    train: TrainingPlan = Field(default_factory=TrainingPlan)
    """Settings, seeds and training budget."""
    evaluation: EvalPlan = Field(default_factory=EvalPlan)
    """Rollout trials and videos."""
    work_dir: str = ".state/work"
    """Stage outputs, keyed by input fingerprint and config hash (resume on rerun)."""
    report_dir: str = "reports/latest"
    """Where the final table and figures are written."""
    runner: Literal["thread", "process", "dask"] = "thread"
    """Prefect task runner: threads, processes, or a local Dask cluster."""
    max_workers: int = 2
    """Parallel task runs (threads or processes or Dask workers)."""
    chunk_episodes: int = 50
    """Episodes per mapped simulate / score task."""

    @pydantic.model_validator(mode="before")
    @classmethod
    def _expand_profile(cls, data: Any) -> Any:
        """A known ``profile`` name fills every field it sets; given fields win."""
        if isinstance(data, dict) and data.get("profile") in PROFILES:
            return deep_merge(PROFILES[data["profile"]], data)
        return data

    @pydantic.field_validator("max_workers", "chunk_episodes")
    @classmethod
    def _positive(cls, v: int) -> int:
        if v < 1:
            raise ValueError("must be >= 1")
        return v

    def scoring_config(self):
        from csdw_core.config import CsdwConfig

        try:
            return CsdwConfig(**self.scoring)
        except pydantic.ValidationError as exc:
            from csdw_core.io.configs import validation_error

            raise validation_error(exc) from exc

    def tasks(self) -> list[str]:
        """Names of the data streams this config runs (sim tasks, or the source name)."""
        if isinstance(self.source, SimSource):
            return list(self.source.tasks)
        return [self.source.name]

    def config_hash(self) -> str:
        return fingerprint(self.model_dump(mode="json"))


PROFILES: dict[str, dict[str, Any]] = {
    # The test suite's profile: two tasks, a handful of everything.
    "tiny": {
        "source": {"kind": "sim", "tasks": ["cable_insertion", "package_transfer"], "episodes": 3},
        "train": {"settings": list(SETTINGS), "seeds": [0], "steps": 20},
        "evaluation": {"trials": 2, "videos": 0, "chunk": 1},
        "chunk_episodes": 2,
    },
    # `make run`: every task and setting, small enough for a coffee break.
    "small": {
        "source": {"kind": "sim", "tasks": list(TASKS), "episodes": 30},
        "train": {
            "settings": list(SETTINGS),
            "seeds": [0],
            "steps": 4000,
            "overrides": {"num_threads": 1},
        },
        "evaluation": {"trials": 10, "videos": 1, "video_settings": ["csdw"], "chunk": 5},
        "chunk_episodes": 10,
    },
    # `make reproduce-table1` (default): under 45 minutes on a 2-core CPU.
    # 80 demos/task, 16k steps x batch 64 (~25 epochs of cable_insertion's 42k frames); one
    # run without videos took 1223 s wall (~60 s per training run). One torch thread: on the
    # shared 2-core machine two threads collapse to ~0.5-1k samples/s when another process
    # holds a core (1 thread: ~16-18k samples/s).
    "quick": {
        "source": {"kind": "sim", "tasks": list(TASKS), "episodes": 80},
        "train": {
            "settings": list(SETTINGS),
            "seeds": [0],
            "steps": 16000,
            "overrides": {"num_threads": 1},
        },
        "evaluation": {"trials": 30, "videos": 1, "video_settings": ["csdw"], "chunk": 10},
        "chunk_episodes": 10,
    },
    # `make reproduce-table1 PROFILE=full`: the paper's demonstration and trial counts.
    "full": {
        "source": {
            "kind": "sim",
            "tasks": list(TASKS),
            "episodes": {"cable_insertion": 482, "connector_mating": 1044, "package_transfer": 151},
        },
        "train": {"settings": list(SETTINGS), "seeds": [0, 1, 2], "steps": 20000},
        "evaluation": {
            "trials": {"cable_insertion": 35, "connector_mating": 30, "package_transfer": 30},
            "videos": 2,
            "chunk": 5,
        },
        "chunk_episodes": 50,
    },
}
"""Named presets of PipelineConfig; ``PipelineConfig(profile="quick")`` expands one."""


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``base`` updated recursively with ``override`` (new dicts; inputs unchanged)."""
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


# --------------------------------------------------------------------------- keys


def fingerprint(*parts: Any) -> str:
    """A stable sha256 (hex) of JSON-able parts; paths are hashed by content."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, Path):
            h.update(file_fingerprint(part).encode())
        else:
            h.update(json.dumps(part, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()


def file_fingerprint(path: Path) -> str:
    """sha256 of a file's bytes, or of a directory's files (names + bytes)."""
    h = hashlib.sha256()
    path = Path(path)
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        h.update(str(f.relative_to(path) if f != path else f.name).encode())
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def stage_key(stage: str, *parts: Any) -> str:
    """Key of a stage's output directory: the stage name, its inputs' keys and config."""
    return f"{stage}-{fingerprint(stage, *parts)[:16]}"


def stage_dir(work_dir: str | Path, group: str, key: str) -> Path:
    return Path(work_dir) / group / key


def completed(out: Path) -> dict | None:
    """The recorded result of a finished stage directory, or None."""
    marker = out / SUCCESS
    if marker.is_file():
        return json.loads(marker.read_text())
    return None


def run_stage(out: Path, body: Callable[[Path], dict], *, resumable: bool = False) -> dict:
    """Run ``body(tmp_dir)`` unless ``out`` is complete; publish its directory atomically.

    ``body`` writes into a temporary directory and returns a JSON-able
    result (paths relative to the directory are made absolute on return). The
    directory is renamed into place with the ``_SUCCESS.json`` marker last, so a
    killed stage leaves nothing that looks finished. A ``resumable`` stage gets
    back the temporary directory a killed attempt left (its checkpoints); any
    other stage starts from an empty one.
    """
    done = completed(out)
    if done is not None:
        return _absolute(done, out) | {"cached": True}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial"
    if tmp.exists() and not resumable:
        # A previous attempt was killed mid-stage: start this stage afresh. Stages
        # that resume inside themselves (training) keep their checkpoints here.
        shutil.rmtree(tmp)
    tmp.mkdir(exist_ok=True)
    started = time.perf_counter()
    result = body(tmp)
    result = dict(result)
    result["seconds"] = round(time.perf_counter() - started, 3)
    (tmp / SUCCESS).write_text(json.dumps(_relative(result, tmp), indent=2, default=str))
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return _absolute(json.loads((out / SUCCESS).read_text()), out) | {"cached": False}


def _relative(obj: Any, base: Path) -> Any:
    if isinstance(obj, dict):
        return {k: _relative(v, base) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_relative(v, base) for v in obj]
    if isinstance(obj, Path | str):
        text, root = str(obj), str(base)
        if text == root:
            return "@/"
        if text.startswith(root + "/"):
            return "@/" + text[len(root) + 1 :]
        return text
    return obj


def _absolute(obj: Any, base: Path) -> Any:
    if isinstance(obj, dict):
        return {k: _absolute(v, base) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_absolute(v, base) for v in obj]
    if isinstance(obj, str) and obj.startswith("@/"):
        return str(base / obj[2:]) if obj[2:] else str(base)
    return obj


def chunks(items: Sequence[Any], size: int) -> list[list[Any]]:
    """Consecutive chunks of ``items`` of at most ``size``."""
    return [list(items[i : i + size]) for i in range(0, len(items), size)]


def load_pipeline_config(path: str | Path | None = None, **overrides: Any) -> PipelineConfig:
    """A PipelineConfig from a YAML/JSON file, with errors naming the field."""
    from csdw_core.io.configs import load_model

    return load_model(PipelineConfig, path, **overrides)


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten a nested mapping into dotted keys (for MLflow params)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def iter_trial_seeds(plan: EvalPlan, task: str) -> Iterable[int]:
    return range(plan.seed, plan.seed + plan.trials_for(task))
