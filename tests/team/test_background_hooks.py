"""``BackgroundHooks``: MLflow hook calls on one thread, in order, errors raised to the driver."""

from __future__ import annotations

import threading
import time

import pytest


class _Recorder:
    """A stand-in for MlflowHooks that records the calls and the thread they ran on."""

    def __init__(self, fail_on: str | None = None) -> None:
        self.calls: list[tuple[str, tuple]] = []
        self.threads: set[str] = set()
        self.fail_on = fail_on
        self.finished: list[str] = []

    def _record(self, name: str, *args) -> None:
        time.sleep(0.01)  # slow enough that the driver would run ahead
        self.threads.add(threading.current_thread().name)
        if name == self.fail_on:
            raise RuntimeError(f"{name} failed")
        self.calls.append((name, args))

    def task_started(self, task):
        self._record("task_started", task)

    def stage_done(self, task, stage, result, params):
        self._record("stage_done", task, stage)

    def policy_done(self, task, setting, seed, trained, summary, evals):
        self._record("policy_done", task, setting, seed)

    def offline_done(self, task, setting, seed, result):
        self._record("offline_done", task, setting, seed)

    def task_done(self, task):
        self._record("task_done", task)

    def run_links(self):
        return {"n": str(len(self.calls))}

    def report_done(self, report):
        self.calls.append(("report_done", (report,)))

    def finish(self, status):
        self.finished.append(status)


def test_calls_run_in_order_on_one_background_thread_and_drain_before_links():
    from flows.pipeline import BackgroundHooks

    rec = _Recorder()
    hooks = BackgroundHooks(rec)
    hooks.task_started("t")
    for stage in ("ingest", "calibrate", "score"):
        hooks.stage_done("t", stage, None, None)
    hooks.policy_done("t", "csdw", 0, None, None, [])
    hooks.task_done("t")
    assert hooks.run_links() == {"n": "6"}  # every call before it has run
    hooks.report_done("r")
    hooks.finish("FINISHED")
    assert [c[0] for c in rec.calls] == [
        "task_started",
        "stage_done",
        "stage_done",
        "stage_done",
        "policy_done",
        "task_done",
        "report_done",
    ]
    assert [c[1][1] for c in rec.calls[1:4]] == ["ingest", "calibrate", "score"]
    assert len(rec.threads) == 1 and next(iter(rec.threads)).startswith("csdw-mlflow")
    assert rec.finished == ["FINISHED"]


def test_a_failed_logging_call_fails_the_run():
    from flows.pipeline import BackgroundHooks

    rec = _Recorder(fail_on="stage_done")
    hooks = BackgroundHooks(rec)
    hooks.stage_done("t", "ingest", None, None)
    with pytest.raises(RuntimeError, match="stage_done failed"):
        hooks.finish("FINISHED")
    assert rec.finished == ["FAILED"]  # the MLflow runs end as failed, not finished


def test_a_failed_run_ends_failed_even_when_logging_failed_too():
    from flows.pipeline import BackgroundHooks

    rec = _Recorder(fail_on="task_started")
    hooks = BackgroundHooks(rec)
    hooks.task_started("t")
    hooks.finish("FAILED")  # the driver's own exception is the one that propagates
    assert rec.finished == ["FAILED"]
