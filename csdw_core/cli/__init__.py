"""The ``csdw`` console script.

Each stage's commands live in their own module of this package and register
themselves on :data:`app` when imported below. Errors the user can fix
(:class:`csdw_core.errors.CsdwError`) print one clear message and exit with 2.
"""

from __future__ import annotations

import sys

from csdw_core.cli.app import app, run_app

# Command modules: importing one registers its commands on ``app``.
from csdw_core.cli import core as _core  # noqa: F401, E402  (calibrate, score, plot-episode)
from csdw_core.cli import ingest as _ingest  # noqa: F401, E402  (ingest mcap, ingest lerobot)
from csdw_core.cli import sim as _sim  # noqa: F401, E402  (simulate)
from csdw_core.cli import train as _train  # noqa: F401, E402  (train, evaluate)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``csdw`` console script."""
    sys.exit(run_app(argv))


__all__ = ["app", "main"]
