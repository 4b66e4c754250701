"""The pipeline's driver: which stage runs after which, keyed and resumable.

:func:`drive` walks every task of a :class:`~csdw_core.pipeline.PipelineConfig`
through simulate -> ingest -> calibrate -> score -> labels -> train -> evaluate
and writes the report. It runs each stage through an :class:`Executor` (inline
here; Prefect tasks in ``flows/pipeline.py``) and tells a :class:`Hooks` object
what each stage produced (nothing here; MLflow logging in the flow). So the
Prefect flow and :func:`run_direct` (the orchestration benchmark's baseline)
are the same sequence, not two copies of it.

Every keyed stage function below computes its output directory from the keys
of its inputs and its config (:func:`csdw_core.pipeline.stage_key`) and runs
through :func:`csdw_core.pipeline.run_stage`: finished stages are never
recomputed, a killed training run resumes from its last checkpoint.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import pandas as pd

from csdw_core import stages
from csdw_core.errors import ConfigError
from csdw_core.pipeline import (
    SUCCESS,
    LeRobotSource,
    McapSource,
    PipelineConfig,
    SimSource,
    chunks,
    fingerprint,
    iter_trial_seeds,
    run_stage,
    stage_dir,
    stage_key,
)

# ------------------------------------------------------------- code keys

_PACKAGE = Path(__file__).resolve().parent
_CORE = ("config.py", "channels.py", "calibration.py", "episodes.py", "io", "pipeline_core.py")
STAGE_CODE: dict[str, tuple[str, ...]] = {
    "simulate": ("sim",),
    "ingest": ("ingest", "io"),
    "calibrate": _CORE,
    "score": (*_CORE, "scoring.py"),
    "weights": (*_CORE, "scoring.py", "plots.py", "report.py"),
    "labels": (*_CORE, "labels.py"),
    "train": ("policy",),
    "evaluate": ("evaluate.py", "policy", "sim"),
    "summary": ("evaluate.py",),
}
"""Sources each stage's output depends on (paths inside ``csdw_core``).

Their content is part of the stage key, like Prefect's TASK_SOURCE cache
policy: after a change to the policy code, a rerun retrains instead of reusing
policies the old code made; an unrelated change keeps every cached stage.
"""


@functools.cache
def code_version(stage: str) -> str:
    """Fingerprint of the source files ``stage`` depends on."""
    files: list[Path] = []
    for rel in STAGE_CODE[stage]:
        path = _PACKAGE / rel
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    return fingerprint(*[f.read_text() for f in files])


def _stage_key(stage: str, *parts: object) -> str:
    return stage_key(stage, code_version(stage), *parts)


# ----------------------------------------------------------- keyed stages


def simulate(work: str, group: str, seeds: list[int], controller: dict) -> dict:
    """Record demonstrations of task ``group`` for ``seeds``."""
    out = stage_dir(work, group, _stage_key("simulate", group, seeds, controller))
    return run_stage(out, lambda tmp: stages.simulate_chunk(group, seeds, controller, tmp))


def ingest(work: str, group: str, source: dict, files: list[str], topic_map: str | None) -> dict:
    """MCAP files (or a LeRobot source) -> a LeRobot v3 dataset."""
    if source["kind"] == "lerobot":
        cmap = source["channel_map"]
        key = _stage_key("ingest", source, Path(source["root"]), cmap and Path(cmap))
        out = stage_dir(work, group, key)
        return run_stage(
            out,
            lambda tmp: stages.ingest_lerobot(
                source["root"],
                source["command_key"],
                source["state_key"],
                source["channel_map"],
                tmp,
            ),
        )
    if topic_map is None:
        raise ConfigError("MCAP ingest needs a topic map", field="source.topic_map")
    key = _stage_key("ingest", source, files, *[Path(f) for f in files], Path(topic_map))
    out = stage_dir(work, group, key)
    return run_stage(
        out,
        lambda tmp: stages.ingest_mcap(
            files,
            topic_map,
            source.get("fps", 30),
            source.get("task_text"),
            tmp,
            skip_bad=source.get("skip_bad", False),
        ),
    )


def calibrate(work: str, group: str, dataset: str, scoring: dict, cmap: str | None) -> dict:
    out = stage_dir(
        work, group, _stage_key("calibrate", _key(dataset), scoring, cmap and _key(cmap))
    )
    return run_stage(out, lambda tmp: stages.calibrate(dataset, scoring, cmap, tmp))


def score(
    work: str,
    group: str,
    dataset: str,
    calibration: str,
    scoring: dict,
    cmap: str | None,
    episodes: list[int],
) -> dict:
    out = stage_dir(work, group, _stage_key("score", _key(calibration), episodes))
    return run_stage(
        out, lambda tmp: stages.score_chunk(dataset, calibration, scoring, cmap, episodes, tmp)
    )


def merge_scores(
    work: str,
    group: str,
    parts: list[str],
    calibration: str,
    scoring: dict,
    dataset: str,
    cmap: str | None,
) -> dict:
    out = stage_dir(work, group, _stage_key("weights", [_key(p) for p in parts]))

    def body(tmp: Path) -> dict:
        result = stages.merge_scores(parts, calibration, scoring, tmp)
        figures = stages.episode_figures(dataset, str(result["weights"]), cmap, tmp)
        loc = stages.localisation(dataset, str(result["weights"]))
        return result | {"figures": figures} | {f"loc_{k}": v for k, v in loc.items()}

    return run_stage(out, body)


def labels(
    work: str,
    group: str,
    dataset: str,
    calibration: str,
    weights: str,
    scoring: dict,
    cmap: str | None,
) -> dict:
    out = stage_dir(work, group, _stage_key("labels", _key(weights)))
    return run_stage(
        out, lambda tmp: stages.labels(dataset, calibration, weights, scoring, cmap, tmp)
    )


def train(
    work: str,
    group: str,
    dataset: str,
    labels_path: str,
    weights: str,
    setting: str,
    seed: int,
    steps: int,
    overrides: dict,
) -> dict:
    """Train one (setting, seed); the loss history is kept beside the checkpoint."""
    key = _stage_key("train", _key(labels_path), setting, seed, steps, overrides)
    out = stage_dir(work, group, key)

    def body(tmp: Path) -> dict:
        result = stages.train(dataset, labels_path, weights, setting, seed, steps, overrides, tmp)
        return result | {"history": tmp / "losses.csv"}

    return run_stage(out, body, resumable=True)


def evaluate(
    work: str, group: str, run_dir: str, eval_task: str, seeds: list[int], videos: int
) -> dict:
    out = stage_dir(work, group, _stage_key("evaluate", _key(run_dir), eval_task, seeds, videos))
    return run_stage(out, lambda tmp: stages.evaluate_chunk(run_dir, eval_task, seeds, videos, tmp))


def merge_evaluation(work: str, group: str, eval_task: str, parts: list[str]) -> dict:
    out = stage_dir(work, group, _stage_key("summary", eval_task, [_key(p) for p in parts]))
    return run_stage(out, lambda tmp: stages.merge_evaluation(eval_task, parts, tmp))


def _key(path: str | Path) -> str:
    """Identity of an input for the keys downstream.

    A path inside a finished stage directory is identified by that directory's
    key (a fingerprint of everything that produced it, by construction); any
    other path by its content.
    """
    p = Path(path)
    for parent in (p, *p.parents):
        if (parent / SUCCESS).is_file():
            return parent.name
    return fingerprint(p)


KEYED: dict[str, Callable[..., dict]] = {
    "simulate": simulate,
    "ingest": ingest,
    "calibrate": calibrate,
    "score": score,
    "merge-scores": merge_scores,
    "labels": labels,
    "train": train,
    "evaluate": evaluate,
    "merge-evaluation": merge_evaluation,
}
"""Stage name -> keyed stage function (the flow makes one Prefect task of each)."""


# ------------------------------------------------------------ the driver


class Executor(Protocol):
    """Runs stages: ``call`` one, ``map`` one over argument lists (others broadcast)."""

    def call(self, stage: str, *args: Any) -> dict: ...

    def map(self, stage: str, *args: Any, mapped: Sequence[int]) -> list[dict]: ...


class Hooks(Protocol):
    """What the driver reports; the flow logs each to MLflow."""

    def task_started(self, task: str) -> None: ...

    def stage_done(self, task: str, stage: str, result: dict, params: dict | None) -> None: ...

    def policy_done(
        self,
        task: str,
        setting: str,
        seed: int,
        trained: dict,
        summary: dict | None,
        evals: list[dict],
    ) -> None: ...

    def task_done(self, task: str) -> None: ...

    def report_done(self, report: dict) -> None: ...


class InlineExecutor:
    """Every stage in this process, one after the other."""

    def call(self, stage: str, *args: Any) -> dict:
        return KEYED[stage](*args)

    def map(self, stage: str, *args: Any, mapped: Sequence[int]) -> list[dict]:
        n = len(args[mapped[0]])
        return [
            KEYED[stage](*[a[i] if j in mapped else a for j, a in enumerate(args)])
            for i in range(n)
        ]


class NoHooks:
    def task_started(self, task: str) -> None:
        pass

    def stage_done(self, task: str, stage: str, result: dict, params: dict | None) -> None:
        pass

    def policy_done(self, task, setting, seed, trained, summary, evals) -> None:
        pass

    def task_done(self, task: str) -> None:
        pass

    def report_done(self, report: dict) -> None:
        pass


def _eval_task(config: PipelineConfig, task: str) -> str | None:
    if isinstance(config.source, SimSource):
        return task
    if isinstance(config.source, McapSource | LeRobotSource):
        return config.source.eval_task
    return None


def _inputs(config: PipelineConfig, ex: Executor, hooks: Hooks, work: str, task: str):
    source = config.source
    if isinstance(source, SimSource):
        seeds = list(range(source.seed, source.seed + source.episodes_for(task)))
        results = ex.map(
            "simulate",
            work,
            task,
            chunks(seeds, config.chunk_episodes),
            source.controller,
            mapped=[2],
        )
        files = [f for r in results for f in r["files"]]
        hooks.stage_done(
            task,
            "simulate",
            {"demos": len(files), "cached": all(r["cached"] for r in results)},
            source.model_dump(mode="json"),
        )
        return files, str(results[0]["topic_map"])
    if isinstance(source, McapSource):
        from csdw_core.ingest import resolve_inputs

        return [str(p) for p in resolve_inputs(source.paths)], source.topic_map
    return [], None


def drive(config: PipelineConfig, ex: Executor, hooks: Hooks) -> dict:
    """Run every stage of every task of ``config``; returns the report (paths, markdown)."""
    work = str(Path(config.work_dir).resolve())
    scoring = config.scoring_config().model_dump(mode="json")
    cmap = getattr(config.source, "channel_map", None)
    source = config.source.model_dump(mode="json")
    trial_tables: list[pd.DataFrame] = []
    localisations: dict[str, dict] = {}
    for task in config.tasks():
        hooks.task_started(task)
        files, topic_map = _inputs(config, ex, hooks, work, task)
        ing = ex.call("ingest", work, task, source, files, topic_map)
        hooks.stage_done(task, "ingest", ing, source)
        dataset = ing["dataset"]

        cal = ex.call("calibrate", work, task, dataset, scoring, cmap)
        hooks.stage_done(task, "calibrate", cal, scoring)

        from csdw_core.io.lerobot_io import read_info

        episodes = sorted(read_info(dataset).episode_lengths)
        parts = ex.map(
            "score",
            work,
            task,
            dataset,
            cal["calibration"],
            scoring,
            cmap,
            chunks(episodes, config.chunk_episodes),
            mapped=[6],
        )
        wts = ex.call(
            "merge-scores",
            work,
            task,
            [p["scores"] for p in parts],
            cal["calibration"],
            scoring,
            dataset,
            cmap,
        )
        hooks.stage_done(task, "score", wts, None)
        localisations[task] = {k[4:]: v for k, v in wts.items() if k.startswith("loc_")}

        lab = ex.call(
            "labels", work, task, dataset, cal["calibration"], wts["weights"], scoring, cmap
        )
        hooks.stage_done(task, "labels", lab, None)

        combos = [(s, seed) for s in config.train.settings for seed in config.train.seeds]
        trained = ex.map(
            "train",
            work,
            task,
            dataset,
            lab["labels"],
            wts["weights"],
            [s for s, _ in combos],
            [seed for _, seed in combos],
            config.train.steps,
            config.train.overrides,
            mapped=[5, 6],
        )
        eval_task = _eval_task(config, task)
        for (setting, seed), tr in zip(combos, trained, strict=True):
            summary, evals = None, []
            if eval_task is not None:
                groups = chunks(
                    list(iter_trial_seeds(config.evaluation, eval_task)), config.evaluation.chunk
                )
                n_videos = (
                    config.evaluation.videos
                    if setting in config.evaluation.video_settings and seed == config.train.seeds[0]
                    else 0
                )
                videos = [n_videos if i == 0 else 0 for i in range(len(groups))]
                evals = ex.map(
                    "evaluate", work, task, tr["run_dir"], eval_task, groups, videos, mapped=[4, 5]
                )
                summary = ex.call(
                    "merge-evaluation", work, task, eval_task, [e["trials"] for e in evals]
                )
                trial_tables.append(
                    pd.read_parquet(summary["trials"]).assign(
                        task=eval_task, setting=setting, train_seed=seed
                    )
                )
            hooks.policy_done(task, setting, seed, tr, summary, evals)
        hooks.task_done(task)
    report = write_report(config, trial_tables, localisations)
    hooks.report_done(report)
    return report


def write_report(
    config: PipelineConfig, trial_tables: list[pd.DataFrame], localisations: dict[str, dict]
) -> dict:
    """table.md / table.csv / trials.parquet / gains.png in ``config.report_dir``."""
    from csdw_core.io.atomic import write_text_atomic
    from csdw_core.report import (
        localisation_markdown,
        plot_gains,
        pool_trials,
        table1_frame,
        table1_markdown,
    )

    out = Path(config.report_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: list[str] = []
    table: list[dict] = []
    if trial_tables:
        trials = pd.concat(trial_tables, ignore_index=True)
        tasks = list(dict.fromkeys(trials["task"]))
        df = table1_frame(pool_trials(trials), tasks)
        md = table1_markdown(df, tasks, title=f"Stage success rates ({config.profile} profile)")
        df.to_csv(out / "table.csv", index=False)
        trials.to_parquet(out / "trials.parquet", index=False)
        files += [
            str(out / "table.csv"),
            str(out / "trials.parquet"),
            str(plot_gains(df, tasks, out / "gains.png")),
        ]
        table = json.loads(df.to_json(orient="records"))
    else:
        md = "No rollouts were run (no evaluation task for this data source).\n"
    loc = localisation_markdown(localisations)
    if loc:
        md += "\n" + loc
    write_text_atomic(out / "table.md", md, overwrite=True)
    files.append(str(out / "table.md"))
    return {"markdown": md, "files": files, "report_dir": str(out), "table": table}


def run_direct(config: PipelineConfig) -> dict:
    """The whole pipeline in this process, without Prefect or MLflow."""
    return drive(config, InlineExecutor(), NoHooks())
