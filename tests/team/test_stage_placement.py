"""``flows.pipeline.in_stage_pool``: where a stage run of the thread runner executes."""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor

from csdw_core.pipeline.stages import score, train


class _Pool:
    """A stand-in for the stage process pool: records what is submitted, runs it at once."""

    def __init__(self) -> None:
        self.submitted: list[str] = []

    def submit(self, fn, stage, *args) -> Future:
        self.submitted.append(stage)
        f: Future = Future()
        f.set_result(fn(stage, *args))
        return f


def _execute(log: list, active: list, lock: threading.Lock):
    def execute(stage, work, group, params):
        with lock:
            active[0] += 1
            log.append(active[0])
        time.sleep(0.05)
        with lock:
            active[0] -= 1
        return stage

    return execute


def _run_two_at_once(execute, stage, params) -> None:
    from flows.pipeline import in_stage_pool

    with ThreadPoolExecutor(2) as ex:  # the thread runner's two task-run threads
        futures = [ex.submit(in_stage_pool, execute, stage, "w", "g", params) for _ in range(2)]
        assert [f.result() for f in futures] == [stage, stage]


def test_runs_that_stay_in_the_flow_process_go_one_at_a_time_while_a_pool_is_open(monkeypatch):
    import flows.pipeline as fp

    pool = _Pool()
    monkeypatch.setattr(fp, "_STAGE_POOL", [pool])
    log, active = [], [0]
    execute = _execute(log, active, threading.Lock())
    params = score.Params(dataset="d", calibration="c", episodes=(0, 1))
    _run_two_at_once(execute, "score", params)
    assert pool.submitted == []  # a light stage stays in the flow process
    assert max(log) == 1, "two in-process stage runs overlapped on the GIL"
    # a heavy stage goes to the pool, and two of its runs are not held by the lock
    both = threading.Barrier(2, timeout=10)  # broken unless the two runs are inside at once

    def pooled(stage, work, group, params):
        both.wait()
        return stage

    _run_two_at_once(pooled, "train", train.Params.model_construct(setting="csdw"))
    assert pool.submitted == ["train", "train"]


def test_without_a_pool_every_run_executes_in_its_thread_concurrently(monkeypatch):
    import flows.pipeline as fp

    monkeypatch.setattr(fp, "_STAGE_POOL", [])
    both = threading.Barrier(2, timeout=10)  # broken unless the two runs are inside at once

    def execute(stage, work, group, params):
        both.wait()
        return stage

    params = score.Params(dataset="d", calibration="c", episodes=(0, 1))
    _run_two_at_once(execute, "score", params)  # threads only (CSDW_STAGE_PROCESSES=0)
