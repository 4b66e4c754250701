"""``csdw view``: one episode as a Rerun recording (commands, states, weights, cameras)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from csdw_core.cli.app import app, console
from csdw_core.cli.core import ChannelMapOpt, DatasetRoot, OverwriteOpt


@app.command("view")
def view_cmd(
    dataset_root: DatasetRoot,
    weights: Annotated[Path, typer.Option("--weights", help="weights.parquet from `csdw score`.")],
    episode: Annotated[int, typer.Option("--episode", help="Episode index to record.")],
    out: Annotated[Path, typer.Option("--out", help="Where to write the .rrd recording.")],
    channel_map: ChannelMapOpt = None,
    no_cameras: Annotated[
        bool, typer.Option("--no-cameras", help="Leave the camera frames out.")
    ] = False,
    overwrite: OverwriteOpt = False,
) -> None:
    """Write a Rerun recording of one episode: commands, states, w_t, its terms and cameras.

    Open it with `rerun ep.rrd`. Timelines: frame_index, time (and source_time for
    datasets ingested from MCAP).
    """
    from csdw_core.io.rerun_io import write_episode_recording

    summary = write_episode_recording(
        dataset_root,
        weights,
        episode,
        out,
        channel_map=channel_map,
        cameras=not no_cameras,
        overwrite=overwrite,
    )
    cams = f", cameras {', '.join(summary.cameras)}" if summary.cameras else ""
    console.print(
        f"episode {episode}: {summary.num_frames} frames, {len(summary.channels)} channels"
        f"{cams} -> {out} (open with `rerun {out}`)"
    )
