"""Orchestration overhead: the pipeline through the Prefect flow + MLflow vs the same stages direct.

Each run starts from empty work directories in a fresh Python process, on the
same profile and with the same torch threads (``CSDW_TORCH_THREADS`` set to
:func:`csdw_core.threads.resolve_threads` for every process, stage workers
included). ``direct`` calls :func:`csdw_core.pipeline.driver.run_direct` (no
Prefect, no MLflow); ``flow`` calls flow ``csdw`` against a local Prefect server
in its own process, started once before the runs and reused
(:func:`flows.services.local_api`), with a sqlite MLflow store created and migrated
just before the run (a user's store persists from run to run; its one-time creation is
reported beside the ratios, as the server's start is);
``flow-before`` runs the flow code of another checkout (``--before-code DIR``,
e.g. ``git archive main``) the way it ran there (ephemeral Prefect API);
``direct-pool`` is ``run_direct(processes=max_workers)``: the flow's parallelism
(training and rollouts in the same spawn pool of stage workers) without Prefect or
MLflow, so ``flow / direct-pool`` is what the orchestration itself costs, and
``flow / direct`` mixes that with the pool's gain. All execute the same stage
sequence (:func:`csdw_core.pipeline.driver.drive`); every run must produce the direct
run's trial outcomes.

Every run is instrumented from inside (the child process wraps the executor, the
MLflow hooks and tracker methods, and Prefect's ephemeral server start when the run
starts one), so the output breaks the wall time down: interpreter and imports, Prefect
API start, flow start-up, stage bodies per stage (the stages' own ``seconds``), task-run
overhead (executor wall minus stage bodies; negative when parallel maps win),
MLflow by kind (store creation + pipeline run, runs, params, metrics, artifact
copies, model logging, registry) and the rest; and CPU seconds per run (its process
tree, its driver process, the reused Prefect server during it). ``--repeat N`` runs
the invocation N times and reports each ratio's median and range.

    .venv/bin/python -m benchmarks orchestration            # profile small: direct, direct-pool, flow
    .venv/bin/python -m benchmarks orchestration --quick    # profile tiny
    .venv/bin/python -m benchmarks.bench_orchestration --profile small \\
        --variants direct,flow,flow-before --before-code /tmp/csdw-main
    .venv/bin/python -m benchmarks.bench_orchestration --profile tiny \\
        --variants direct,direct-pool,flow --repeat 4
    .venv/bin/python -m benchmarks.bench_orchestration --profile quick \\
        --variants direct-pool,flow --tasks cable_insertion   # quick's budget, one task
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGET = 1.10


# ---------------------------------------------------------------- child side
def _timed(owner, name: str, key: str, timings: dict, counts: dict) -> None:
    fn = getattr(owner, name)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            timings[key] += time.perf_counter() - t0
            counts[key] += 1

    setattr(owner, name, wrapper)


def _wrap_executor(cls, timings: dict, bodies: dict, tasks: dict) -> None:
    """Time ``cls.run`` and ``cls.map``; a call made inside another (``ProcessExecutor.run``
    is its ``map`` of one) counts once, in the outer call."""
    run, mapped = cls.run, cls.map
    depth = threading.local()

    def _timed_call(fn, self, stage, work, group, params, as_list):
        outer = not getattr(depth, "n", 0)
        depth.n = getattr(depth, "n", 0) + 1
        t0 = time.perf_counter()
        try:
            out = fn(self, stage, work, group, params)
        finally:
            depth.n -= 1
        if outer:
            results = list(out) if as_list else [out]
            timings["executor calls (wall)"] += time.perf_counter() - t0
            bodies[stage] += sum(float(r.seconds) for r in results)
            tasks[stage] += len(results)
        return out

    def run_w(self, stage, work, group, params):
        return _timed_call(run, self, stage, work, group, params, False)

    def map_w(self, stage, work, group, params):
        return _timed_call(mapped, self, stage, work, group, params, True)

    cls.run, cls.map = run_w, map_w


TRACKER_KINDS = {
    "start_run": "mlflow: runs (create)",
    "end_run": "mlflow: runs (end)",
    "run_url": "mlflow: runs (read)",
    "log_params": "mlflow: params",
    "log_metrics": "mlflow: metrics",
    "log_metric_history": "mlflow: metrics",
    "log_artifact": "mlflow: artifact copies",
    "log_dataset": "mlflow: datasets",
}
HOOKS = (
    "task_started",
    "stage_done",
    "policy_done",
    "offline_done",
    "task_done",
    "report_done",
    "run_links",
)
"""The hooks the driver calls (``finish`` comes after the driver, in the flow)."""


def child(mode: str, cfg_json: str, out: Path) -> None:
    """One instrumented run (in a fresh process): write its timings to ``out``."""
    import atexit

    t_script = time.perf_counter()
    clock = {"start": time.time()}

    def exit_mark() -> None:  # registered first, so it runs after every other atexit handler
        clock["atexit_done"] = time.time()
        out.with_suffix(".clock.json").write_text(json.dumps(clock))

    atexit.register(exit_mark)
    timings: dict[str, float] = defaultdict(float)
    counts: dict[str, int] = defaultdict(int)
    bodies: dict[str, float] = defaultdict(float)
    tasks: dict[str, int] = defaultdict(int)
    cpu: dict[str, float] = defaultdict(float)
    t0 = time.perf_counter()
    import torch

    from csdw_core.threads import resolve_threads

    threads = resolve_threads()
    torch.set_num_threads(threads)
    from csdw_core.pipeline import PipelineConfig, driver

    timings["imports: torch + stages"] = time.perf_counter() - t0
    cfg = PipelineConfig(**json.loads(cfg_json))
    marks: dict[str, float] = {}
    drive = driver.drive

    def drive_w(*args, **kwargs):
        marks["drive_in"] = time.perf_counter()
        try:
            return drive(*args, **kwargs)
        finally:
            marks["drive_out"] = time.perf_counter()

    driver.drive = drive_w
    execute = driver.execute

    @functools.wraps(execute)
    def execute_w(stage, work, group, params):  # runs here only for stages kept in this process
        c0 = time.thread_time()
        try:
            return execute(stage, work, group, params)
        finally:
            cpu["stages run in this process"] += time.thread_time() - c0

    driver.execute = execute_w
    if mode == "direct":
        _wrap_executor(driver.InlineExecutor, timings, bodies, tasks)
        marks["call"] = time.perf_counter()
        driver.run_direct(cfg)
    elif mode == "direct-pool":
        from csdw_core.pipeline import workers

        _wrap_executor(workers.ProcessExecutor, timings, bodies, tasks)
        marks["call"] = time.perf_counter()
        driver.run_direct(cfg, processes=cfg.max_workers)
    else:
        t0 = time.perf_counter()
        import flows.pipeline as fp
        import flows.tracking as ft

        timings["imports: prefect + mlflow + flows"] = time.perf_counter() - t0
        _wrap_executor(fp.PrefectExecutor, timings, bodies, tasks)
        if not os.environ.get("PREFECT_API_URL"):
            # An ephemeral API: the flow imports Prefect's server to start it, so its import
            # counts here. Against a server of its own the flow process never imports it
            # (recorded below); importing it just to time it cost ~4 s of the flow's wall.
            t0 = time.perf_counter()
            import prefect.server.api.server as server

            timings["imports: prefect server (ephemeral API)"] = time.perf_counter() - t0
            _timed(
                server.SubprocessASGIServer,
                "start",
                "prefect: ephemeral API start",
                timings,
                counts,
            )
        _timed(fp.MlflowHooks, "__init__", "mlflow: store + pipeline run", timings, counts)
        init = fp.MlflowHooks.__init__

        def init_w(self, *args, **kwargs):  # built on the hooks' thread: off the critical path
            if threading.current_thread() is not threading.main_thread():
                counts["mlflow: hooks built off the main thread"] += 1
            return init(self, *args, **kwargs)

        fp.MlflowHooks.__init__ = init_w
        background = getattr(fp, "BackgroundHooks", None)
        inner = "mlflow hooks, background thread" if background else "mlflow hooks in drive"
        if background is not None:  # CPU of the logging thread (it shares the cores with stages)
            call, make_init = background._call, background.__init__

            def call_w(self, *args, **kwargs):
                c0 = time.thread_time()
                try:
                    return call(self, *args, **kwargs)
                finally:
                    cpu["mlflow thread: hooks"] += time.thread_time() - c0

            def bg_init_w(self, make):
                def make_w():
                    c0 = time.thread_time()
                    try:
                        return make()
                    finally:
                        cpu["mlflow thread: import, store, pipeline run"] += time.thread_time() - c0

                make_init(self, make_w)

            background._call, background.__init__ = call_w, bg_init_w
        for name in HOOKS:
            _timed(fp.MlflowHooks, name, inner, timings, counts)
            if background is not None:
                _timed(background, name, "mlflow hooks in drive", timings, counts)
        for name, kind in TRACKER_KINDS.items():
            _timed(ft.Tracker, name, kind, timings, counts)
        model_fns = {
            "log_policy_model": "mlflow: model logging",
            "register_best": "mlflow: registry",
        }
        if all(hasattr(fp, name) for name in model_fns):  # imported by flows.pipeline (before)
            for name, key in model_fns.items():
                _timed(fp, name, key, timings, counts)
        else:
            # flows.models (mlflow) is imported by the first hook that needs it, on the logging
            # thread: wrapped there, at that moment, as importing it here would put mlflow's
            # import (about 2 s) on the flow's critical path, where the flow never has it
            lock = threading.Lock()

            def wrap_models() -> None:
                with lock:
                    import flows.models as fm

                    if not hasattr(fm.log_policy_model, "__wrapped__"):
                        for name, key in model_fns.items():
                            _timed(fm, name, key, timings, counts)

            for hook in ("policy_done", "task_done"):
                original = getattr(fp.MlflowHooks, hook)

                def hook_w(self, *args, _original=original, **kwargs):
                    wrap_models()
                    return _original(self, *args, **kwargs)

                setattr(fp.MlflowHooks, hook, hook_w)
        marks["call"] = time.perf_counter()
        fp.full_pipeline(cfg)
    marks["end"] = time.perf_counter()
    clock["end"] = time.time()
    record = {
        "mode": mode,
        "torch_threads": threads,
        "script_s": marks["end"] - t_script,
        "call_to_drive_s": marks["drive_in"] - marks["call"],
        "drive_s": marks["drive_out"] - marks["drive_in"],
        "after_drive_s": marks["end"] - marks["drive_out"],
        "timings_s": dict(timings),
        "counts": dict(counts),
        "stage_bodies_s": dict(bodies),
        "task_runs": dict(tasks),
        "prefect server imported by the flow process": "prefect.server.api.server" in sys.modules,
        "driver_cpu_s": _cpu_s(resource.RUSAGE_SELF),
        "thread_cpu_s": dict(cpu),
    }
    out.write_text(json.dumps(record, indent=2))


# --------------------------------------------------------------- parent side
def _run(
    variant: str,
    profile: str,
    root: Path,
    api_env: dict,
    before_code: Path | None,
    tasks: list[str] | None = None,
    server_pid: int | None = None,
) -> dict:
    mode = variant if variant in ("direct", "direct-pool") else "flow"
    d = root / variant
    (d / "mlruns").mkdir(parents=True, exist_ok=True)
    cfg = {
        "profile": profile,
        "work_dir": str(d / "work"),
        "report_dir": str(d / "report"),
        "evaluation": {"videos": 0},
    }
    if tasks:
        cfg["source"] = {"tasks": tasks}  # the profile's budget per task, fewer tasks
    env = dict(
        os.environ,
        PREFECT_HOME=str(d / "prefect"),
        MLFLOW_TRACKING_URI=f"sqlite:///{d / 'mlruns' / 'mlflow.db'}",
        MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR="false",
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="120",
    )
    for k in ("PREFECT_API_URL", "PREFECT_API_AUTH_STRING"):
        env.pop(k, None)
    if variant == "flow":
        env.update(api_env)
    if variant == "flow-before":
        if before_code is None:
            raise SystemExit("variant flow-before needs --before-code DIR")
        env["PYTHONPATH"] = str(before_code)
    store_s = None
    if mode == "flow":  # the store exists before the run, as a user's does after the first
        store_s = _create_store(env["MLFLOW_TRACKING_URI"], env)
    out = d / "timings.json"
    server_cpu = _proc_cpu_s(server_pid)
    tree_cpu = _cpu_s(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    started = time.time()
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child", mode, json.dumps(cfg), str(out)],
        cwd=before_code if variant == "flow-before" else REPO,
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - start
    ended = time.time()
    tree_cpu = _cpu_s(resource.RUSAGE_CHILDREN) - tree_cpu
    server_cpu = _proc_cpu_s(server_pid) - server_cpu if server_cpu is not None else None
    if proc.returncode != 0:
        raise RuntimeError(f"{variant} run failed:\n{proc.stderr[-4000:]}")
    rec = json.loads(out.read_text())
    rec["wall_s"] = wall
    clock = json.loads(out.with_suffix(".clock.json").read_text())
    rec["exit_s"] = {
        "interpreter start": clock["start"] - started,
        "atexit handlers (Prefect, MLflow drains)": clock["atexit_done"] - clock["end"],
        "interpreter teardown": ended - clock["atexit_done"],
    }
    rec["load_avg_1m_after"] = os.getloadavg()[0]
    rec["store_s"] = store_s
    rec["cpu_s"] = {
        "the run's processes (driver + stage workers)": round(tree_cpu, 1),
        "driver process": round(rec.pop("driver_cpu_s"), 1),
    }
    for k, v in rec.pop("thread_cpu_s", {}).items():
        rec["cpu_s"][f"driver, {k}"] = round(v, 1)
    if server_cpu is not None:
        rec["cpu_s"]["prefect server during the run (shared machine)"] = round(server_cpu, 1)
    return rec


def _create_store(uri: str, env: dict) -> float:
    """Create and migrate the sqlite MLflow store at ``uri`` in a process of its own (seconds).

    A user's store (``mlruns/mlflow.db``) persists from run to run: only the first run
    creates it (about 3 s of CPU: MLflow's migrations from an empty database). Like the
    Prefect server, it is set up once before the measured run and its cost reported
    beside the ratios (``mlflow store creation``), not inside the flow's wall.
    """
    code = (
        "import sys; from mlflow.tracking import MlflowClient; "
        "MlflowClient(tracking_uri=sys.argv[1]).search_experiments()"
    )
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-c", code, uri],
        env=env,
        cwd=Path(uri.removeprefix("sqlite:///")).parent,
        check=True,
        capture_output=True,
        text=True,
    )
    return time.perf_counter() - t0


def _cpu_s(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def _proc_cpu_s(pid: int | None) -> float | None:
    """CPU seconds (user + system) of a live process; None without one."""
    import psutil

    if pid is None:
        return None
    try:
        t = psutil.Process(pid).cpu_times()
    except psutil.Error:
        return None
    return t.user + t.system


def breakdown(rec: dict) -> dict[str, float]:
    """Where one run's wall time went (seconds; the parts add up to ``wall_s``)."""
    t = rec["timings_s"]
    bodies = sum(rec["stage_bodies_s"].values())
    imports = sum(v for k, v in t.items() if k.startswith("imports"))
    hooks_init = t.get("mlflow: store + pipeline run", 0.0)
    background_init = rec["counts"].get("mlflow: hooks built off the main thread", 0) > 0
    critical_init = 0.0 if background_init else hooks_init
    api = t.get("prefect: ephemeral API start", 0.0)
    hooks = t.get("mlflow hooks in drive", 0.0)
    execw = t.get("executor calls (wall)", 0.0)
    mlflow_parts = {
        k: round(v, 2)
        for k, v in sorted(t.items())
        if k.startswith("mlflow: ") and k != "mlflow: store + pipeline run" and "hooks" not in k
    }
    out = {
        **rec["exit_s"],
        "imports": imports,
        "prefect: ephemeral API start": api,
        "flow start-up (flow runs, task runner, stage pool)": rec["call_to_drive_s"]
        - api
        - critical_init,
        "mlflow: store + pipeline run": critical_init,
        "stage bodies": bodies,
        "task runs: executor wall minus stage bodies": execw - bodies,
        "mlflow hooks in drive (blocking the driver)": hooks,
        "drive, other (report stage, reads)": rec["drive_s"] - execw - hooks,
        "after drive (artifacts, flow end, API stop)": rec["after_drive_s"],
        "script, other (config)": rec["script_s"]
        - imports
        - rec["call_to_drive_s"]
        - rec["drive_s"]
        - rec["after_drive_s"],
    }
    out = {k: round(v, 2) for k, v in out.items()}
    if background_init:
        out["not in the sum: mlflow store + pipeline run, built on the background thread"] = round(
            hooks_init, 2
        )
    if "mlflow hooks, background thread" in t:
        out["not in the sum: mlflow hooks on the background thread (overlap the stages)"] = round(
            t["mlflow hooks, background thread"], 2
        )
    out["not in the sum: mlflow by kind (inside the hooks)"] = mlflow_parts
    return out


FIXED_PARTS = (
    "interpreter start",
    "atexit handlers (Prefect, MLflow drains)",
    "interpreter teardown",
    "imports",
    "prefect: ephemeral API start",
    "flow start-up (flow runs, task runner, stage pool)",
    "mlflow: store + pipeline run",
    "mlflow hooks in drive (blocking the driver)",
    "after drive (artifacts, flow end, API stop)",
    "script, other (config)",
)
"""Parts of the breakdown that do not grow with the stages' work: paid once per run."""


def overhead_parts(breakdowns: dict[str, dict], direct_pool_wall: float) -> dict:
    """The flow's wall over direct-pool's, part by part, and its fixed share.

    ``fixed``: the :data:`FIXED_PARTS` (imports, start-up, teardown, hooks that block the
    driver), paid once per run whatever the profile; ``with the stages``: stage bodies,
    task-run overhead and the rest of the drive, where the flow's extra CPU (MLflow's
    logging thread, Prefect's engine and server) competes with the stages for the cores.
    These parts run before, after or blocking the stages, so the fixed part over
    direct-pool's wall is about the least ``flow / direct-pool - 1`` can be on that profile
    and machine, with no contention at all.
    """
    flow, base = breakdowns["flow"], breakdowns["direct-pool"]
    diff = {
        k: round(v - base.get(k, 0.0), 2)
        for k, v in flow.items()
        if not k.startswith("not in the sum") and isinstance(v, (int, float))
    }
    fixed = sum(v for k, v in diff.items() if k in FIXED_PARTS)
    return {
        "flow over direct-pool by part (s)": diff,
        "flow over direct-pool (s)": {
            "fixed": round(fixed, 2),
            "with the stages": round(sum(diff.values()) - fixed, 2),
        },
        "ratio flow's fixed costs over direct-pool / direct-pool wall": round(
            fixed / direct_pool_wall, 3
        ),
    }


def _same_outcomes(root: Path, a: str, b: str) -> bool:
    import pandas as pd

    x = pd.read_parquet(root / a / "report" / "trials.parquet")
    y = pd.read_parquet(root / b / "report" / "trials.parquet")
    return x.drop(columns=["wall_s"], errors="ignore").equals(
        y.drop(columns=["wall_s"], errors="ignore")
    )


def measure(
    profile: str,
    variants: list[str],
    before_code: Path | None = None,
    keep: Path | None = None,
    tasks: list[str] | None = None,
) -> dict:
    from csdw_core.threads import THREADS_ENV, resolve_threads
    from flows.services import local_api, local_api_down, read_pid

    os.environ[THREADS_ENV] = str(resolve_threads())  # every process the same torch threads
    # `timeout` or a kill sends SIGTERM: exit through the `finally` that stops the server
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    with tempfile.TemporaryDirectory(prefix="csdw-bench-orch-") as tmp:
        root = keep or Path(tmp)
        api_state = root / "prefect-api"
        api_env: dict = {}
        server_s = None
        server_pid = None
        load_before = os.getloadavg()
        try:
            if "flow" in variants:
                t0 = time.perf_counter()
                api_env = local_api(api_state, timeout=180)
                server_s = round(time.perf_counter() - t0, 1)
                server_pid = read_pid(api_state.resolve(), "prefect")
            runs = {
                v: _run(v, profile, root, api_env, before_code, tasks, server_pid) for v in variants
            }
        finally:
            local_api_down(api_state)
        result: dict = {
            "profile": profile,
            "tasks": tasks or "the profile's",
            "torch_threads": os.environ[THREADS_ENV],
            "load_avg_before": [round(x, 2) for x in load_before],
            "load_avg_after": [round(x, 2) for x in os.getloadavg()],
            "wall_s": {v: round(r["wall_s"], 1) for v, r in runs.items()},
            "target": f"< {TARGET}",
        }
        if server_s is not None:
            result["local prefect server start (once, reused; not in flow wall)"] = server_s
        stores = {v: round(r["store_s"], 1) for v, r in runs.items() if r.get("store_s")}
        if stores:
            result["mlflow store creation (once per store, before the run; not in flow wall)"] = (
                stores
            )
        if "direct" in runs:
            base = runs["direct"]["wall_s"]
            for v in runs:
                if v == "direct":
                    continue
                result[f"ratio {v} / direct"] = round(runs[v]["wall_s"] / base, 3)
                result[f"identical trial outcomes {v}"] = _same_outcomes(root, "direct", v)
            if server_s is not None and "flow" in runs:
                result["ratio flow / direct, server start and store creation included"] = round(
                    (runs["flow"]["wall_s"] + server_s + runs["flow"]["store_s"]) / base, 3
                )
        if "direct-pool" in runs and "flow" in runs:
            result["ratio flow / direct-pool (the orchestration alone)"] = round(
                runs["flow"]["wall_s"] / runs["direct-pool"]["wall_s"], 3
            )
            if "direct" not in runs:
                result["identical trial outcomes flow / direct-pool"] = _same_outcomes(
                    root, "direct-pool", "flow"
                )
        result["breakdown_s"] = {v: breakdown(r) for v, r in runs.items()}
        if "direct-pool" in runs and "flow" in runs:
            result.update(overhead_parts(result["breakdown_s"], runs["direct-pool"]["wall_s"]))
        result["stage_bodies_s"] = {
            v: {k: round(x, 1) for k, x in sorted(r["stage_bodies_s"].items())}
            for v, r in runs.items()
        }
        result["task_runs"] = {v: sum(r["task_runs"].values()) for v, r in runs.items()}
        result["cpu_s"] = {v: r["cpu_s"] for v, r in runs.items()}
        result["prefect server imported by the flow process"] = {
            v: r["prefect server imported by the flow process"]
            for v, r in runs.items()
            if v.startswith("flow")
        }
    return result


def repeat_summary(results: list[dict]) -> dict:
    """Each ratio of repeated invocations: per run, median, min and max (a short run is noisy).

    The runs are invocations one after another on one machine; a variant's outcomes
    must match its baseline's in every one of them.
    """
    keys = [k for k in results[0] if k.startswith("ratio ")]
    out: dict = {"runs": len(results)}
    for k in keys:
        xs = [r[k] for r in results if k in r]
        out[k] = {
            "median": round(statistics.median(xs), 3),
            "min": min(xs),
            "max": max(xs),
            "per run": xs,
        }
    same = [k for k in results[0] if k.startswith("identical trial outcomes")]
    out["identical trial outcomes in every run"] = all(
        r.get(k) is True for r in results for k in same
    )
    out["wall_s per run"] = [r["wall_s"] for r in results]
    return out


def main(quick: bool = False) -> dict:
    return measure("tiny" if quick else "small", ["direct", "direct-pool", "flow"])


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        # csdw_core and flows: from PYTHONPATH (flow-before) or the editable install
        child(sys.argv[2], sys.argv[3], Path(sys.argv[4]))
        sys.exit(0)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="small")
    parser.add_argument("--variants", default="direct,flow")
    parser.add_argument("--before-code", type=Path, help="checkout whose flows/ is 'before'")
    parser.add_argument("--keep", type=Path, help="keep the runs' directories here")
    parser.add_argument(
        "--tasks",
        help="comma-separated benchmark tasks (default: the profile's); each keeps the "
        "profile's budget (demonstrations, training, trials)",
    )
    parser.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="invocations one after another; reports each ratio's median and range "
        "(the tiny profile's runs last under a minute and vary by 20 %% between runs)",
    )
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    tasks = args.tasks.split(",") if args.tasks else None
    variants = args.variants.split(",")
    results = []
    for i in range(args.repeat):
        keep = args.keep / f"run{i}" if args.keep and args.repeat > 1 else args.keep
        results.append(measure(args.profile, variants, args.before_code, keep, tasks))
        if args.repeat > 1:
            print(f"run {i + 1}/{args.repeat}: {results[-1]['wall_s']}", file=sys.stderr)
    if args.repeat == 1:
        print(json.dumps(results[0], indent=2))
    else:
        print(json.dumps({"summary": repeat_summary(results), "runs": results}, indent=2))
