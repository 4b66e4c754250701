"""``csdw ingest mcap`` and ``csdw ingest lerobot``: raw logs or datasets -> LeRobot v3 datasets."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from csdw_core.cli.app import app, console, err_console

ingest_app = typer.Typer(
    help="Ingest MCAP teleop logs or leader/follower LeRobot datasets into LeRobot v3 datasets "
    "that keep commands (action) and measured states (observation.state).",
    no_args_is_help=True,
)
app.add_typer(ingest_app, name="ingest")


class CameraPolicy(StrEnum):
    """What ``csdw ingest lerobot`` does with the source's camera features."""

    drop = "drop"
    refuse = "refuse"


OutOpt = Annotated[Path, typer.Option("--out", help="Root of the LeRobot v3 dataset to create.")]
OverwriteOpt = Annotated[
    bool, typer.Option("--overwrite", help="Replace the output dataset if it already exists.")
]
ReportOpt = Annotated[
    Path | None,
    typer.Option("--report", help="Also write the ingest report (JSON) to this file."),
]


def _finish(report, report_path: Path | None, overwrite: bool) -> None:
    from csdw_core.io.atomic import write_text_atomic

    report.print(err_console)
    if report_path is not None:
        write_text_atomic(report_path, report.model_dump_json(indent=2), overwrite=overwrite)
    console.print(
        f"wrote {report.output}: {len(report.kept)} episode(s) kept, "
        f"{len(report.rejected)} rejected"
    )
    for note in report.notes():
        console.print(f"note: {note}", markup=False)


@ingest_app.command("mcap")
def mcap_cmd(
    inputs: Annotated[
        list[str], typer.Argument(help="MCAP files, directories (their *.mcap) or globs.")
    ],
    topic_map: Annotated[
        Path | None,
        typer.Option(
            "--map",
            help="Topic map (YAML/JSON), e.g. the topics.yaml of csdw simulate "
            "(required unless --suggest-map).",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Root of the LeRobot v3 dataset to create (required)."),
    ] = None,
    fps: Annotated[
        int | None,
        typer.Option("--fps", help="Frame rate of the output grid (frames/s; required)."),
    ] = None,
    task: Annotated[
        str | None,
        typer.Option(
            "--task", help="Task text of every episode (default: the file's episode metadata)."
        ),
    ] = None,
    skip_bad: Annotated[
        bool,
        typer.Option(
            "--skip-bad",
            help="Ingest the good files and report the bad ones (default: any bad file aborts, nothing is written).",
        ),
    ] = False,
    overwrite: OverwriteOpt = False,
    use_videos: Annotated[
        bool, typer.Option("--videos/--images", help="Store cameras as MP4 videos or PNG images.")
    ] = False,
    report_path: ReportOpt = None,
    suggest_map: Annotated[
        bool,
        typer.Option(
            "--suggest-map",
            help="Print a drafted topic map (YAML, guesses as comments) for these logs and exit; "
            "nothing is ingested.",
        ),
    ] = False,
) -> None:
    """MCAP recordings (ROS 2 CDR, JSON, protobuf) -> a LeRobot v3 dataset; one file, one episode."""
    from csdw_core.errors import ConfigError
    from csdw_core.ingest.from_mcap import resolve_inputs

    if suggest_map:
        import sys

        from csdw_core.ingest.inspect import render_topic_map, suggest_topic_map, summarize_mcap

        files = resolve_inputs(inputs)
        mapping, notes = suggest_topic_map([summarize_mcap(f) for f in files[:3]])
        sys.stdout.write(render_topic_map(mapping, notes, files[:3]))
        return
    for name, value in (("--map", topic_map), ("--out", out), ("--fps", fps)):
        if value is None:
            raise ConfigError(f"missing option {name} (draft a map with --suggest-map)", field=name)
    from csdw_core.ingest import ingest_mcap

    report = ingest_mcap(
        inputs,
        topic_map,  # type: ignore[arg-type]
        out,  # type: ignore[arg-type]
        fps,  # type: ignore[arg-type]
        task=task,
        skip_bad=skip_bad,
        overwrite=overwrite,
        progress=True,
        use_videos=use_videos,
    )
    _finish(report, report_path, overwrite)


@ingest_app.command("lerobot")
def lerobot_cmd(
    src_root: Annotated[
        Path, typer.Argument(help="Root of the source LeRobot dataset (codebase v2.1 or v3.0).")
    ],
    out: OutOpt,
    command_key: Annotated[
        str, typer.Option("--command-key", help="Source feature holding the recorded commands.")
    ] = "action",
    state_key: Annotated[
        str, typer.Option("--state-key", help="Source feature holding the measured states.")
    ] = "observation.state",
    channel_map: Annotated[
        Path | None,
        typer.Option(
            "--channel-map",
            help="YAML/JSON channel map pairing command and state coordinates (required when their names or lengths differ).",
        ),
    ] = None,
    overwrite: OverwriteOpt = False,
    report_path: ReportOpt = None,
    cameras: Annotated[
        CameraPolicy,
        typer.Option(
            "--cameras",
            help="Camera (image/video) features are not copied: 'drop' ingests without them "
            "(listed in the report and printed), 'refuse' makes them an error.",
        ),
    ] = CameraPolicy.drop,
) -> None:
    """A leader/follower LeRobot dataset -> a LeRobot v3 dataset keeping commands and states."""
    from csdw_core.ingest import ingest_lerobot

    report = ingest_lerobot(
        src_root,
        out,
        command_key=command_key,
        state_key=state_key,
        channel_map=channel_map,
        overwrite=overwrite,
        progress=True,
        cameras=cameras.value,
    )
    _finish(report, report_path, overwrite)
