"""What a stage worker process of the flow's pool runs (imports no Prefect and no MLflow).

:func:`flows.pipeline.stage_pool` starts these processes with ``spawn``; each
unpickles only this module and :mod:`csdw_core.pipeline.driver`, so a worker is
ready after torch, the trainer and the simulator are imported, not after Prefect's.
"""

from __future__ import annotations

import os


def init() -> None:
    """Set torch's threads by the one thread policy (csdw_core/threads.py); import the stages."""
    import torch

    from csdw_core.threads import resolve_threads

    torch.set_num_threads(resolve_threads())
    # What the heavy stages import lazily, now (while the flow simulates and ingests) rather
    # than inside the first training's or rollout's timed body; MUJOCO_GL as evaluate sets it.
    os.environ.setdefault("MUJOCO_GL", "egl")
    import csdw_core.evaluate
    import csdw_core.pipeline.driver
    import csdw_core.policy.trainer
    import csdw_core.sim  # noqa: F401


def warm() -> int:
    """A no-op task that makes the pool start a worker (and run :func:`init`) now."""
    return os.getpid()
