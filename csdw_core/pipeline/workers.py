"""Stage worker processes: what the heavy stages run in, with or without Prefect.

:data:`HEAVY_STAGES` (simulation, training, rollouts, the sweeps' replays) are
compute-bound. In threads of one process they take turns on one GIL (issue 15: two
trainings in two threads ran at 3.8-4.9 k samples/s against 9.2-16.4 k alone; two
threads simulating four cable demonstrations each took 7.4 s against 3.9 s for one,
two processes 4.1-5.1 s), so both the Prefect flow
(``flows.pipeline.stage_pool``) and the direct driver (:class:`ProcessExecutor`)
send them to a ``spawn`` pool whose workers run :func:`init` once. A worker unpickles
only this module and :mod:`csdw_core.pipeline.driver` (and :mod:`csdw_core.ablations`
for a replay): it is ready after torch, the
trainer and the simulator are imported, never after Prefect's or MLflow's.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor

HEAVY_STAGES = ("simulate", "train", "evaluate", "replay")
"""The stages that go to a worker process (every other stage runs in the caller).
``replay`` is the ablation sweeps' (:mod:`csdw_core.ablations`), run by their ``execute``."""

SEEDED_STAGES = ("simulate", "replay")
MIN_POOLED_SEEDS = 5
"""A run of :data:`SEEDED_STAGES` goes to a worker from this many seeds (demonstrations, or
replayed demonstrations): about a second of simulation each, against the several seconds a
first run waits for a worker to start (torch, the trainer, the simulator). The quick and full
profiles' chunks of 10-50 go; the tiny profile's chunks of two stay in the caller."""


def in_pool(stage: str, params) -> bool:
    """Whether one run of ``stage`` with ``params`` goes to a stage worker (the one rule
    the flow's tasks and :class:`ProcessExecutor` share)."""
    if stage not in HEAVY_STAGES:
        return False
    if stage in SEEDED_STAGES:
        return len(getattr(params, "seeds", ())) >= MIN_POOLED_SEEDS
    return True


PRELOAD = (
    "csdw_core.evaluate",
    "csdw_core.pipeline.driver",
    "csdw_core.policy.trainer",
    "csdw_core.sim",
)
"""What the heavy stages import lazily: a worker imports it at start (while the caller
simulates and ingests) rather than inside the first training's or rollout's timed body."""


def init() -> None:
    """Watch the parent (:func:`csdw_core.processes.watch_parent`); set torch's threads by
    the one thread policy (csdw_core/threads.py); import :data:`PRELOAD`."""
    import importlib

    from csdw_core.processes import watch_parent

    watch_parent()
    import torch

    from csdw_core.threads import resolve_threads

    torch.set_num_threads(resolve_threads())
    os.environ.setdefault("MUJOCO_GL", "egl")  # as evaluate sets it
    for name in PRELOAD:
        importlib.import_module(name)


def warm() -> int:
    """A no-op task that makes the pool start a worker (and run :func:`init`) now."""
    return os.getpid()


def start_pool(max_workers: int) -> ProcessPoolExecutor:
    """A ``spawn`` pool of ``max_workers`` stage workers, started (and importing) now."""
    import multiprocessing

    if max_workers < 1:
        raise ValueError(f"a stage pool needs at least one worker, got {max_workers}")
    pool = ProcessPoolExecutor(
        max_workers=max_workers, mp_context=multiprocessing.get_context("spawn"), initializer=init
    )
    for _ in range(max_workers):  # every worker starts and imports in parallel
        pool.submit(warm)
    return pool


class ProcessExecutor:
    """The direct driver's executor with the flow's parallelism and without the flow.

    :data:`HEAVY_STAGES` go to a pool of stage workers (a mapped training or evaluation
    runs ``max_workers`` at a time; :func:`in_pool` decides), every other stage runs in
    this process, in order.
    ``execute(stage, work, group, params)`` runs one stage (the driver passes its
    :func:`~csdw_core.pipeline.driver.execute`, a module-level function the workers
    unpickle by name), so the results are the inline executor's, keyed and cached the
    same way. Use it as a context manager (the pool stops on exit); the orchestration
    benchmark's ``direct-pool`` baseline.
    """

    def __init__(
        self, execute: Callable, max_workers: int = 2, pool: Executor | None = None
    ) -> None:
        self.execute = execute
        self.pool = pool if pool is not None else start_pool(max_workers)

    def __enter__(self) -> ProcessExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.pool.shutdown(cancel_futures=True)

    def run(self, stage: str, work: str, group: str, params):
        return self.map(stage, work, group, [params])[0]

    def map(self, stage: str, work: str, group: str, params: Sequence) -> list:
        # the pooled runs are submitted first, so the workers run while this process runs the rest
        pooled = {
            i: self.pool.submit(self.execute, stage, work, group, p)
            for i, p in enumerate(params)
            if in_pool(stage, p)
        }
        return [
            pooled[i].result() if i in pooled else self.execute(stage, work, group, p)
            for i, p in enumerate(params)
        ]
