"""Helpers for the worker processes of csdw's pools (stage workers, rollout workers).

Its own module, outside :mod:`csdw_core.pipeline`, so the rollout pool
(:mod:`csdw_core.evaluate`) and the stage pool (:mod:`csdw_core.pipeline.workers`) share it
without an import cycle.
"""

from __future__ import annotations

import os

PARENT_POLL_S = 1.0
"""How often a pool worker checks that the process that started it is still alive."""


def _exit_with_parent(parent: int, every_s: float) -> None:
    """Exit this worker once ``parent`` is gone (this process re-parented).

    A driver killed outright (SIGKILL, the OOM killer, a CI timeout) cannot stop its pool,
    and its workers would finish the stage they run (minutes of training) for no one while
    holding that stage directory's lock. Leaving at once is what a kill of the worker
    itself does, which every stage survives: outputs are published atomically and a
    rerun resumes training from its last checkpoint.
    """
    import time

    while os.getppid() == parent:
        time.sleep(every_s)
    os._exit(70)


def watch_parent(every_s: float = PARENT_POLL_S) -> None:
    """In a pool worker (only there): exit when the process that started it is gone.

    The parent is the one multiprocessing recorded at the spawn, so a driver that died
    before this worker got here is caught too (``os.getppid()`` would already name init).
    """
    import multiprocessing
    import threading

    parent = multiprocessing.parent_process()
    threading.Thread(
        target=_exit_with_parent,
        args=(parent.pid if parent is not None else os.getppid(), every_s),
        name="csdw-parent-watch",
        daemon=True,
    ).start()
