"""The native team stack for real: ``make team-up``, two deployment runs, ``make team-down``.

Issue 15's acceptance: from nothing, start PostgreSQL, SeaweedFS, MLflow, the
Prefect server and a process-pool worker; run ``prefect deployment run
csdw/full-pipeline`` on the tiny profile with the Dask task runner; check the
MLflow runs in Postgres (SQL), the artifacts in the bucket (S3 API) and the flow
run's state (Prefect API). A second run, at the same time, has the Dask worker process
that runs its first training task killed with SIGKILL while that task run is RUNNING
(held at a gate the test controls, so the kill never races the run); it must complete
(Dask reschedules the lost task, which Prefect records as a second RUNNING state) with
the same trial outcomes.
Finally ``make team-down`` must leave no process and no listener behind.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pandas as pd
import psutil
import pytest

pytestmark = [pytest.mark.team, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
PREFECT = str(Path(sys.executable).parent / "prefect")


def _have_binaries() -> str | None:
    from flows.services import ServiceError
    from flows.team import pg_bin, weed_bin

    try:
        pg_bin("initdb")
        weed_bin()
    except ServiceError as exc:
        return str(exc)
    return None


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    missing = _have_binaries()
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI must provide the team stack's binaries: {missing}")
        pytest.skip(missing)
    from flows.services import process_tree, read_pid
    from flows.team import NAMES, client_env

    # Under the repo (world-traversable), not tmp_path: postgres runs as its own user
    # when the tests run as root, and pytest's tmp dirs are 0700.
    state = REPO / ".state" / f"team-test-{uuid.uuid4().hex[:8]}"
    make_env = dict(os.environ)
    for k in ("PREFECT_API_URL", "PREFECT_API_AUTH_STRING", "MLFLOW_TRACKING_URI"):
        make_env.pop(k, None)
    t0 = time.monotonic()
    up = subprocess.run(
        ["make", "--no-print-directory", "team-up", f"TEAM_STATE={state}"],
        cwd=REPO,
        env=make_env,
        capture_output=True,
        text=True,
        timeout=400,
    )
    startup_s = time.monotonic() - t0
    info = {"state": state, "startup_s": startup_s, "pids": set(), "ports": []}
    try:
        assert up.returncode == 0, up.stdout[-3000:] + up.stderr[-3000:]
        info["env"] = dict(os.environ, **client_env(state))
        info["ports"] = list(json.loads((state / "ports.json").read_text()).values())
        print(f"team-up took {startup_s:.1f} s: {(state / 'startup.json').read_text()}")
        yield info
    finally:
        for name in NAMES:
            pid = read_pid(state, name)
            if pid:
                info["pids"] |= {p.pid for p in process_tree(pid)}
        down = subprocess.run(
            ["make", "--no-print-directory", "team-down", f"TEAM_STATE={state}"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=180,
        )
        info["down"] = down
        logs = Path(tmp_path_factory.mktemp("team-logs"))
        for log in state.glob("*.log"):
            shutil.copy(log, logs / log.name)
        print(f"team stack logs kept in {logs}")
        shutil.rmtree(state, ignore_errors=True)
        _assert_nothing_left(info)


def _assert_nothing_left(info: dict) -> None:
    down = info["down"]
    assert down.returncode == 0, down.stdout + down.stderr
    alive = [p for p in info["pids"] if psutil.pid_exists(p) and _not_zombie(p)]
    assert not alive, f"processes left after team-down: {alive}"
    from flows.services import port_in_use

    listening = [p for p in info["ports"] if port_in_use(p)]
    assert not listening, f"ports still listening after team-down: {listening}"


def _not_zombie(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def _config(tmp: Path) -> dict:
    return {
        "profile": "tiny",
        "source": {"kind": "sim", "tasks": ["package_transfer"], "episodes": 2},
        "train": {"settings": ["command", "csdw"], "steps": 12, "batch_size": 16},
        "evaluation": {"trials": 2, "videos": 0, "chunk": 1},
        "runner": "dask",
        "max_workers": 2,
        "work_dir": str(tmp / "work"),
        "report_dir": str(tmp / "report"),
    }


def _start_run(env: dict, config: dict, gate: Path | None = None) -> subprocess.Popen:
    """``prefect deployment run`` of ``config``; with ``gate``, its first train task run is
    held there (``CSDW_STAGE_GATE``, passed as a job variable to that flow run only)."""
    job_env = ["--job-variable", "env=" + json.dumps({"CSDW_STAGE_GATE": f"train:{gate}"})]
    return subprocess.Popen(
        [
            PREFECT,
            "deployment",
            "run",
            "csdw/full-pipeline",
            "--param",
            "config=" + json.dumps(config),
            *(job_env if gate is not None else []),
            "--watch",
            "--watch-timeout",
            "600",
        ],
        env=env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _flow_run_id(output: str) -> str:
    m = re.search(r"UUID: ([0-9a-f-]{36})", output)
    assert m, output[-2000:]
    return m.group(1)


def _api(env: dict, method: str, path: str, body: dict | None = None):
    from flows.team import _api as api

    return api(env, method, path, body)


def _dask_workers(flow_pid: int) -> set[int]:
    """PIDs of the Dask worker processes (spawned by the LocalCluster's nannies) of a flow run."""
    from flows.services import process_tree

    out = set()
    for p in process_tree(flow_pid)[1:]:
        try:
            if "spawn_main" in " ".join(p.cmdline()):
                out.add(p.pid)
        except psutil.Error:
            pass
    return out


def _flow_run_process(worker_pid: int, flow_run_id: str) -> psutil.Process | None:
    """The process the Prefect worker started for ``flow_run_id``."""
    from flows.services import process_tree

    for p in process_tree(worker_pid)[1:]:
        try:
            if p.environ().get("PREFECT__FLOW_RUN_ID") == flow_run_id:
                return p
        except psutil.Error:
            pass
    return None


def _attempts(gate: Path) -> list[int]:
    f = gate / "attempts"
    return [int(x) for x in f.read_text().split()] if f.exists() else []


def _wait_for(pred, proc: subprocess.Popen, what: str, timeout: float = 600):
    """Poll ``pred`` until it returns something truthy; fail if ``proc`` ends first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        if proc.poll() is not None:
            out = proc.stdout.read() if proc.stdout else ""
            pytest.fail(f"the flow run ended before {what}: {out[-3000:]}")
        time.sleep(0.2)
    pytest.fail(f"timed out waiting for {what}")


def _named_task_runs(env: dict, flow_run_id: str, name: str) -> list[dict]:
    """Task runs called ``name`` in ``flow_run_id`` and its subflows."""
    sub_ids = sorted(_subflow_ids(env, flow_run_id) | {flow_run_id})
    return _api(
        env,
        "POST",
        "/task_runs/filter",
        {"flow_runs": {"id": {"any_": sub_ids}}, "task_runs": {"name": {"any_": [name]}}},
    )


def _running_states(env: dict, task_run_id: str) -> int:
    states = _api(env, "GET", f"/task_run_states/?task_run_id={task_run_id}")
    return sum(s["type"] == "RUNNING" for s in states)


def _kill_at_gate(
    env: dict, worker_pid: int, proc: subprocess.Popen, gate: Path
) -> tuple[str, int, int]:
    """Kill the Dask worker process that holds the gated training task run, then release its rerun.

    The flow run's first ``train`` task run waits at the gate (``flows.pipeline.stage_gate``)
    in the Dask worker process it was given, after Prefect set it RUNNING and before the
    stage starts; its PID is in ``<gate>/attempts``. We check that PID is one of this flow
    run's Dask workers, SIGKILL it, wait until Dask has rescheduled the task on a worker
    (a second PID in ``attempts``), then open the gate. No timing guess anywhere.

    Returns the flow run's id, the killed PID and the PID of the rerun.
    """
    lines: list[str] = []
    while proc.poll() is None:  # the run's id is printed before --watch starts
        line = proc.stdout.readline()
        lines.append(line)
        if "UUID:" in line:
            break
    run_id = _flow_run_id("".join(lines))
    first = _wait_for(lambda: _attempts(gate)[:1], proc, "a train task run at the gate")[0]
    # Task run states reach the API as events the worker's client sends in the background:
    # kill before the server has recorded RUNNING and the first attempt leaves no trace.
    label = (gate / "claimed").read_text()
    _wait_for(
        lambda: any(t["state_type"] == "RUNNING" for t in _named_task_runs(env, run_id, label)),
        proc,
        f"the API to record {label!r} as RUNNING",
        timeout=120,
    )
    flow_proc = _flow_run_process(worker_pid, run_id)
    assert flow_proc is not None, "no process of the flow run under the Prefect worker"
    assert first in _dask_workers(flow_proc.pid), (
        f"the gated task runs in {first}, not in one of the flow run's Dask workers"
    )
    psutil.Process(first).kill()
    rerun = _wait_for(
        lambda: _attempts(gate)[1:2], proc, "the killed worker's task rerun at the gate"
    )[0]
    assert rerun != first
    (gate / "go").touch()
    return run_id, first, rerun


def _subflow_ids(env: dict, flow_run_id: str) -> set[str]:
    parents = _api(env, "POST", "/task_runs/filter", {"flow_runs": {"id": {"any_": [flow_run_id]}}})
    subs = _api(
        env,
        "POST",
        "/flow_runs/filter",
        {"flow_runs": {"parent_task_run_id": {"any_": [t["id"] for t in parents]}}},
    )
    return {s["id"] for s in subs}


def test_deployment_runs_on_the_team_stack(stack, tmp_path):
    """Two runs at once through the pool: one clean, one with a Dask worker killed mid-flow."""
    import psycopg

    from flows.services import read_pid
    from flows.team import BUCKET, s3_client

    env = stack["env"]
    worker_pid = read_pid(stack["state"], "worker")
    gate = tmp_path / "gate"
    gate.mkdir()
    t0 = time.monotonic()
    clean = _start_run(env, _config(tmp_path / "clean"))
    victim_run = _start_run(env, _config(tmp_path / "killed"), gate)
    killed_id, killed, rerun_pid = _kill_at_gate(env, worker_pid, victim_run, gate)
    out_clean, _ = clean.communicate(timeout=660)
    out_killed, _ = victim_run.communicate(timeout=660)
    runs_s = time.monotonic() - t0
    assert clean.returncode == 0, out_clean[-3000:]
    assert victim_run.returncode == 0, out_killed[-3000:]
    assert not psutil.pid_exists(killed) or not _not_zombie(killed)

    # Both flow runs completed (the Prefect API says so, not only the CLI).
    clean_id = _flow_run_id(out_clean)
    for run_id in (clean_id, killed_id):
        assert _api(env, "GET", f"/flow_runs/{run_id}")["state"]["type"] == "COMPLETED"

    # MLflow runs are rows in Postgres, their artifacts objects in the bucket.
    with psycopg.connect(env["CSDW_TEAM_PG_DSN"]) as conn:
        rows = conn.execute(
            "SELECT e.name, r.name, r.status, r.run_uuid FROM runs r "
            "JOIN experiments e USING (experiment_id)"
        ).fetchall()
        exp_ids = dict(conn.execute("SELECT name, experiment_id FROM experiments").fetchall())
    policies = [r for r in rows if r[0] == "csdw/package_transfer" and r[1].endswith(" · s0")]
    assert sorted(r[1] for r in policies) == sorted(
        ["command · package · s0", "csdw · package · s0"] * 2
    )
    assert all(r[2] == "FINISHED" for r in policies)
    pipelines = [r for r in rows if r[0] == "csdw"]
    assert len(pipelines) == 2 and all(r[2] == "FINISHED" for r in pipelines)
    keys = set()
    for page in s3_client(env).get_paginator("list_objects_v2").paginate(Bucket=BUCKET):
        keys |= {o["Key"] for o in page.get("Contents", [])}
    for r in pipelines:
        prefix = f"{exp_ids['csdw']}/{r[3]}/artifacts/report/"
        assert {prefix + f for f in ("table.md", "table.csv", "trials.parquet")} <= keys
    for r in policies:
        ckpt = f"{exp_ids['csdw/package_transfer']}/{r[3]}/artifacts/checkpoint/"
        assert any(k.startswith(ckpt) and k.endswith(".safetensors") for k in keys), r

    # The killed worker's task ran again (a second RUNNING state) and the outcomes agree.
    # The rerun's states are events too; the recorder may still be writing them.
    label = (gate / "claimed").read_text()
    deadline = time.monotonic() + 60
    while True:
        reran = [
            t["name"]
            for t in _named_task_runs(env, killed_id, label)
            if _running_states(env, t["id"]) >= 2
        ]
        if reran or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert reran, f"the killed worker's task {label!r} was not run again"
    a = pd.read_parquet(tmp_path / "clean" / "report" / "trials.parquet")
    b = pd.read_parquet(tmp_path / "killed" / "report" / "trials.parquet")
    pd.testing.assert_frame_equal(a, b)  # outcomes only: wall times live in eval.json
    print(
        f"startup {stack['startup_s']:.1f} s, both runs {runs_s:.1f} s "
        f"(killed Dask worker {killed} at the gate, rerun in {rerun_pid}; "
        f"task runs run twice: {reran})"
    )


def test_team_stack_starts_healthy_and_stops_clean(stack):
    """make team-up from nothing: every server answers its health check on a port held by the
    process we started; make team-down (in the fixture) leaves no process or listener."""
    from flows.team import health

    report = health(stack["state"])
    assert report and all(h["owned"] for h in report.values()), report
