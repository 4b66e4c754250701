"""The controlled sweeps of issue 13: when does command information matter?

Three sweeps, each a list of grid points run through the pipeline's own keyed
stages (:mod:`csdw_core.pipeline.store`: cached and resumable), with the
numbers aggregated here (no Prefect, no MLflow; ``flows/ablations.py`` adds
both):

* ``replay`` (mechanism, open loop): for every insertion task and every value
  of one simulator knob at a time (joint-impedance scale, latency, seat travel
  ``d``, latch force ``F``), stage ``replay`` records demonstrations under that
  config and replays their commands and their State-as-Action targets.
* ``mechanism`` (learned): State and Command policies trained and evaluated
  (paired trial seeds) at several stiffness scales of one task.
* ``weighting``: variants of the CSDW weighting (gamma, Hybrid percentile, each
  score term alone or left out, channel groups, the literal formulas); every
  variant's localisation by ground-truth phase on every task, and learned
  success (paired with the default variant: same data, training seeds and
  trial seeds) for the variants the profile trains.

The quasi-static prediction: a State target asks for the seat at most, so the
arm pushes with about ``K_ax d`` against the latch ``F`` and the engaged
friction ``f``; State can seat the part only when the margin
``K_ax d / (F + f)`` exceeds 1, and the State-vs-Command gap should close there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from csdw_core.ablations_stats import (
    ARMS,
    DEFAULT_ARM,
    Results,
    _trains_weights,
    arm_comparisons,
    arm_rates,
    arm_trials,
    replay_gap,
)
from csdw_core.constants import TASK_STAGES
from csdw_core.pipeline import driver, store
from csdw_core.pipeline.config import PipelineConfig, deep_merge
from csdw_core.pipeline.stages import replay
from csdw_core.pipeline.stages.base import StageParams, StageResult
from csdw_core.sim.config import SimConfig

INSERTION_TASKS = ("cable_insertion", "connector_mating")
"""The tasks with a latch (the mechanism sweep's tasks)."""
AXES = ("stiffness_scale", "latency_ms", "seat_travel", "latch_force")
"""The mechanism sweep's knobs, varied one at a time around the default config."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


# --------------------------------------------------------------------------- the plan


class ReplayGrid(_Model):
    """Open-loop replays: one knob at a time, every value on every task, ``seeds`` each."""

    tasks: tuple[str, ...] = INSERTION_TASKS
    """Insertion tasks to sweep."""
    seeds: int = Field(4, ge=1, le=1000)
    """Demonstrations (and replay pairs) per grid point and task."""
    seed: int = Field(0, ge=0)
    """First demonstration seed."""
    stiffness_scale: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0, 8.0)
    """Joint-impedance scales (``SimConfig.arm.stiffness_scale``)."""
    latency_ms: tuple[float, ...] = (0.0, 120.0)
    """Command latencies (ms) besides the default (``SimConfig.latency_ms``)."""
    seat_travel: tuple[float, ...] = (0.012, 0.024)
    """Seat travels ``d`` (m) besides the default (the task's ``InsertionConfig.seat_travel``)."""
    latch_force: tuple[float, ...] = (0.5, 2.0)
    """Latch forces ``F`` (N) besides the default (the task's ``InsertionConfig.latch_force``)."""

    @field_validator("tasks")
    @classmethod
    def _insertion(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        bad = [t for t in v if t not in INSERTION_TASKS]
        if bad:
            raise ValueError(f"replay tasks must be insertion tasks {INSERTION_TASKS}, got {bad}")
        return v

    @field_validator("stiffness_scale", "latency_ms", "seat_travel", "latch_force")
    @classmethod
    def _finite(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not (math.isfinite(x) and x >= 0) for x in v):
            raise ValueError(f"sweep values must be finite and >= 0, got {v}")
        return tuple(dict.fromkeys(float(x) for x in v))


class MechanismLearned(_Model):
    """Learned State vs Command policies along the stiffness axis of one task."""

    task: str = "cable_insertion"
    """Insertion task."""
    stiffness_scale: tuple[float, ...] = (1.0, 4.0, 8.0)
    """Stiffness scales to train at (empty: skip the learned mechanism sweep)."""
    overrides: dict[str, Any] = Field(default_factory=dict)
    """PipelineConfig fields for this sweep's budget (e.g. ``{"train": {"steps": 4000}}``)."""

    @field_validator("task")
    @classmethod
    def _insertion(cls, v: str) -> str:
        if v not in INSERTION_TASKS:
            raise ValueError(f"task must be an insertion task {INSERTION_TASKS}, got {v}")
        return v


class WeightingGrid(_Model):
    """Weighting variants (names of :data:`ARMS`): localisation everywhere, learning for some."""

    arms: tuple[str, ...] = ()
    """Variants whose localisation is measured (``default`` is always added)."""
    tasks: tuple[str, ...] = ()
    """Tasks of the localisation breakdown (empty: every task of the base profile)."""
    learned_arms: tuple[str, ...] = ()
    """Variants trained and evaluated (paired with ``default``)."""
    learned_tasks: tuple[str, ...] = ()
    """Tasks the learned variants are trained on."""

    @field_validator("arms", "learned_arms")
    @classmethod
    def _known(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        bad = [a for a in v if a not in ARMS]
        if bad:
            raise ValueError(f"unknown weighting variant(s) {bad}; choose from {list(ARMS)}")
        return v


class AblationPlan(_Model):
    """Everything ``make ablations`` runs; ``profile`` picks :data:`ABLATION_PROFILES`."""

    profile: Literal["tiny", "quick", "full", "custom"] = "custom"
    """Preset (tiny, quick, full); its Table 1 pipeline profile is the base config."""
    base: PipelineConfig = Field(default_factory=lambda: PipelineConfig(profile="tiny"))
    """Table 1's config: data, training seeds, trial seeds and budget of the weighting sweep."""
    replay: ReplayGrid = ReplayGrid()
    """Open-loop mechanism sweep."""
    mechanism: MechanismLearned = MechanismLearned(stiffness_scale=())
    """Learned State vs Command along the stiffness axis."""
    weighting: WeightingGrid = WeightingGrid()
    """Weighting variants."""
    report_dir: str = "reports/ablations"
    """Where the figures and ``ablations.md`` go."""

    @model_validator(mode="before")
    @classmethod
    def _expand_profile(cls, data: Any) -> Any:
        """A named ``profile`` fills every field it sets; fields given explicitly win."""
        if isinstance(data, dict) and data.get("profile", "custom") in ABLATION_PROFILES:
            return deep_merge(ABLATION_PROFILES[data["profile"]], data)
        return data

    @classmethod
    def from_profile(cls, name: str, **overrides: Any) -> AblationPlan:
        """The preset ``name`` with ``overrides`` merged in (nested dicts merge)."""
        if name not in ABLATION_PROFILES:
            raise ValueError(f"unknown ablation profile {name!r}; choose {list(ABLATION_PROFILES)}")
        return cls.model_validate({**overrides, "profile": name})

    @property
    def work_dir(self) -> str:
        """The pipeline's work directory: Table 1's stages are reused when keys match."""
        return str(Path(self.base.work_dir).resolve())


# --------------------------------------------------------------------------- profiles

_LOCALISED_ARMS = tuple(a for a in ARMS if ARMS[a].setting == "csdw" and a != DEFAULT_ARM)
_QUICK_ARMS = (
    *(a for a in _LOCALISED_ARMS if a == "gamma=2" or ARMS[a].group in ("terms", "channels")),
    "literal",
)
_QUICK_LEARNED = ("gamma=0", "hybrid p60", "hybrid p90")
ABLATION_PROFILES: dict[str, dict[str, Any]] = {
    # Tests and a first look: a minute or two.
    "tiny": {
        "profile": "tiny",
        "base": {"profile": "tiny", "source": {"tasks": ["cable_insertion"], "episodes": 3}},
        "replay": {
            "tasks": ["connector_mating"],
            "seeds": 1,
            "stiffness_scale": [0.5, 8.0],
            "latency_ms": [],
            "seat_travel": [],
            "latch_force": [],
        },
        "mechanism": {"task": "cable_insertion", "stiffness_scale": [1.0, 8.0]},
        "weighting": {
            "arms": ["gamma=2", "without C_r"],
            "tasks": ["cable_insertion"],
            "learned_arms": ["gamma=2"],
            "learned_tasks": ["cable_insertion"],
        },
        "report_dir": "reports/ablations-tiny",
    },
    # `make ablations` (default): fits an hour on two cores (measured: 58.1 min at 323693f,
    # BENCHMARKS.md "Ablations"). Table 1's quick data, policy, training, trial seeds and
    # execution throughout (its stages are reused when they exist); the learned mechanism
    # points train training seed 0 only.
    "quick": {
        "profile": "quick",
        "base": {"profile": "quick"},
        "replay": {"seeds": 6},
        "mechanism": {
            "task": "cable_insertion",
            "stiffness_scale": [1.0, 4.0, 8.0],
            "overrides": {
                "source": {"tasks": ["cable_insertion"]},
                "train": {"settings": ["state", "command"], "seeds": [0]},
                "evaluation": {"videos": 0},
            },
        },
        "weighting": {
            "arms": list(_QUICK_ARMS),
            # gamma 0 (= Command), 1 (default) and the Hybrid percentile 60 (= Table 1's
            # Hybrid), 90: 12 policies and 600 trials, two points on each axis: 58.1 min from
            # nothing on two cores (323693f). With 21 policies (gamma 0/1/2/4, percentile
            # 40/60/90) it took 70.1 min, with 15 (gamma 0/1/4, 60/90) 65.3 min, both before
            # simulation went to the stage pool; gamma 0.5, 2, 4 and percentiles 40, 80 run
            # in `full`.
            "learned_arms": list(_QUICK_LEARNED),
            "learned_tasks": ["cable_insertion"],
        },
    },
    # Everything on every task with Table 1's full budget (many hours).
    "full": {
        "profile": "full",
        "base": {"profile": "full"},
        "replay": {
            "seeds": 20,
            "stiffness_scale": [0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0],
            "latency_ms": [0.0, 120.0],
            "seat_travel": [0.003, 0.012, 0.018, 0.024],
            "latch_force": [0.2, 0.5, 1.0, 2.0, 4.0],
        },
        "mechanism": {"task": "cable_insertion", "stiffness_scale": [0.5, 1.0, 2.0, 4.0, 8.0]},
        "weighting": {
            "arms": list(_LOCALISED_ARMS),
            "learned_arms": [a for a in ARMS if a != DEFAULT_ARM],
            "learned_tasks": ["cable_insertion", "connector_mating", "package_transfer"],
        },
    },
}
"""Named ablation presets; ``base`` is the Table 1 pipeline profile of the same name."""


# --------------------------------------------------------------------------- grid points


@dataclass(frozen=True)
class ReplayPoint:
    """One open-loop grid point: a knob at one value on one task."""

    task: str
    axis: str
    value: float
    sim: SimConfig

    @property
    def name(self) -> str:
        return f"{self.task} {self.axis}={self.value:g}"

    def swept(self) -> dict[str, Any]:
        """The four knobs at this point (MLflow params), and which one is varied."""
        ins = replay._insertion(self.sim, self.task)
        return {
            "task": self.task,
            "axis": self.axis,
            "stiffness_scale": self.sim.arm.stiffness_scale,
            "latency_ms": self.sim.latency_ms,
            "seat_travel": ins.seat_travel,
            "latch_force": ins.latch_force,
            "friction": ins.friction,
        }


def sim_at(base: SimConfig, task: str, axis: str, value: float) -> SimConfig:
    """``base`` with one knob of :data:`AXES` set (an insertion knob on ``task``'s latch)."""
    data = base.model_dump()
    if axis == "stiffness_scale":
        update = {"arm": {"stiffness_scale": value}}
    elif axis == "latency_ms":
        update = {"latency_ms": value}
    elif axis in ("seat_travel", "latch_force"):
        from csdw_core.sim.registry import get_task

        key = get_task(task).task_cls.config_field
        update = {key: {axis: value}}
    else:
        raise ValueError(f"unknown axis {axis!r}; choose from {AXES}")
    return SimConfig.model_validate(deep_merge(data, update))


def replay_points(plan: AblationPlan) -> list[ReplayPoint]:
    """Every open-loop grid point of ``plan`` (the default config is the stiffness-1 point)."""
    base = plan.base.sim
    points = []
    for task in plan.replay.tasks:
        for axis in AXES:
            for value in getattr(plan.replay, axis):
                points.append(ReplayPoint(task, axis, value, sim_at(base, task, axis, value)))
    return points


# --------------------------------------------------------------------------- execution

STAGES: dict[str, Any] = {**driver.STAGES, replay.NAME: replay}
"""The pipeline's keyed stages and the sweep's own (``replay``)."""


def execute(stage: str, work: str, group: str, params: StageParams) -> StageResult:
    """One keyed stage run (or its finished directory), the pipeline's and the sweep's alike."""
    mod = STAGES[stage]
    key = store.stage_key(stage, store.code_version(tuple(mod.CODE)), store.keyed(params))
    out = Path(work) / group / key
    return store.run_stage(
        out, lambda tmp: mod.run(params, tmp), mod.Result, resumable=mod.RESUMABLE
    )


class InlineExecutor:
    """Every stage in this process, one after the other."""

    def run(self, stage: str, work: str, group: str, params: StageParams) -> StageResult:
        return execute(stage, work, group, params)

    def map(
        self, stage: str, work: str, group: str, params: Sequence[StageParams]
    ) -> list[StageResult]:
        return [execute(stage, work, group, p) for p in params]


class Hooks(Protocol):
    """What the sweeps report; the flow logs each grid point as one MLflow run."""

    def point_done(
        self,
        sweep: str,
        point: str,
        params: Mapping[str, Any],
        metrics: Mapping[str, float],
        artifacts: Sequence[Path],
    ) -> None: ...

    def report_done(self, files: Sequence[Path]) -> None: ...


class NoHooks:
    """Reports nothing."""

    def point_done(self, sweep, point, params, metrics, artifacts) -> None:
        pass

    def report_done(self, files) -> None:
        pass


@dataclass
class Prepared:
    """A task's data and weights under one config (the stages before training)."""

    dataset: Path
    calibration: Path
    weights: Path
    labels: Path
    phases: pd.DataFrame | None


def prepare(config: PipelineConfig, task: str, ex: driver.Executor) -> Prepared:
    """Simulate, ingest, calibrate, score, weigh, diagnose and label ``task`` under ``config``."""
    from csdw_core.pipeline.stages import calibrate, diagnostics, ingest, labels, score, weights

    work = str(Path(config.work_dir).resolve())
    scoring = config.scoring
    source = driver._ingest_params(config, ex, driver.NoHooks(), work, task)
    ing = ex.run("ingest", work, task, ingest.Params(source=source))
    from csdw_core.io.lerobot_io import read_info

    episodes = sorted(read_info(ing.dataset).episode_lengths)
    cal = ex.run("calibrate", work, task, calibrate.Params(dataset=ing.dataset, scoring=scoring))
    parts = ex.map(
        "score",
        work,
        task,
        [
            score.Params(
                dataset=ing.dataset,
                calibration=cal.calibration,
                scoring=scoring,
                episodes=tuple(c),
            )
            for c in store.chunks(episodes, config.chunk_episodes)
        ],
    )
    wts = ex.run(
        "weights",
        work,
        task,
        weights.Params(
            parts=tuple(p.scores for p in parts), calibration=cal.calibration, scoring=scoring
        ),
    )
    diag = ex.run(
        "diagnostics",
        work,
        task,
        diagnostics.Params(dataset=ing.dataset, weights=wts.weights, scoring=scoring),
    )
    lab = ex.run(
        "labels",
        work,
        task,
        labels.Params(
            dataset=ing.dataset, calibration=cal.calibration, weights=wts.weights, scoring=scoring
        ),
    )
    phases = pd.DataFrame(diag.phases) if diag.phases else None
    return Prepared(ing.dataset, cal.calibration, wts.weights, lab.labels, phases)


@dataclass(frozen=True)
class LearnJob:
    """One setting to train on every training seed of ``config`` and roll out on ``task``."""

    config: PipelineConfig
    task: str
    setting: str
    data: Prepared


def learn_many(jobs: Sequence[LearnJob], ex: driver.Executor) -> list[pd.DataFrame]:
    """Train every job's setting on every training seed and roll each policy out.

    All trainings of all jobs go to the executor as one map, then all evaluations as
    one map, so a sweep keeps every worker busy (one job's three seeds would leave one
    of two workers idle half the time). The jobs share one work directory and task.
    Returns, per job, its trials (``train_seed``, ``seed`` = trial seed, one bool column
    per stage) on the trial seeds every setting and variant shares.
    """
    from csdw_core.pipeline.stages import evaluate, summary, train

    if not jobs:
        return []
    groups = {(str(Path(j.config.work_dir).resolve()), j.task) for j in jobs}
    if len(groups) != 1:
        raise ValueError(
            f"learn_many: the jobs must share one work directory and task, got {groups}"
        )
    ((work, task),) = groups
    runs = [(j, seed) for j in jobs for seed in j.config.train.seeds]
    trained = ex.map(
        "train",
        work,
        task,
        [
            train.Params(
                dataset=j.data.dataset,
                labels=j.data.labels,
                weights=j.data.weights,
                setting=j.setting,
                config=j.config.train.run_config(seed),
            )
            for j, seed in runs
        ],
    )
    chunked = [
        store.chunks(j.config.evaluation.seeds_for(task), j.config.evaluation.chunk)
        for j, _ in runs
    ]
    evals = iter(
        ex.map(
            "evaluate",
            work,
            task,
            [
                evaluate.Params(
                    run_dir=tr.run_dir,
                    task=task,
                    seeds=tuple(g),
                    sim=j.config.sim,
                    temporal_ensemble=j.config.evaluation.temporal_ensemble,
                )
                for (j, _), tr, chunks in zip(runs, trained, chunked, strict=True)
                for g in chunks
            ],
        )
    )
    frames = []
    for (_, seed), chunks in zip(runs, chunked, strict=True):
        parts = tuple(next(evals).trials for _ in chunks)
        summ = ex.run("summary", work, task, summary.Params(task=task, parts=parts))
        frames.append(pd.read_parquet(summ.trials).assign(train_seed=seed))
    out, k = [], 0
    for j in jobs:  # each job's runs are consecutive, one per training seed
        n = len(j.config.train.seeds)
        out.append(pd.concat(frames[k : k + n], ignore_index=True))
        k += n
    return out


# --------------------------------------------------------------------------- the sweeps


def _with(config: PipelineConfig, update: Mapping[str, Any]) -> PipelineConfig:
    return PipelineConfig.model_validate(deep_merge(config.model_dump(mode="json"), dict(update)))


def run_replay(plan: AblationPlan, ex: driver.Executor, hooks: Hooks) -> pd.DataFrame:
    """The open-loop sweep; returns every trial with its point's knobs."""
    points = replay_points(plan)
    seeds = tuple(range(plan.replay.seed, plan.replay.seed + plan.replay.seeds))
    results = ex.map(
        "replay",
        plan.work_dir,
        "ablations-replay",
        [replay.Params(task=p.task, seeds=seeds, sim=p.sim) for p in points],
    )
    frames = []
    for p, r in zip(points, results, strict=True):
        trials = pd.read_parquet(r.trials)
        stats = replay_gap(trials)
        stats |= {"k_ax": r.k_ax, "margin": r.margin, "demo_rate": r.demo_rate}
        hooks.point_done("replay", p.name, p.swept(), stats, [r.trials])
        frames.append(trials.assign(point=p.name, **p.swept()))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def replay_table(trials: pd.DataFrame) -> pd.DataFrame:
    """Per grid point: its knobs, rates with intervals, gap and mean margin."""
    if trials.empty:
        return pd.DataFrame()
    rows = []
    keys = ["point", "task", "axis", "stiffness_scale", "latency_ms", "seat_travel", "latch_force"]
    for values, g in trials.groupby(keys, sort=False):
        row = dict(zip(keys, values, strict=True))
        row |= replay_gap(g)
        row["k_ax"] = float(g["k_ax"].mean())
        row["margin"] = float(g["margin"].mean())
        row["demo_rate"] = float(g["demo"].mean())
        rows.append(row)
    return pd.DataFrame(rows)


def run_mechanism(
    plan: AblationPlan,
    ex: driver.Executor,
    hooks: Hooks,
    done: Callable[[pd.DataFrame], None] | None = None,
) -> pd.DataFrame:
    """Learned State vs Command at each stiffness scale (paired trial seeds).

    ``done(table)`` is called after each stiffness point (the report is rewritten there).
    """
    from csdw_core.report import paired_table

    spec = plan.mechanism
    rows = []
    points = []
    for s in spec.stiffness_scale:
        sim = sim_at(plan.base.sim, spec.task, "stiffness_scale", s)
        config = _with(plan.base, deep_merge(dict(spec.overrides), {"sim": sim.model_dump()}))
        points.append((s, sim, config, prepare(config, spec.task, ex)))
    jobs = [
        LearnJob(config, spec.task, setting, data)
        for _, _, config, data in points
        for setting in ("state", "command")
    ]
    learned = iter(learn_many(jobs, ex))
    for s, sim, config, _ in points:
        trials = {setting: next(learned) for setting in ("state", "command")}
        table = arm_trials(trials, spec.task)
        final = TASK_STAGES[spec.task][-1]
        paired = paired_table(table, [spec.task], [("command", "state")])
        row = paired[paired.stage == final].iloc[0]
        seeds = tuple(range(plan.replay.seed, plan.replay.seed + plan.replay.seeds))
        rep = ex.run(
            "replay",
            plan.work_dir,
            "ablations-replay",
            replay.Params(task=spec.task, seeds=seeds, sim=sim),
        )
        rates = arm_rates(table, spec.task)
        rates = rates[rates.stage == final].set_index("arm")
        metrics = {
            "state_rate": float(rates.loc["state", "rate"]),
            "command_rate": float(rates.loc["command", "rate"]),
            "gap": float(row["diff"]),
            "gap_low": float(row["ci_low"]),
            "gap_high": float(row["ci_high"]),
            "p": float(row["p"]),
            "k_ax": rep.k_ax,
            "margin": rep.margin,
            "trials": float(row["pairs"]),
        }
        swept = {
            "task": spec.task,
            "stiffness_scale": s,
            "episodes": config.source.episodes_for(spec.task),
            "steps": config.train.steps,
            "train_seeds": len(config.train.seeds),
        }
        hooks.point_done("mechanism", f"{spec.task} stiffness={s:g}", swept, metrics, [])
        rows.append(swept | metrics)
        if done is not None:
            done(pd.DataFrame(rows))
    return pd.DataFrame(rows)


def _arm_config(base: PipelineConfig, name: str) -> PipelineConfig:
    """``base`` with variant ``name``'s scoring (the Command setting keeps the default's)."""
    arm = ARMS[name]
    scoring = base.scoring if arm.setting == "command" else arm.config(base.scoring)
    return _with(base, {"scoring": scoring.model_dump(mode="json")})


def _weighting_arms(plan: AblationPlan) -> tuple[list[str], list[str]]:
    """(every variant of the sweep, the learned ones), ``default`` first in both."""
    spec = plan.weighting
    arms = list(dict.fromkeys([DEFAULT_ARM, *spec.arms, *spec.learned_arms]))
    learned = list(dict.fromkeys([DEFAULT_ARM, *spec.learned_arms])) if spec.learned_arms else []
    return arms, learned


def run_localisation(
    plan: AblationPlan, ex: driver.Executor, hooks: Hooks
) -> tuple[dict[str, dict[str, pd.DataFrame]], dict[str, dict[str, float]]]:
    """Every weighted variant's breakdown by ground-truth phase on every task.

    Returns ``task -> variant -> table`` and the per-variant metrics (variants that
    are not trained are logged here; the learned ones after training).
    """
    arms, learned_arms = _weighting_arms(plan)
    tasks = list(plan.weighting.tasks) or plan.base.tasks()
    loc: dict[str, dict[str, pd.DataFrame]] = {}
    metrics: dict[str, dict[str, float]] = {a: {} for a in arms}
    for task in tasks:
        for name in arms:
            if not _trains_weights(ARMS[name]):
                continue
            data = prepare(_arm_config(plan.base, name), task, ex)
            if data.phases is not None:
                loc.setdefault(task, {})[name] = data.phases
                metrics[name] |= _phase_metrics(task, data.phases)
    for name in arms:
        if metrics[name] and name not in learned_arms:
            hooks.point_done(
                "weighting", name, ARMS[name].params(plan.base.scoring), metrics[name], []
            )
    return loc, metrics


def run_learned(
    plan: AblationPlan,
    ex: driver.Executor,
    hooks: Hooks,
    metrics: dict[str, dict[str, float]],
    done: Callable[[dict[str, pd.DataFrame]], None] | None = None,
) -> dict[str, pd.DataFrame]:
    """Learned success of the trained variants, paired with ``default`` (same seeds and trials).

    ``done(tables)`` is called after each task (the report is rewritten there).
    """
    from csdw_core.report import paired_table

    _, learned_arms = _weighting_arms(plan)
    learned: dict[str, dict[str, pd.DataFrame]] = {}
    for task in plan.weighting.learned_tasks:
        jobs = []
        for name in learned_arms:
            config = _arm_config(plan.base, name)
            jobs.append(LearnJob(config, task, ARMS[name].setting, prepare(config, task, ex)))
        learned[task] = dict(zip(learned_arms, learn_many(jobs, ex), strict=True))
        if done is not None:
            done({t: arm_trials(v, t) for t, v in learned.items()})
    tables = {task: arm_trials(t, task) for task, t in learned.items()}
    for task, table in tables.items():
        rates = arm_rates(table, task)
        paired = paired_table(table, [task], arm_comparisons(list(learned[task])))
        for r in rates.itertuples():
            metrics.setdefault(r.arm, {})
            metrics[r.arm] |= {
                f"{task}/{r.stage}/rate": r.rate,
                f"{task}/{r.stage}/ci_low": r.ci_low,
                f"{task}/{r.stage}/ci_high": r.ci_high,
            }
        for r in paired[paired.b == DEFAULT_ARM].itertuples() if not paired.empty else ():
            metrics[r.a] |= {
                f"{task}/{r.stage}/diff_vs_default": r.diff,
                f"{task}/{r.stage}/p": r.p,
            }
    for name in learned_arms:
        if metrics.get(name):
            hooks.point_done(
                "weighting", name, ARMS[name].params(plan.base.scoring), metrics[name], []
            )
    return tables


def _phase_metrics(task: str, table: pd.DataFrame) -> dict[str, float]:
    out = {}
    for r in table.itertuples():
        if r.frames == 0:
            continue
        out[f"{task}/{r.phase}/extra_share"] = r.extra_weight_share
        out[f"{task}/{r.phase}/auroc"] = r.auroc
    return out


def drive(plan: AblationPlan, ex: driver.Executor | None = None, hooks: Hooks | None = None):
    """Run the sweeps of ``plan`` cheapest first, rewriting the report after each step.

    Order: open-loop replays, localisation of every variant, learned State vs
    Command along the stiffness axis, learned weighting variants. Returns the
    results and the report's files.
    """
    ex = ex or InlineExecutor()
    hooks = hooks or NoHooks()
    from csdw_core import ablations_report

    res = Results()
    out = Path(plan.report_dir)

    def write() -> list[Path]:
        return ablations_report.write(plan.profile, res, out)

    if replay_points(plan):
        res.replay_trials = run_replay(plan, ex, hooks)
        res.replay = replay_table(res.replay_trials)
        write()
    metrics: dict[str, dict[str, float]] = {}
    if plan.weighting.arms or plan.weighting.learned_arms:
        res.localisation, metrics = run_localisation(plan, ex, hooks)
        write()
    if plan.mechanism.stiffness_scale:

        def mechanism(table: pd.DataFrame) -> None:
            res.mechanism = table
            write()

        res.mechanism = run_mechanism(plan, ex, hooks, mechanism)
    if plan.weighting.learned_arms:

        def learned(tables: dict[str, pd.DataFrame]) -> None:
            res.learned = tables
            write()

        res.learned = run_learned(plan, ex, hooks, metrics, learned)
    files = write()
    hooks.report_done(files)
    return res, files
