"""A driver killed outright does not leave its stage or rollout workers computing.

SIGKILL (the OOM killer, a CI timeout) gives a driver no chance to stop its pool; before,
its workers went on with the stage they ran (minutes of training) for no one, holding the
stage directory's lock. Each pool here runs a two-minute task when its driver is killed.
"""

from __future__ import annotations

import subprocess
import sys
import time

import psutil
import pytest

STAGE_POOL = """
import time
from csdw_core.pipeline import workers
pool = workers.start_pool(1)
pid = pool.submit(workers.warm).result()
pool.submit(time.sleep, 120)
print(pid, flush=True)
time.sleep(120)
"""

ROLLOUT_POOL = """
import multiprocessing as mp, os, time
from csdw_core import evaluate
pool = mp.get_context("spawn").Pool(1, initializer=evaluate._pool_worker_init)
pid = pool.apply(os.getpid)
pool.apply_async(time.sleep, (120,))
print(pid, flush=True)
time.sleep(120)
"""


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE  # exited, not reaped
    except psutil.NoSuchProcess:
        return True


@pytest.mark.parametrize("script", [STAGE_POOL, ROLLOUT_POOL], ids=["stage-pool", "rollout-pool"])
def test_workers_leave_when_their_driver_is_killed(script):
    driver = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    worker = None
    try:
        worker = int(driver.stdout.readline())
        time.sleep(2.5)  # longer than the poll: a live driver keeps its worker
        assert not _gone(worker)
        assert psutil.Process(worker).ppid() == driver.pid
        driver.kill()
        driver.wait(timeout=30)
        deadline = time.monotonic() + 20
        while not _gone(worker) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _gone(worker), "the worker still runs after its driver was killed"
    finally:
        driver.kill()
        driver.wait(timeout=30)
        if worker is not None and not _gone(worker):
            psutil.Process(worker).kill()
