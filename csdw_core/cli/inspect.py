"""``csdw inspect``: what an MCAP log or a LeRobot dataset holds, before writing a map."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from csdw_core.cli.app import app, console


def _dataset_lines(root: Path) -> list[str]:
    from csdw_core.io.lerobot_io import INGEST_META_FILE, read_info, saved_channel_map

    info = read_info(root)
    lines = [
        f"{root}  LeRobot {info.codebase_version}  {info.fps:g} fps  {info.num_episodes} episodes"
        f"  {info.num_frames} frames",
    ]
    for key, ft in info.features.items():
        names = info.names.get(key)
        shown = ""
        if names is not None and names != [str(i) for i in range(len(names))]:
            shown = " ".join(names[:12]) + (f" ... (+{len(names) - 12})" if len(names) > 12 else "")
        shape = "x".join(str(s) for s in ft.get("shape") or ())
        lines.append(f"  {key}  {ft.get('dtype')}[{shape}]  {shown}".rstrip())
    for index, text in sorted(info.tasks.items()):
        lines.append(f"  task {index}: {text}")
    if saved_channel_map(root) is not None:
        lines.append(f"  channel map saved in {INGEST_META_FILE} (used by calibrate/score/train)")
    return lines


@app.command("inspect")
def inspect_cmd(
    paths: Annotated[
        list[Path],
        typer.Argument(help="MCAP files, directories of *.mcap, or LeRobot dataset roots."),
    ],
) -> None:
    """List topics, schemas, rates and numeric field paths of MCAP logs, or a dataset's features."""
    from csdw_core.ingest.from_mcap import resolve_inputs
    from csdw_core.ingest.inspect import summarize_mcap

    for path in paths:
        if path.is_dir() and (path / "meta" / "info.json").is_file():
            lines = _dataset_lines(path)
        else:
            lines = [ln for f in resolve_inputs([path]) for ln in summarize_mcap(f).lines()]
        for line in lines:
            console.print(line, markup=False, highlight=False, soft_wrap=True)
