"""``PipelineConfig``: everything one pipeline invocation does, built from the stage configs.

Its fields are the stage configs themselves (``scoring: CsdwConfig``,
``sim: SimConfig``, ``train: TrainingPlan`` (a ``TrainConfig`` plus settings and
seeds), ``evaluation: EvalPlan``), so every knob is validated where it is
defined, unknown keys are refused at every level, and the JSON Schema that
Prefect checks at run creation carries the same bounds. A ``profile`` fills in
every field it names; fields given explicitly win.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import pydantic
from pydantic import BaseModel, ConfigDict, Field

from csdw_core.config import CsdwConfig
from csdw_core.constants import SETTINGS, TASKS
from csdw_core.errors import ConfigError
from csdw_core.pipeline.store import fingerprint
from csdw_core.policy.configuration import TrainConfig
from csdw_core.settings import setting_names
from csdw_core.sim.config import SimConfig

NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
"""Source names become directory and experiment names: no separators, no ``..``."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)


def _counts(v: dict[str, int] | int, what: str) -> dict[str, int] | int:
    counts = v.values() if isinstance(v, dict) else [v]
    if any(c < 1 for c in counts):
        raise ValueError(f"{what} counts must be >= 1")
    return v


def _count_for(counts: dict[str, int] | int, task: str, what: str, field: str) -> int:
    """One count for every task, or the task's entry of a mapping."""
    if not isinstance(counts, dict):
        return counts
    if task not in counts:
        raise ConfigError(f"no {what} count for task {task}", field=field)
    return counts[task]


class SimSource(_Model):
    """Demonstrations recorded from the MuJoCo benchmark's scripted teleoperator."""

    kind: Literal["sim"] = "sim"
    tasks: tuple[str, ...] = TASKS
    """Benchmark tasks to simulate (short names, csdw_core.constants.TASKS)."""
    episodes: dict[str, Annotated[int, Field(ge=1)]] | Annotated[int, Field(ge=1)] = 20
    """Demonstrations per task: one count for all, or a mapping task -> count."""
    seed: int = Field(0, ge=0)
    """Seed of the first demonstration; demo i uses seed + i."""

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
        return _counts(v, "episode")

    def episodes_for(self, task: str) -> int:
        return _count_for(self.episodes, task, "episode", "source.episodes")

    def seeds_for(self, task: str) -> list[int]:
        """Demonstration seeds of ``task``."""
        return list(range(self.seed, self.seed + self.episodes_for(task)))


class McapSource(_Model):
    """Raw teleop logs (one MCAP per demonstration) and the topic map that reads them."""

    kind: Literal["mcap"] = "mcap"
    name: str = Field("mcap", pattern=NAME_PATTERN)
    """Name of this data source (the MLflow experiment is csdw/<name>)."""
    paths: tuple[str, ...] = Field(..., min_length=1)
    """MCAP files, directories or globs."""
    topic_map: str
    """Path of the topic map (YAML or JSON)."""
    fps: int = Field(30, ge=1, le=1000)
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
    name: str = Field("lerobot", pattern=NAME_PATTERN)
    """Name of this data source (the MLflow experiment is csdw/<name>)."""
    root: str | None = None
    """Local dataset root (with ``repo_id``: where that dataset lives; None: resolve ``repo_id``)."""
    repo_id: str | None = Field(
        None, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*/[A-Za-z0-9][A-Za-z0-9_.-]*$"
    )
    """Hugging Face dataset id (``owner/name``), resolved from the local caches when ``root`` is
    None: LeRobot's own (``$HF_LEROBOT_HOME/<repo_id>``), else the Hugging Face hub cache, which
    downloads it when the machine is online (``HF_HUB_OFFLINE=1``: cache only)."""
    revision: str | None = None
    """Branch, tag or commit of ``repo_id`` (None: the hub's default branch)."""
    command_key: str = "action"
    """Feature holding the operator's commands."""
    state_key: str = "observation.state"
    """Feature holding the measured joint positions."""
    channel_map: str | None = None
    """Channel map (YAML/JSON) when command and state names differ."""
    eval_task: str | None = None
    """Benchmark task to evaluate policies in (None: no rollouts)."""

    @pydantic.model_validator(mode="after")
    def _root_or_repo(self) -> LeRobotSource:
        if self.root is None and self.repo_id is None:
            raise ValueError("give the dataset's root, its repo_id, or both")
        return self


Source = Annotated[SimSource | McapSource | LeRobotSource, Field(discriminator="kind")]


class TrainingPlan(TrainConfig):
    """What to train: settings x seeds; every other field is the shared :class:`TrainConfig`."""

    settings: tuple[str, ...] = Field(SETTINGS, min_length=1)
    """Supervision settings to train (registered in csdw_core.settings)."""
    seeds: tuple[Annotated[int, Field(ge=0)], ...] = Field((0,), min_length=1)
    """Training seeds; each (setting, seed) is one policy and one MLflow child run."""
    steps: int = Field(2000, ge=1)
    """Optimisation steps per training run."""

    @pydantic.field_validator("settings")
    @classmethod
    def _known_settings(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        known = setting_names()
        unknown = [s for s in v if s not in known]
        if unknown:
            raise ValueError(f"unknown setting(s) {unknown}; choose from {list(known)}")
        if len(set(v)) != len(v):
            raise ValueError(f"settings repeat: {list(v)}")
        return v

    @pydantic.model_validator(mode="after")
    def _one_seed_field(self) -> TrainingPlan:
        if self.seed != 0:
            raise ValueError("set the training seeds with train.seeds, not train.seed")
        return self

    def run_config(self, seed: int) -> TrainConfig:
        """The :class:`TrainConfig` of one training run (identical for every setting)."""
        fields = self.model_dump(exclude={"settings", "seeds"})
        return TrainConfig(**{**fields, "seed": seed})


class EvalPlan(_Model):
    """How to evaluate: rollouts with the same seeds for every setting (paired)."""

    trials: dict[str, Annotated[int, Field(ge=1)]] | Annotated[int, Field(ge=1)] = 10
    """Rollouts per task: one count for all, or task -> count."""
    seed: int = Field(10_000, ge=0)
    """Seed of the first trial. With a sim source, the trial seeds ``seed .. seed + trials - 1``
    of every task must not overlap that task's demonstration seeds (``source.seed ..
    source.seed + episodes - 1``): a config that would evaluate on a demo's initial
    conditions is refused."""
    videos: int = Field(1, ge=0)
    """MP4 videos of the first few trials per run (0: none)."""
    video_settings: tuple[str, ...] = SETTINGS
    """Settings whose runs record videos (a video costs about a minute of CPU)."""
    chunk: int = Field(5, ge=1)
    """Trials per mapped evaluation task."""
    temporal_ensemble: float | None = Field(None, ge=0, le=10, allow_inf_nan=False)
    """How every policy is executed in the trials (the same for all settings): None = the
    receding horizon (``train.policy.n_action_steps`` targets per chunk, then re-plan); a
    coefficient = ACT's temporal ensembling (a chunk per step, overlapping predictions
    averaged with weights ``exp(-coeff * i)``, oldest first; :mod:`csdw_core.execution`)."""
    validation_seed: int = Field(50_000, ge=0)
    """Seed of the first validation trial: the seeds diagnostics roll out on to choose policy
    and training hyperparameters (``validation_seed .. validation_seed + validation_trials -
    1``), disjoint from the evaluation seeds (checked) and far from the demonstrations'
    (0, 1, ...). Table 1 never uses them, and nothing is chosen on the evaluation seeds."""
    validation_trials: int = Field(20, ge=1)
    """Number of validation trials per task."""

    @pydantic.field_validator("trials")
    @classmethod
    def _trials(cls, v: dict[str, int] | int) -> dict[str, int] | int:
        return _counts(v, "trial")

    def trials_for(self, task: str) -> int:
        return _count_for(self.trials, task, "trial", "evaluation.trials")

    def seeds_for(self, task: str) -> list[int]:
        """Trial seeds of ``task`` (the same for every setting and training seed)."""
        return list(range(self.seed, self.seed + self.trials_for(task)))

    def validation_seeds(self) -> list[int]:
        """Validation trial seeds (the same for every task; never evaluation seeds)."""
        return list(range(self.validation_seed, self.validation_seed + self.validation_trials))

    @pydantic.model_validator(mode="after")
    def _validation_apart_from_evaluation(self) -> EvalPlan:
        counts = self.trials.values() if isinstance(self.trials, dict) else [self.trials]
        last = self.seed + max(counts) - 1
        v_last = self.validation_seed + self.validation_trials - 1
        if self.validation_seed <= last and self.seed <= v_last:
            raise ValueError(
                f"validation seeds {self.validation_seed}..{v_last} overlap the evaluation "
                f"seeds {self.seed}..{last}: move evaluation.validation_seed"
            )
        return self


ProfileName = Literal["custom", "tiny", "small", "quick", "full", "gpu"]


class PipelineConfig(_Model):
    """Everything one pipeline invocation does; the parameter of flow ``csdw``."""

    profile: ProfileName = "custom"
    """Preset this config starts from (tiny, small, quick, full, gpu); custom = none."""
    source: Source = Field(default_factory=SimSource)
    """Where demonstrations come from: sim, mcap or lerobot."""
    scoring: CsdwConfig = Field(default_factory=CsdwConfig)
    """Calibration, scoring and label config (DESIGN.md section 3)."""
    sim: SimConfig = Field(default_factory=SimConfig)
    """The simulator's controller and geometry: for demonstrations and for rollouts."""
    train: TrainingPlan = Field(default_factory=TrainingPlan)
    """Settings, seeds and the shared trainer/policy config."""
    evaluation: EvalPlan = Field(default_factory=EvalPlan)
    """Rollout trials and videos."""
    work_dir: str = ".state/work"
    """Stage outputs, keyed by input fingerprint and config hash (resume on rerun)."""
    report_dir: str = "reports/latest"
    """Where the final table and figures are written."""
    runner: Literal["thread", "process", "dask"] = "thread"
    """Prefect task runner: threads, processes, or a local Dask cluster."""
    max_workers: int = Field(2, ge=1, le=256)
    """Parallel task runs (threads or processes or Dask workers)."""
    chunk_episodes: int = Field(50, ge=1)
    """Episodes per mapped simulate / score task."""

    @pydantic.model_validator(mode="before")
    @classmethod
    def _expand_profile(cls, data: Any) -> Any:
        """A known ``profile`` fills every field it sets; given fields win.

        A profile's ``source`` (simulated demonstrations) applies only when the
        config's own source is simulated too: for MCAP or LeRobot data a profile
        sets the training and evaluation budget and nothing else.
        """
        if not isinstance(data, dict) or data.get("profile", "custom") == "custom":
            return data
        name = data["profile"]
        if name not in PROFILES:
            return data  # the Literal reports the unknown name with the choices
        preset = dict(PROFILES[name])
        source = data.get("source")
        kind = (
            source.get("kind", "sim")
            if isinstance(source, dict)
            else getattr(source, "kind", "sim")
        )
        if kind != "sim":
            preset.pop("source", None)
        return deep_merge(preset, data)

    @pydantic.model_validator(mode="after")
    def _eval_seeds_apart_from_demos(self) -> PipelineConfig:
        """Refuse trial seeds that are demonstration seeds (rollouts on training conditions)."""
        if not isinstance(self.source, SimSource):
            return self
        for task in self.source.tasks:
            demos = _seed_range(self.source, task)
            plan = self.evaluation
            validation = (plan.validation_seed, plan.validation_seed + plan.validation_trials - 1)
            for what, trials in (
                ("evaluation", _seed_range(plan, task)),
                ("validation", validation),
            ):
                if demos is None or trials is None:
                    continue  # a missing per-task count is reported where it is used
                low, high = max(demos[0], trials[0]), min(demos[1], trials[1])
                if low <= high:
                    raise ValueError(
                        f"{what} seeds {trials[0]}..{trials[1]} of {task} overlap its "
                        f"demonstration seeds {demos[0]}..{demos[1]} (seeds {low}..{high}): "
                        f"move evaluation.{'seed' if what == 'evaluation' else 'validation_seed'} "
                        "past the demonstrations or source.seed below it"
                    )
        return self

    def tasks(self) -> list[str]:
        """Names of the data streams this config runs (sim tasks, or the source name)."""
        if isinstance(self.source, SimSource):
            return list(self.source.tasks)
        return [self.source.name]

    def eval_task(self, task: str) -> str | None:
        """The benchmark task whose env evaluates policies of ``task`` (None: no rollouts)."""
        if isinstance(self.source, SimSource):
            return task
        return self.source.eval_task

    def channel_map(self) -> Path | None:
        cmap = getattr(self.source, "channel_map", None)
        return None if cmap is None else Path(cmap)

    def config_hash(self) -> str:
        return fingerprint(self.model_dump(mode="json"))


def _seed_range(plan: SimSource | EvalPlan, task: str) -> tuple[int, int] | None:
    """First and last seed of ``task`` under a source (demos) or an eval plan (trials)."""
    counts = plan.episodes if isinstance(plan, SimSource) else plan.trials
    n = counts.get(task) if isinstance(counts, dict) else counts
    return None if n is None else (plan.seed, plan.seed + n - 1)


PROFILES: dict[str, dict[str, Any]] = {
    # The test suite's profile: two tasks, a handful of everything.
    "tiny": {
        "source": {"kind": "sim", "tasks": ["cable_insertion", "package_transfer"], "episodes": 3},
        "train": {
            "settings": list(SETTINGS),
            "seeds": [0],
            "steps": 20,
            "policy": {"state_delta": True},
        },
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
            "num_threads": 1,
            "policy": {"state_delta": True},
        },
        "evaluation": {
            "trials": 10,
            "videos": 1,
            "video_settings": ["csdw"],
            "chunk": 5,
            "temporal_ensemble": 0.01,
        },
        "chunk_episodes": 10,
    },
    # `make reproduce-table1` (default): three training seeds x 50 paired trials per policy.
    # 80 demos/task, 32k steps x batch 64 (~50 epochs of cable_insertion's 42k frames), the
    # state-delta observation (Command-only validation diagnostics, BENCHMARKS.md: at 16k
    # steps the Command policy stayed below the paper's Command row on both insertion
    # tasks; 32k lifted full insertion 50 -> 68 % on cable and 30 -> 58 % on connector on
    # validation seeds, 200 demos at 16k or 40k steps did not). 36 training runs (~2 min
    # each on a quiet core at ~16-18k samples/s, one torch thread: on two shared cores
    # two threads collapse to ~0.5-1k samples/s) and 1,800 trials.
    "quick": {
        "source": {"kind": "sim", "tasks": list(TASKS), "episodes": 80},
        "train": {
            "settings": list(SETTINGS),
            "seeds": [0, 1, 2],
            "steps": 32000,
            "num_threads": 1,
            "policy": {"state_delta": True},
        },
        "evaluation": {
            "trials": 50,
            "videos": 1,
            "video_settings": ["csdw"],
            "chunk": 10,
            "temporal_ensemble": 0.01,
        },
        "chunk_episodes": 10,
    },
    # `make reproduce-table1 PROFILE=full`: the paper's demonstration and trial counts with
    # the quick profile's policy, training (32k steps x batch 64, three seeds, one torch
    # thread) and execution, so the two tables differ only in data and trial counts.
    "full": {
        "source": {
            "kind": "sim",
            "tasks": list(TASKS),
            "episodes": {"cable_insertion": 482, "connector_mating": 1044, "package_transfer": 151},
        },
        "train": {
            "settings": list(SETTINGS),
            "seeds": [0, 1, 2],
            "steps": 32000,
            "num_threads": 1,
            "policy": {"state_delta": True},
        },
        "evaluation": {
            "trials": {"cable_insertion": 35, "connector_mating": 30, "package_transfer": 30},
            "videos": 1,
            "video_settings": ["csdw"],
            "chunk": 10,
            "temporal_ensemble": 0.01,
        },
        "chunk_episodes": 50,
    },
    # `make reproduce-table1 PROFILE=gpu`: the full profile's data and trials with a larger
    # policy (4 x 1024 MLP, batch 256, bf16 autocast) trained on CUDA; refused without a GPU.
    # Rollouts stay on the CPU (one env step per policy call).
    "gpu": {
        "source": {
            "kind": "sim",
            "tasks": list(TASKS),
            "episodes": {"cable_insertion": 482, "connector_mating": 1044, "package_transfer": 151},
        },
        "train": {
            "settings": list(SETTINGS),
            "seeds": [0, 1, 2],
            "steps": 40000,
            "batch_size": 256,
            "lr": 5e-4,
            "device": "cuda",
            "policy": {"state_delta": True, "hidden_dim": 1024, "num_layers": 4},
        },
        "evaluation": {
            "trials": {"cable_insertion": 50, "connector_mating": 50, "package_transfer": 50},
            "videos": 1,
            "video_settings": ["csdw"],
            "chunk": 10,
            "temporal_ensemble": 0.01,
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


def load_pipeline_config(path: str | Path | None = None, **overrides: Any) -> PipelineConfig:
    """A PipelineConfig from a YAML/JSON file, with errors naming the field."""
    from csdw_core.io.configs import load_model

    return load_model(PipelineConfig, path, **overrides)
