"""What a stage worker process of the flow's pool runs (imports no Prefect and no MLflow).

:func:`flows.pipeline.stage_pool` starts these processes with ``spawn``; each
unpickles only this module and :mod:`csdw_core.pipeline.driver`, so a worker is
ready after torch and the stages are imported (about 2-3 s), not after Prefect's.
"""

from __future__ import annotations

import os


def init() -> None:
    """Set torch's threads by the one thread policy (csdw_core/threads.py); import the stages."""
    import torch

    from csdw_core.threads import resolve_threads

    torch.set_num_threads(resolve_threads())
    import csdw_core.pipeline.driver  # noqa: F401  (the stages' imports, before the first task)


def warm() -> int:
    """A no-op task that makes the pool start a worker (and run :func:`init`) now."""
    return os.getpid()
