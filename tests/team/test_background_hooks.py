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
    hooks = BackgroundHooks(lambda: rec)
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
    hooks = BackgroundHooks(lambda: rec)
    hooks.stage_done("t", "ingest", None, None)
    with pytest.raises(RuntimeError, match="stage_done failed"):
        hooks.finish("FINISHED")
    assert rec.finished == ["FAILED"]  # the MLflow runs end as failed, not finished


def test_a_failed_run_ends_failed_even_when_logging_failed_too():
    from flows.pipeline import BackgroundHooks

    rec = _Recorder(fail_on="task_started")
    hooks = BackgroundHooks(lambda: rec)
    hooks.task_started("t")
    hooks.finish("FAILED")  # the driver's own exception is the one that propagates
    assert rec.finished == ["FAILED"]


def test_the_hooks_are_built_on_the_background_thread_and_a_failed_build_fails_the_run():
    from flows.pipeline import BackgroundHooks

    built: list[str] = []
    release = threading.Event()

    def make():
        release.wait(5)  # a slow store: the driver must not wait for it
        built.append(threading.current_thread().name)
        return _Recorder()

    hooks = BackgroundHooks(make)
    hooks.task_started("t")  # returns at once, before the hooks exist
    assert built == []
    release.set()
    assert hooks.run_links() == {"n": "1"}
    assert built[0].startswith("csdw-mlflow")
    hooks.finish("FINISHED")

    def broken():
        raise ConnectionError("no MLflow store at http://127.0.0.1:1")

    failed = BackgroundHooks(broken)
    for _ in range(100):  # the build has failed once its future is done
        if failed._made.done():
            break
        time.sleep(0.01)
    with pytest.raises(ConnectionError, match="no MLflow store"):
        failed.stage_done("t", "ingest", None, None)
    failed = BackgroundHooks(broken)
    with pytest.raises(ConnectionError, match="no MLflow store"):
        failed.finish("FINISHED")
    BackgroundHooks(broken).finish("FAILED")  # the driver's own error is the one raised


def test_importing_the_flow_does_not_import_mlflow():
    """mlflow loads on the logging thread (BackgroundHooks), not when the flow module is imported."""
    import subprocess
    import sys

    code = "import sys, flows.pipeline, flows.ablations; print('mlflow' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
