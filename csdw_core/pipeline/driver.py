"""The stage registry and the driver: which stage runs after which, keyed and resumable.

:func:`drive` walks every task of a :class:`~csdw_core.pipeline.config.PipelineConfig`
through the stages of :data:`STAGES` and writes the report. It runs each stage
through an :class:`Executor` (inline here, training and rollouts in stage worker
processes in :mod:`csdw_core.pipeline.workers`; Prefect tasks in ``flows/pipeline.py``)
and tells a :class:`Hooks` object what each stage produced (nothing here; MLflow
logging in the flow). So the Prefect flow and :func:`run_direct` (the
orchestration benchmark's baseline) are the same sequence, not two copies.

:func:`execute` is what one stage run is, everywhere: the stage's output
directory from its key (:mod:`csdw_core.pipeline.store`), then the stage
module's ``run`` inside :func:`~csdw_core.pipeline.store.run_stage`.

**Held-out split (sources without an evaluation task).** Real data has no
simulator to roll policies out in, so when ``config.eval_task(task)`` is None the
last :data:`HOLDOUT_FRACTION` of the episodes by index (at least one, when there
are two or more) are held out: calibration (hence the Hybrid threshold) and every
training run use the other episodes only (``calibrate.Params.episodes``,
``TrainConfig.train_episodes``), the same split for every setting and seed, and
stage ``offline_eval`` measures each policy's action error on the held-out ones.
With rollouts (sim, or an ``eval_task``) nothing is held out and nothing changes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any, Protocol

from csdw_core.pipeline import store
from csdw_core.pipeline.config import LeRobotSource, PipelineConfig, SimSource
from csdw_core.pipeline.stages import (
    calibrate,
    diagnostics,
    evaluate,
    ingest,
    labels,
    offline_eval,
    report,
    score,
    simulate,
    summary,
    train,
    weights,
)
from csdw_core.pipeline.stages.base import StageParams, StageResult

STAGES: dict[str, ModuleType] = {
    m.NAME: m
    for m in (
        simulate,
        ingest,
        calibrate,
        score,
        weights,
        diagnostics,
        labels,
        train,
        evaluate,
        summary,
        offline_eval,
    )
}
"""The keyed stages by name (``report`` is not keyed: it always runs)."""


def stage_dir(work: str | Path, group: str, stage: str, params: StageParams) -> Path:
    """``work/<group>/<stage>-<key>``: the key covers the code, and the params by identity."""
    mod = STAGES[stage]
    key = store.stage_key(stage, store.code_version(tuple(mod.CODE)), store.keyed(params))
    return Path(work) / group / key


def execute(stage: str, work: str, group: str, params: StageParams) -> StageResult:
    """Run one stage (or reuse its finished directory) and return its Result."""
    mod = STAGES[stage]
    out = stage_dir(work, group, stage, params)
    return store.run_stage(
        out, lambda tmp: mod.run(params, tmp), mod.Result, resumable=mod.RESUMABLE
    )


def task_label(stage: str, group: str, params: StageParams) -> str:
    """What one stage run does, e.g. ``train cable_insertion csdw seed 0``."""
    return f"{stage} {group} {STAGES[stage].label(params)}"


class Executor(Protocol):
    """Runs stages: ``run`` one, or ``map`` one over a list of Params."""

    def run(self, stage: str, work: str, group: str, params: StageParams) -> Any: ...

    def map(
        self, stage: str, work: str, group: str, params: Sequence[StageParams]
    ) -> list[Any]: ...


class Hooks(Protocol):
    """What the driver reports; the flow logs each to MLflow."""

    def task_started(self, task: str) -> None: ...

    def stage_done(
        self, task: str, stage: str, result: StageResult, params: dict[str, Any] | None
    ) -> None: ...

    def policy_done(
        self,
        task: str,
        setting: str,
        seed: int,
        trained: train.Result,
        summary: summary.Result | None,
        evals: list[evaluate.Result],
    ) -> None: ...

    def offline_done(self, task: str, setting: str, seed: int, result: Any) -> None:
        """A policy's held-out action error (stage ``offline_eval``), just before its policy_done."""
        ...

    def task_done(self, task: str) -> None: ...

    def run_links(self) -> dict[str, str]:
        """Run name -> tracking UI link, for the report's page (asked before the report)."""
        ...

    def report_done(self, report: report.Result) -> None: ...


class InlineExecutor:
    """Every stage in this process, one after the other."""

    def run(self, stage: str, work: str, group: str, params: StageParams) -> StageResult:
        return execute(stage, work, group, params)

    def map(
        self, stage: str, work: str, group: str, params: Sequence[StageParams]
    ) -> list[StageResult]:
        return [execute(stage, work, group, p) for p in params]


class NoHooks:
    """Reports nothing."""

    def task_started(self, task: str) -> None:
        pass

    def stage_done(self, task, stage, result, params) -> None:
        pass

    def policy_done(self, task, setting, seed, trained, summary, evals) -> None:
        pass

    def task_done(self, task: str) -> None:
        pass

    def report_done(self, report) -> None:
        pass

    def offline_done(self, task, setting, seed, result) -> None:
        pass

    def run_links(self) -> dict[str, str]:
        return {}


HOLDOUT_FRACTION = 0.2
"""Share of episodes held out from training when there are no rollouts (the last ones)."""


def held_out_episodes(episodes: Sequence[int], fraction: float = HOLDOUT_FRACTION) -> list[int]:
    """The last ``ceil(fraction * n)`` episodes by index (at least 1; none when n < 2)."""
    import math

    eps = sorted(int(e) for e in episodes)
    if len(eps) < 2:
        return []
    k = min(len(eps) - 1, max(1, math.ceil(fraction * len(eps))))
    return eps[-k:]


def resolve_lerobot_root(source: LeRobotSource) -> Path:
    """The local root of a LeRobot source: ``root``, else ``repo_id`` from the local caches.

    Looks in LeRobot's own cache (``$HF_LEROBOT_HOME/<repo_id>``, where ``LeRobotDataset``
    puts what it downloads), then asks the Hugging Face hub client for the dataset
    snapshot: from its cache, downloading it when the machine is online (with
    ``HF_HUB_OFFLINE=1`` only the cache is read).
    """
    import os

    from csdw_core.errors import DatasetError

    if source.root is not None:
        return Path(source.root)
    from huggingface_hub.constants import HF_HOME

    repo_id = str(source.repo_id)  # the source's validator guarantees root or repo_id
    lerobot_home = Path(os.getenv("HF_LEROBOT_HOME", Path(HF_HOME) / "lerobot")).expanduser()
    local = lerobot_home / repo_id
    if (local / "meta" / "info.json").is_file() and source.revision is None:
        return local
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError

    try:
        path = snapshot_download(repo_id, repo_type="dataset", revision=source.revision)
    except (LocalEntryNotFoundError, HfHubHTTPError, OSError, ValueError) as exc:
        offline = os.environ.get("HF_HUB_OFFLINE", "0") not in ("", "0", "false", "False")
        raise DatasetError(
            f"dataset {source.repo_id!r} is neither in {lerobot_home} nor in the Hugging Face "
            f"cache{' (HF_HUB_OFFLINE is set: no download)' if offline else ''}: {exc}",
            field="source.repo_id",
        ) from exc
    root = Path(path)
    if not (root / "meta" / "info.json").is_file():
        raise DatasetError(
            f"the snapshot of {source.repo_id!r} is not a LeRobot dataset (no meta/info.json)",
            file=root,
            field="source.repo_id",
        )
    return root


def _ingest_params(config: PipelineConfig, ex: Executor, hooks: Hooks, work: str, task: str):
    """The ingest stage's input for ``task`` (simulating its demonstrations first)."""
    source = config.source
    if isinstance(source, SimSource):
        results = ex.map(
            "simulate",
            work,
            task,
            [
                simulate.Params(task=task, seeds=tuple(c), sim=config.sim)
                for c in store.chunks(source.seeds_for(task), config.chunk_episodes)
            ],
        )
        merged = simulate.merged(results)
        hooks.stage_done(
            task,
            "simulate",
            merged,
            {"source": source.model_dump(mode="json"), "sim": config.sim.model_dump(mode="json")},
        )
        return ingest.McapInput(files=tuple(merged.files), topic_map=merged.topic_map, fps=30)
    if source.kind == "mcap":
        from csdw_core.ingest import resolve_inputs

        return ingest.McapInput(
            files=tuple(Path(p) for p in resolve_inputs(source.paths)),
            topic_map=Path(source.topic_map),
            fps=source.fps,
            task_text=source.task_text,
            skip_bad=source.skip_bad,
        )
    return ingest.LeRobotInput(
        root=resolve_lerobot_root(source),
        command_key=source.command_key,
        state_key=source.state_key,
        channel_map=config.channel_map(),
    )


def _run_config(config: PipelineConfig, seed: int, train_eps: tuple[int, ...] | None):
    """The TrainConfig of one run: the plan's, restricted to the training split when one is set."""
    cfg = config.train.run_config(seed)
    return cfg if train_eps is None else cfg.model_copy(update={"train_episodes": train_eps})


def drive(config: PipelineConfig, ex: Executor, hooks: Hooks) -> report.Result:
    """Run every stage of every task of ``config``; returns the report."""
    from csdw_core.io.lerobot_io import read_info

    work = str(Path(config.work_dir).resolve())
    scoring = config.scoring
    cmap = config.channel_map()
    policies: list[report.PolicyTrials] = []
    localisations: dict[str, diagnostics.Localisation] = {}
    task_data: list[report.TaskData] = []
    for task in config.tasks():
        hooks.task_started(task)
        source = _ingest_params(config, ex, hooks, work, task)
        ing = ex.run("ingest", work, task, ingest.Params(source=source))
        hooks.stage_done(task, "ingest", ing, config.source.model_dump(mode="json"))
        dataset = ing.dataset

        episodes = sorted(read_info(dataset).episode_lengths)
        eval_task = config.eval_task(task)
        held_out = held_out_episodes(episodes) if eval_task is None else []
        train_eps = tuple(e for e in episodes if e not in set(held_out)) if held_out else None
        cal = ex.run(
            "calibrate",
            work,
            task,
            calibrate.Params(
                dataset=dataset, scoring=scoring, channel_map=cmap, episodes=train_eps
            ),
        )
        hooks.stage_done(task, "calibrate", cal, scoring.model_dump(mode="json"))

        parts = ex.map(
            "score",
            work,
            task,
            [
                score.Params(
                    dataset=dataset,
                    calibration=cal.calibration,
                    scoring=scoring,
                    channel_map=cmap,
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
        hooks.stage_done(task, "score", wts, None)
        diag = ex.run(
            "diagnostics",
            work,
            task,
            diagnostics.Params(
                dataset=dataset, weights=wts.weights, scoring=scoring, channel_map=cmap
            ),
        )
        hooks.stage_done(task, "diagnostics", diag, None)
        if diag.localisation is not None:
            localisations[task] = diag.localisation

        lab = ex.run(
            "labels",
            work,
            task,
            labels.Params(
                dataset=dataset,
                calibration=cal.calibration,
                weights=wts.weights,
                scoring=scoring,
                channel_map=cmap,
            ),
        )
        hooks.stage_done(task, "labels", lab, None)

        combos = [(s, seed) for s in config.train.settings for seed in config.train.seeds]

        trained = ex.map(
            "train",
            work,
            task,
            [
                train.Params(
                    dataset=dataset,
                    labels=lab.labels,
                    weights=wts.weights,
                    setting=setting,
                    config=_run_config(config, seed, train_eps),
                )
                for setting, seed in combos
            ],
        )
        offline: list[offline_eval.Result | None] = [None] * len(combos)
        if held_out:
            offline = ex.map(
                "offline_eval",
                work,
                task,
                [
                    offline_eval.Params(
                        run_dir=tr.run_dir,
                        dataset=dataset,
                        labels=lab.labels,
                        weights=wts.weights,
                        episodes=tuple(held_out),
                        setting=setting,
                        train_seed=seed,
                    )
                    for (setting, seed), tr in zip(combos, trained, strict=True)
                ],
            )
        for (setting, seed), tr, off in zip(combos, trained, offline, strict=True):
            summ, evals = None, []
            if eval_task is not None:
                groups = store.chunks(
                    config.evaluation.seeds_for(eval_task), config.evaluation.chunk
                )
                first = (
                    setting in config.evaluation.video_settings and seed == config.train.seeds[0]
                )
                n_videos = config.evaluation.videos if first else 0
                evals = ex.map(
                    "evaluate",
                    work,
                    task,
                    [
                        evaluate.Params(
                            run_dir=tr.run_dir,
                            task=eval_task,
                            seeds=tuple(g),
                            videos=n_videos if i == 0 else 0,
                            sim=config.sim,
                            temporal_ensemble=config.evaluation.temporal_ensemble,
                        )
                        for i, g in enumerate(groups)
                    ],
                )
                summ = ex.run(
                    "summary",
                    work,
                    task,
                    summary.Params(task=eval_task, parts=tuple(e.trials for e in evals)),
                )
                policies.append(
                    report.PolicyTrials(
                        task=eval_task, setting=setting, train_seed=seed, trials=summ.trials
                    )
                )
            if off is not None:
                hooks.offline_done(task, setting, seed, off)
            hooks.policy_done(task, setting, seed, tr, summ, evals)
        note = None
        if eval_task is None and not held_out:
            note = (
                f"No offline evaluation: the source has {len(episodes)} episode(s), and holding "
                "one out needs at least two."
            )
        task_data.append(
            report.TaskData(
                task=task,
                calibration=cal.calibration,
                weights=wts.weights,
                profile_weights=tuple(scoring.profile_weights),
                gamma=scoring.gamma,
                runs=tuple(
                    report.TrainedRun(setting=s, train_seed=seed, history=tr.history)
                    for (s, seed), tr in zip(combos, trained, strict=True)
                ),
                offline=tuple(
                    report.OfflineRun(setting=s, train_seed=seed, errors=off.errors)
                    for (s, seed), off in zip(combos, offline, strict=True)
                    if off is not None
                ),
                held_out=tuple(held_out),
                offline_note=note,
            )
        )
        hooks.task_done(task)
    links = hooks.run_links()
    rep = report.run(
        report.Params(
            title=f"Stage success rates ({config.profile} profile)",
            policies=tuple(policies),
            localisation=localisations,
            tasks=tuple(task_data),
            links=dict(links),
        ),
        Path(config.report_dir),
    )
    hooks.report_done(rep)
    return rep


def run_direct(config: PipelineConfig, processes: int = 0) -> report.Result:
    """The whole pipeline without Prefect or MLflow.

    ``processes`` 0: every stage in this process, one after the other. ``N`` > 0: training
    and rollouts in ``N`` stage worker processes, as the flow runs them
    (:class:`csdw_core.pipeline.workers.ProcessExecutor`); the results are the same.
    """
    if processes < 0:
        raise ValueError(f"processes must be >= 0, got {processes}")
    if processes == 0:
        return drive(config, InlineExecutor(), NoHooks())
    from csdw_core.pipeline.workers import ProcessExecutor

    with ProcessExecutor(execute, processes) as ex:
        return drive(config, ex, NoHooks())
