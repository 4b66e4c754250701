"""Prefect server CPU per task run: the task-run recorder at Prefect's defaults vs batched.

Prefect 3 clients report task-run states as events; the server's task-run recorder
writes them to its database. By default it writes each event in a transaction of its
own (batch 1, flushed every 5 s); :data:`flows.services.RECORDER_SETTINGS` (every server
this project starts) writes up to 100 per transaction, at least every second. Each
configuration gets a fresh local server (:func:`flows.services.local_api`); a client
process runs a flow of ``n`` trivial mapped tasks on two threads, ``repeat`` times, and
the benchmark reads the server's CPU seconds (psutil) from just before each flow to
:data:`SETTLE_S` after it, minus the server's idle CPU over as long a window. Every flow
run must end with all its task runs recorded COMPLETED on the server.

    .venv/bin/python -m benchmarks task_recorder            # 50 task runs, 3 flows each
    .venv/bin/python -m benchmarks task_recorder --quick    # 20 task runs, 1 flow each
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SETTLE_S = 6.0
"""Seconds after a flow ends for the recorder to flush (Prefect's default interval: 5 s)."""

DEFAULTS = {
    "PREFECT_SERVER_SERVICES_TASK_RUN_RECORDER_BATCH_SIZE": "1",
    "PREFECT_SERVER_SERVICES_TASK_RUN_RECORDER_FLUSH_INTERVAL": "5",
}
"""Prefect 3.9's own values of the two settings (the baseline)."""

CLIENT = """
import json, sys
from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId
from prefect.task_runners import ThreadPoolTaskRunner

n, repeat = int(sys.argv[1]), int(sys.argv[2])

@task(cache_policy=NO_CACHE, persist_result=False)
def one(x):
    return x + 1

@flow(task_runner=ThreadPoolTaskRunner(max_workers=2))
def many(n):
    from prefect.runtime import flow_run
    assert [f.result() for f in one.map(list(range(n)))] == list(range(1, n + 1))
    return str(flow_run.get_id())

many(1)  # the client's and the server's first flow: imports, caches
print(json.dumps({"ready": True}), flush=True)
sys.stdin.readline()
for _ in range(repeat):
    print(json.dumps({"start": True}), flush=True)
    sys.stdin.readline()
    run_id = many(n)
    print(json.dumps({"done": run_id}), flush=True)
    sys.stdin.readline()
    with get_client(sync_client=True) as c:
        runs = c.read_task_runs(flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[run_id])))
    print(json.dumps({"recorded": sum(r.state_type.value == "COMPLETED" for r in runs)}), flush=True)
"""


def measure(settings: dict[str, str], n: int, repeat: int) -> dict:
    """Server CPU per flow of ``n`` task runs with the recorder ``settings``."""
    import os

    import flows.services as services
    from benchmarks.bench_orchestration import _proc_cpu_s

    saved = services.RECORDER_SETTINGS
    services.RECORDER_SETTINGS = settings  # what prefect_server_env gives the new server
    with tempfile.TemporaryDirectory(prefix="csdw-bench-recorder-") as tmp:
        state = Path(tmp) / "api"
        try:
            env = dict(os.environ, **services.local_api(state, timeout=180))
        finally:
            services.RECORDER_SETTINGS = saved
        try:
            pid = services.read_pid(state.resolve(), "prefect")
            proc = subprocess.Popen(
                [sys.executable, "-c", CLIENT, str(n), str(repeat)],
                env=env,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )

            def read() -> dict:
                line = proc.stdout.readline()
                if not line:
                    raise RuntimeError("the client process ended early")
                return json.loads(line)

            def go() -> None:
                proc.stdin.write("\n")
                proc.stdin.flush()

            read()  # warmed up
            time.sleep(SETTLE_S)
            c0 = _proc_cpu_s(pid)
            time.sleep(SETTLE_S)
            idle = _proc_cpu_s(pid) - c0
            go()
            cpu, recorded = [], []
            for _ in range(repeat):
                read()
                c0 = _proc_cpu_s(pid)
                go()
                read()
                time.sleep(SETTLE_S)
                cpu.append(_proc_cpu_s(pid) - c0 - idle)
                go()
                recorded.append(read()["recorded"])
            proc.wait(timeout=60)
        finally:
            services.local_api_down(state)
    return {
        "settings": settings,
        "server idle CPU per window (s)": round(idle, 3),
        "server CPU per flow, idle subtracted (s)": [round(x, 3) for x in cpu],
        "median (s)": round(statistics.median(cpu), 3),
        "task runs recorded COMPLETED per flow": recorded,
        "all recorded": all(r == n for r in recorded),
    }


def main(quick: bool = False) -> dict:
    from flows.services import RECORDER_SETTINGS

    n, repeat = (20, 1) if quick else (50, 3)
    base = measure(DEFAULTS, n, repeat)
    batched = measure(dict(RECORDER_SETTINGS), n, repeat)
    return {
        "task runs per flow": n,
        "flows per configuration": repeat,
        "prefect defaults": base,
        "batched (flows.services.RECORDER_SETTINGS)": batched,
        "ratio server CPU batched / defaults": round(batched["median (s)"] / base["median (s)"], 3),
        "every task run recorded in both": base["all recorded"] and batched["all recorded"],
    }


if __name__ == "__main__":
    print(json.dumps(main(quick="--quick" in sys.argv), indent=2))
