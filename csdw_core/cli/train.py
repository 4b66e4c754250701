"""``csdw train`` and ``csdw evaluate``: one policy per setting, rollouts with stage success."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from csdw_core.cli.app import app, console
from csdw_core.constants import SETTINGS
from csdw_core.errors import ConfigError


@app.command("train")
def train_cmd(
    dataset: Annotated[
        Path, typer.Argument(help="LeRobot dataset root (command + state streams).")
    ],
    weights: Annotated[
        Path,
        typer.Option("--weights", help="weights.parquet from `csdw score` (frame weights w_t)."),
    ],
    setting: Annotated[
        str,
        typer.Option(
            "--setting",
            help=f"Supervision setting: one of {', '.join(SETTINGS)} (or one registered in "
            "csdw_core.settings).",
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Run directory (resumed if it holds this run).")
    ],
    labels: Annotated[
        Path | None,
        typer.Option("--labels", help="labels.parquet; built from --calibration when omitted."),
    ] = None,
    calibration: Annotated[
        Path | None,
        typer.Option(
            "--calibration", help="calibration.json, to build the labels when --labels is omitted."
        ),
    ] = None,
    channel_map: Annotated[
        Path | None,
        typer.Option("--channel-map", help="Channel map (YAML/JSON) used to build labels."),
    ] = None,
    csdw_config: Annotated[
        Path | None,
        typer.Option(
            "--csdw-config", help="CsdwConfig (YAML/JSON) used to build labels (default config)."
        ),
    ] = None,
    steps: Annotated[
        int | None, typer.Option("--steps", help="Optimiser steps (overrides the config).")
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Training seed (overrides the config).")
    ] = None,
    device: Annotated[
        str | None, typer.Option("--device", help="auto, cpu or cuda (overrides the config).")
    ] = None,
    threads: Annotated[
        int | None,
        typer.Option(
            "--threads",
            min=1,
            help="torch CPU threads (default: one per process on machines with <= 2 cores per "
            "worker, else the worker's share; $CSDW_TORCH_THREADS also sets it).",
        ),
    ] = None,
    episodes: Annotated[
        str | None, typer.Option("--episodes", help="Training split, e.g. '0-39' (default all).")
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="TrainConfig (YAML/JSON; nested `policy:`).")
    ] = None,
    overwrite: Annotated[
        bool,
        typer.Option("--overwrite", help="Discard an existing run in --out instead of resuming."),
    ] = False,
) -> None:
    """Train a flow-matching policy under one supervision setting (paper eq. 7 for csdw)."""
    from csdw_core.io.configs import load_model
    from csdw_core.policy.configuration import TrainConfig
    from csdw_core.policy.trainer import plan_run, train
    from csdw_core.settings import get_setting

    get_setting(setting, field="--setting")
    # The refusal decision comes first and writes nothing: a --out that is not a csdw
    # training run is refused here, before labels are built or data is read.
    plan_run(out, overwrite)
    eps = None
    if episodes is not None:
        from csdw_core.io.lerobot_io import parse_episode_spec, read_info

        eps = tuple(parse_episode_spec(episodes, read_info(dataset).episode_indices))
    cfg = load_model(
        TrainConfig,
        config,
        steps=steps,
        seed=seed,
        device=device,
        num_threads=threads,
        train_episodes=eps,
    )
    inputs, initial_files = {}, {}
    if labels is None:
        labels_src, inputs = _build_labels(dataset, weights, calibration, channel_map, csdw_config)
        initial_files = {"labels.parquet": lambda p: _write_labels(p, labels_src)}
    else:
        labels_src = labels
    result = train(
        dataset,
        labels_src,
        weights,
        setting,
        out,
        cfg,
        overwrite=overwrite,
        inputs=inputs,
        initial_files=initial_files,
    )
    how = f"resumed from step {result.resumed_from}" if result.resumed_from else "from scratch"
    console.print(
        f"trained {setting} for {result.steps} steps ({how}); final loss {result.final_loss:.4f}, "
        f"{result.samples_per_s:.0f} samples/s -> {result.policy_dir}"
    )


def _build_labels(dataset, weights, calibration, channel_map, csdw_config):
    """The labels from the dataset + calibration + weights (the pipeline's labels stage).

    Built in a temporary directory outside ``--out`` and returned in memory with
    the fingerprints of the files they were built from: the trainer stores the
    table in the run directory when the run directory appears, and the
    fingerprints enter the run's resume key, so a corrected rerun never trains
    on stale labels.
    """
    if calibration is None:
        raise ConfigError("pass --labels, or --calibration to build the labels", field="labels")
    import tempfile

    from csdw_core.config import CsdwConfig
    from csdw_core.io.configs import load_model
    from csdw_core.io.weights_io import read_labels
    from csdw_core.pipeline.stages import labels as labels_stage
    from csdw_core.policy.trainer import fingerprint_path

    scoring = load_model(CsdwConfig, csdw_config)
    params = labels_stage.Params(
        dataset=dataset,
        calibration=calibration,
        weights=weights,
        scoring=scoring,
        channel_map=channel_map,
        progress=True,
    )
    with tempfile.TemporaryDirectory(prefix="csdw-labels-") as tmp:
        table = read_labels(labels_stage.run(params, Path(tmp)).labels)
    inputs = {
        "calibration": fingerprint_path(calibration),
        "csdw_config": scoring.config_hash(),
        "channel_map": None if channel_map is None else fingerprint_path(channel_map),
    }
    return table, inputs


def _write_labels(path: Path, table) -> None:
    from csdw_core.io.weights_io import write_label_table

    write_label_table(path, table)


@app.command("evaluate")
def evaluate_cmd(
    run_dir: Annotated[Path, typer.Argument(help="Run directory written by `csdw train`.")],
    task: Annotated[str, typer.Option("--task", help="Benchmark task (cable_insertion, ...).")],
    trials: Annotated[
        int, typer.Option("--trials", help="Number of rollouts (trial i uses seed S+i).")
    ],
    seed: Annotated[
        int | None,
        typer.Option(
            "--seed",
            min=0,
            help="First trial seed, the same for every setting (default 10000: apart from the "
            "demonstrations' seeds, which are refused unless --allow-demo-seeds).",
        ),
    ] = None,
    allow_demo_seeds: Annotated[
        bool,
        typer.Option(
            "--allow-demo-seeds",
            help="Allow trial seeds that repeat a training demonstration's initial conditions.",
        ),
    ] = False,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            help="Parallel processes (default: 1 + one per 8 trials, at most the available cores; one torch thread each on <= 2 cores per worker, $CSDW_TORCH_THREADS overrides).",
        ),
    ] = None,
    videos: Annotated[int, typer.Option("--videos", help="Record MP4s of the first K trials.")] = 0,
    max_steps: Annotated[
        int | None,
        typer.Option("--max-steps", help="Cap env steps per trial (default: time limit)."),
    ] = None,
    temporal_ensemble: Annotated[
        float | None,
        typer.Option(
            "--temporal-ensemble",
            min=0.0,
            max=10.0,
            help="Execute by ACT's temporal ensembling with this coefficient (a chunk per step, "
            "overlapping targets averaged with weights exp(-coeff*i), oldest first; 0.01 is "
            "ACT's). Default: the policy's receding horizon (n_action_steps per chunk).",
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing evaluation.")
    ] = False,
) -> None:
    """Roll the policy out in the benchmark env; stage success rates with 95% Wilson intervals."""
    from rich.table import Table

    from csdw_core.evaluate import DEFAULT_TRIAL_SEED, demo_seeds, evaluate

    seed = DEFAULT_TRIAL_SEED if seed is None else seed
    reused = sorted(demo_seeds(run_dir) & set(range(seed, seed + trials)))
    if reused and not allow_demo_seeds:
        raise ConfigError(
            f"trial seeds {seed}..{seed + trials - 1} repeat {len(reused)} seed(s) of the "
            f"demonstrations this policy learned from (e.g. {reused[:5]}): its rollouts would "
            "start from training initial conditions; choose another --seed or pass "
            "--allow-demo-seeds",
            file=run_dir,
            field="--seed",
        )
    s = evaluate(
        run_dir,
        task,
        trials,
        seed=seed,
        workers=workers,
        videos=videos,
        max_steps=max_steps,
        temporal_ensemble=temporal_ensemble,
        overwrite=overwrite,
    )
    table = Table(
        title=f"{s.task} ({s.setting or 'policy'}), {s.trials} trials, seeds {seed}..{seed + trials - 1}"
    )
    for col in ("stage", "rate", "95% CI", "successes"):
        table.add_column(col)
    for stage, r in s.stages.items():
        table.add_row(
            stage,
            f"{r['rate']:.2f}",
            f"[{r['ci_low']:.2f}, {r['ci_high']:.2f}]",
            f"{r['successes']}/{r['trials']}",
        )
    console.print(table)
    console.print(
        f"-> {s.summary_path}, {s.trials_path} ({s.trials_per_min:.1f} trials/min, {s.workers} workers)"
    )
    if s.video_error:
        console.print(f"videos skipped: {s.video_error}")
