"""``csdw simulate``: record scripted demonstrations of a benchmark task as MCAP logs."""

from __future__ import annotations

from pathlib import Path

import typer

from csdw_core.cli.app import app, console
from csdw_core.errors import ConfigError


@app.command("simulate")
def simulate(
    task: str = typer.Argument(
        ..., help="Task: cable_insertion, connector_mating or package_transfer (or its gym id)."
    ),
    episodes: int = typer.Option(
        10, "--episodes", "-n", help="Number of demonstrations to record."
    ),
    out: Path = typer.Option(
        ..., "--out", "-o", help="Output directory for the MCAP files and topics.yaml."
    ),
    seed: int = typer.Option(
        0, "--seed", help="Seed of the first episode; episode i uses seed + i."
    ),
    controller: Path | None = typer.Option(
        None, "--controller", help="YAML/JSON SimConfig (stiffness, latency, latch force, ...)."
    ),
    pixels: bool = typer.Option(
        False, "--pixels", help="Also record the top camera (needs MUJOCO_GL=egl)."
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing episode files."),
    resume: bool = typer.Option(
        False, "--resume", help="Keep existing episode files and record the rest."
    ),
    keep_failed: bool = typer.Option(
        False,
        "--keep-failed",
        help="Also write demonstrations where the operator missed the final stage.",
    ),
) -> None:
    """Record EPISODES demonstrations of TASK by the scripted teleoperator, one MCAP each."""
    from csdw_core.io.configs import load_model
    from csdw_core.sim import recorder, resolve_task
    from csdw_core.sim.config import SimConfig

    if episodes < 1:
        raise ConfigError("--episodes must be >= 1", field="episodes")
    if seed < 0:
        raise ConfigError("--seed must be >= 0", field="seed")
    task = resolve_task(task)
    config = load_model(SimConfig, controller)
    files = recorder.record_episodes(
        task,
        list(range(seed, seed + episodes)),
        out,
        config,
        pixels=pixels,
        overwrite=overwrite,
        resume=resume,
        keep_failed=keep_failed,
    )
    console.print(
        f"wrote {len(files)} of {episodes} episode(s) of {task} to {out} (topic map: {out / 'topics.yaml'})"
    )
