"""``csdw calibrate``, ``csdw score``, ``csdw plot-episode`` and ``csdw --version``.

Heavy modules (lerobot, matplotlib, the core) are imported inside the commands
so that ``csdw --help`` stays fast and one broken stage cannot break the others.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from csdw_core import __version__
from csdw_core.cli.app import app, console
from csdw_core.errors import DatasetError, OutputExistsError


def _version(value: bool) -> None:
    if value:
        console.print(f"csdw {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """Command-State Discrepancy Weighting: ingest, calibrate, score, train, evaluate."""


DatasetRoot = Annotated[
    Path, typer.Argument(help="Root of a local LeRobot dataset (codebase v3.0 or v2.1).")
]
ChannelMapOpt = Annotated[
    Path | None,
    typer.Option(
        "--channel-map",
        help="YAML/JSON channel map pairing command and state coordinates "
        "(required when their names or lengths differ).",
    ),
]
ConfigOpt = Annotated[
    Path | None, typer.Option("--config", help="YAML/JSON CsdwConfig overriding the defaults.")
]
OverwriteOpt = Annotated[
    bool, typer.Option("--overwrite", help="Replace the output if it already exists.")
]
EpisodesOpt = Annotated[
    str | None,
    typer.Option(
        "--episodes", help="Episodes to use, e.g. '0-9,12,20-' (inclusive ranges; default all)."
    ),
]


def _refuse_existing(path: Path, overwrite: bool) -> None:
    """Refuse an existing ``--out`` before minutes of work (the atomic write checks again).

    With ``--overwrite`` only a file csdw made (its signature: see
    :func:`csdw_core.io.atomic.made_by_csdw`) is replaced; any other file is refused.
    """
    from csdw_core.io import atomic

    atomic.check_target(path, overwrite, is_dir=False)
    if overwrite and path.exists() and not atomic.made_by_csdw(path):
        raise OutputExistsError(
            f"{path} exists and is not an output csdw made (no csdw signature); --overwrite "
            "replaces only csdw's own outputs, so choose another --out",
            file=path,
            field="--out",
        )


def _episodes(root: Path, spec: str | None) -> list[int] | None:
    if spec is None:
        return None
    from csdw_core.io.lerobot_io import parse_episode_spec, read_info

    return parse_episode_spec(spec, read_info(root).episode_indices)


def _config(path: Path | None):
    from csdw_core.config import CsdwConfig
    from csdw_core.io.configs import load_model

    return load_model(CsdwConfig, path)


@app.command("calibrate")
def calibrate_cmd(
    dataset_root: DatasetRoot,
    out: Annotated[Path, typer.Option("--out", help="Where to write calibration.json.")],
    channel_map: ChannelMapOpt = None,
    episodes: Annotated[
        str | None,
        typer.Option(
            "--episodes",
            help="Training episodes to calibrate on, e.g. '0-9,12,20-' (default all).",
        ),
    ] = None,
    config: ConfigOpt = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Calibrate every paired channel (ranges, polarity, response time, noise floor, rate)."""
    from csdw_core.io.lerobot_io import read_info

    _refuse_existing(out, overwrite)
    read_info(dataset_root)  # a bad dataset root fails before the heavier imports below
    from csdw_core.cli.stage_io import run_stage_to_file
    from csdw_core.pipeline.stages import calibrate

    cfg = _config(config)
    eps = _episodes(dataset_root, episodes)
    params = calibrate.Params(
        dataset=dataset_root,
        scoring=cfg,
        channel_map=channel_map,
        episodes=None if eps is None else tuple(eps),
        progress=True,
    )
    res = run_stage_to_file(calibrate, params, out, overwrite=overwrite)
    console.print(
        f"calibrated {res.channels} channels ({res.channels - res.inactive_channels} active) on "
        f"{res.training_episodes} episodes, k_bar={res.k_bar:g} frames -> {out}"
    )
    for name in res.inactive:
        console.print(
            f"inactive channel {name}: {res.inactive_reasons.get(name, 'range below epsilon')}"
        )
    if res.skipped_episodes:
        console.print(
            f"skipped {len(res.skipped_episodes)} episode(s) too short to calibrate: "
            f"{res.skipped_episodes[:10]}"
        )


@app.command("score")
def score_cmd(
    dataset_root: DatasetRoot,
    calibration: Annotated[
        Path, typer.Option("--calibration", help="calibration.json from `csdw calibrate`.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Where to write weights.parquet.")],
    config: ConfigOpt = None,
    channel_map: ChannelMapOpt = None,
    episodes: EpisodesOpt = None,
    overwrite: OverwriteOpt = False,
    sidecar_mcap: Annotated[
        Path | None,
        typer.Option(
            "--sidecar-mcap",
            help="Also write one <log>.csdw.mcap per source log into this directory: "
            "/csdw/weight, /csdw/terms, /csdw/hybrid on the log's clock, for Foxglove "
            "(datasets from `csdw ingest mcap`).",
        ),
    ] = None,
) -> None:
    """Score every frame: X, E, r, C_r, C_l, C_e, score, weight w_t and the Hybrid mask."""
    from csdw_core.pipeline.stages import score

    _refuse_existing(out, overwrite)
    cfg = _config(config)
    eps = _episodes(dataset_root, episodes)
    if sidecar_mcap is not None:  # refuse a dataset without source-log times before scoring
        _check_sidecars(dataset_root, sidecar_mcap, eps, overwrite)
    params = score.Params(
        dataset=dataset_root,
        calibration=calibration,
        scoring=cfg,
        channel_map=channel_map,
        episodes=None if eps is None else tuple(eps),
        progress=True,
    )
    # streamed: rows go to the file in row groups as episodes are scored (bounded memory)
    score.stream_weights(params, out, overwrite=overwrite)
    from csdw_core.io.weights_io import read_weights_metadata, weights_summary

    stats = weights_summary(out)  # row group by row group: bounded memory at any size
    console.print(
        f"scored {stats['frames']} frames of {stats['episodes']} episodes: "
        f"mean w={stats['mean_weight']:.3f}, {stats['share_above_high']:.1%} with w>1.2, "
        f"hybrid threshold {read_weights_metadata(out)['threshold']:.4f} "
        f"({stats['hybrid_share']:.1%} command targets) -> {out}"
    )
    if sidecar_mcap is not None:
        from csdw_core.io.sidecar import channel_terms_from_calibration, write_sidecars

        terms = channel_terms_from_calibration(dataset_root, calibration, cfg, channel_map)
        written = write_sidecars(
            dataset_root, out, sidecar_mcap, channel_terms=terms, overwrite=overwrite
        )
        console.print(f"{len(written)} sidecar MCAP(s) -> {sidecar_mcap}")


def _check_sidecars(root: Path, out_dir: Path, eps: list[int] | None, overwrite: bool) -> None:
    from csdw_core.io.sidecar import read_ingest_clocks

    clocks = read_ingest_clocks(root)
    wanted = eps if eps is not None else sorted(clocks.episodes)
    for path in clocks.sidecar_paths(out_dir, wanted).values():
        _refuse_existing(path, overwrite)


@app.command("plot-episode")
def plot_episode_cmd(
    dataset_root: DatasetRoot,
    weights: Annotated[Path, typer.Option("--weights", help="weights.parquet from `csdw score`.")],
    episode: Annotated[int, typer.Option("--episode", help="Episode index to draw.")],
    out: Annotated[Path, typer.Option("--out", help="Where to write the PNG.")],
    calibration: Annotated[
        Path | None,
        typer.Option(
            "--calibration", help="calibration.json: draw calibrated [0, 1] channels, not raw."
        ),
    ] = None,
    channel_map: ChannelMapOpt = None,
    channels_filter: Annotated[
        str | None,
        typer.Option(
            "--channels",
            help="Channels to draw, comma-separated names or globs (e.g. 'left_*,right_gripper').",
        ),
    ] = None,
    config: ConfigOpt = None,
    overwrite: OverwriteOpt = False,
) -> None:
    """Draw one episode: command and state per channel, the stacked profiles and w_t.

    With --calibration the channels are drawn calibrated and a per-channel strip
    shows which channel drives each weight bump.
    """
    from csdw_core.io.lerobot_io import paired_episodes, read_info
    from csdw_core.io.weights_io import read_weights
    from csdw_core.plots import plot_episode

    _refuse_existing(out, overwrite)
    table, meta = read_weights(weights)
    rows = table[table["episode_index"] == episode].sort_values("frame_index")
    if rows.empty:
        raise DatasetError(
            f"episode {episode} has no rows in the weights file",
            file=weights,
            episode=episode,
            field="episode_index",
        )
    info = read_info(dataset_root)
    channels, source = paired_episodes(dataset_root, channel_map, [episode])
    ep = next(iter(source()))
    if len(rows) != ep.num_frames:
        raise DatasetError(
            f"the weights file has {len(rows)} rows for episode {episode}, the dataset "
            f"{ep.num_frames} frames: it was scored on another dataset",
            file=weights,
            episode=episode,
            field="frame_index",
        )
    cfg = _config(config)
    command, state = ep.command, ep.state
    contributions = None
    if calibration is not None:
        from csdw_core.calibration_model import calibrated_streams
        from csdw_core.io.calibration_io import load_calibration
        from csdw_core.plots import channel_contributions

        calib = load_calibration(calibration)
        contributions = channel_contributions(command, state, calib, cfg)
        command, state = calibrated_streams(command, state, calib.arrays())
    plot_episode(
        command,
        state,
        channels.names,
        rows,
        out,
        gamma=float(meta["gamma"]),
        fps=info.fps,
        calibrated=calibration is not None,
        title=f"{dataset_root.name} - episode {episode}",
        overwrite=overwrite,
        profile_weights=cfg.profile_weights,
        contributions=contributions,
        channels=None
        if channels_filter is None
        else [c.strip() for c in channels_filter.split(",")],
    )
    console.print(f"episode {episode} ({ep.num_frames} frames) -> {out}")
