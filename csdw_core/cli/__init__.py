"""The ``csdw`` console script.

Each stage's commands live in their own module of this package and register
themselves on :data:`app` when imported below. Errors the user can fix
(:class:`csdw_core.errors.CsdwError`) print one clear message and exit with 2.
"""

from __future__ import annotations

import sys

from csdw_core.cli import (
    core,  # calibrate, score, plot-episode
    ingest,  # ingest mcap, ingest lerobot
    inspect,  # inspect
    sim,  # simulate
    train,  # train, evaluate
    view,  # view (Rerun recording of an episode)
)
from csdw_core.cli.app import app, run_app

COMMAND_MODULES = (core, ingest, inspect, sim, train, view)
"""Modules whose import registered their commands on ``app``."""


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``csdw`` console script."""
    sys.exit(run_app(argv))


__all__ = ["COMMAND_MODULES", "app", "main"]
