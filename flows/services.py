"""Local servers for ``make serve`` / ``make down``: Prefect, MLflow, and the deployment.

``python -m flows.services up`` starts, all on 127.0.0.1:
- a Prefect server (sqlite) on port 4200,
- an MLflow server (sqlite + local artifact store, one worker, no job runner) on 5000,
- a process serving the ``csdw/full-pipeline`` deployment (``flow.serve``),
and waits until each answers. PID files and logs live under one state directory
(default ``.state/serve``). ``down`` stops them with SIGTERM (the servers ignore
SIGINT when started from a non-interactive shell), ``status`` reports them.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

HOST = "127.0.0.1"


@dataclass(frozen=True)
class Ports:
    prefect: int = 4200
    mlflow: int = 5000


def _env(state: Path, ports: Ports) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        PREFECT_HOME=str(state / "prefect"),
        PREFECT_API_URL=f"http://{HOST}:{ports.prefect}/api",
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        PREFECT_SERVER_API_HOST=HOST,
        MLFLOW_TRACKING_URI=f"http://{HOST}:{ports.mlflow}",
        MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false",
        PYTHONUNBUFFERED="1",
    )
    return env


def _bin(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def _spawn(state: Path, name: str, cmd: list[str], env: dict[str, str]) -> int:
    log = (state / f"{name}.log").open("ab")
    proc = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True, cwd=os.getcwd()
    )
    (state / f"{name}.pid").write_text(str(proc.pid))
    return proc.pid


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    return True


def _pid(state: Path, name: str) -> int | None:
    f = state / f"{name}.pid"
    if not f.exists():
        return None
    pid = int(f.read_text().strip() or 0)
    return pid if pid and _alive(pid) else None


def _wait_http(url: str, timeout: float, name: str, state: Path) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status < 500:
                    return
        except OSError:
            pass
        if _pid(state, name) is None:
            raise RuntimeError(f"{name} exited during start-up; see {state / (name + '.log')}")
        time.sleep(0.5)
    raise TimeoutError(f"{name} did not answer at {url} within {timeout:.0f}s")


def _wait_deployment(env: dict[str, str], timeout: float, state: Path) -> None:
    deadline = time.monotonic() + timeout
    url = env["PREFECT_API_URL"] + "/deployments/name/csdw/full-pipeline"
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        if _pid(state, "deployment") is None:
            raise RuntimeError(f"deployment server exited; see {state / 'deployment.log'}")
        time.sleep(0.5)
    raise TimeoutError(f"deployment csdw/full-pipeline not registered within {timeout:.0f}s")


def up(state: Path, ports: Ports = Ports(), timeout: float = 120.0) -> dict[str, str]:
    """Start the three processes (those not already running) and wait for them."""
    state = state.resolve()
    state.mkdir(parents=True, exist_ok=True)
    (state / "prefect").mkdir(exist_ok=True)
    env = _env(state, ports)
    if _pid(state, "prefect") is None:
        _spawn(
            state,
            "prefect",
            [_bin("prefect"), "server", "start", "--host", HOST, "--port", str(ports.prefect)],
            env,
        )
    if _pid(state, "mlflow") is None:
        (state / "mlflow-artifacts").mkdir(exist_ok=True)
        _spawn(
            state,
            "mlflow",
            [
                _bin("mlflow"),
                "server",
                "--host",
                HOST,
                "--port",
                str(ports.mlflow),
                "--workers",
                "1",
                "--backend-store-uri",
                f"sqlite:///{state / 'mlflow.db'}",
                "--artifacts-destination",
                str(state / "mlflow-artifacts"),
            ],
            env,
        )
    _wait_http(f"http://{HOST}:{ports.prefect}/api/health", timeout, "prefect", state)
    _wait_http(f"http://{HOST}:{ports.mlflow}/health", timeout, "mlflow", state)
    if _pid(state, "deployment") is None:
        _spawn(state, "deployment", [sys.executable, "-m", "flows.serve"], env)
    _wait_deployment(env, timeout, state)
    info = {
        "PREFECT_API_URL": env["PREFECT_API_URL"],
        "MLFLOW_TRACKING_URI": env["MLFLOW_TRACKING_URI"],
        "PREFECT_HOME": env["PREFECT_HOME"],
        "state": str(state),
    }
    (state / "env.json").write_text(json.dumps(info, indent=2))
    (state / "env.sh").write_text(
        "".join(f"export {k}={v}\n" for k, v in info.items() if k != "state")
    )
    return info


def down(state: Path, timeout: float = 30.0) -> list[str]:
    """SIGTERM every process with a PID file (whole process group), wait, then SIGKILL."""
    stopped = []
    for name in ("deployment", "mlflow", "prefect"):
        pid = _pid(state, name)
        if pid is not None:
            try:
                os.killpg(pid, signal.SIGTERM)
            except OSError:
                os.kill(pid, signal.SIGTERM)
            deadline = time.monotonic() + timeout
            while _alive(pid) and time.monotonic() < deadline:
                time.sleep(0.2)
            if _alive(pid):
                try:
                    os.killpg(pid, signal.SIGKILL)
                except OSError:
                    pass
            stopped.append(name)
        (state / f"{name}.pid").unlink(missing_ok=True)
    return stopped


def status(state: Path) -> dict[str, int | None]:
    return {name: _pid(state, name) for name in ("prefect", "mlflow", "deployment")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flows.services", description=__doc__)
    parser.add_argument("action", choices=["up", "down", "status"])
    parser.add_argument("--state", type=Path, default=Path(".state/serve"))
    parser.add_argument("--prefect-port", type=int, default=4200)
    parser.add_argument("--mlflow-port", type=int, default=5000)
    args = parser.parse_args(argv)
    if args.action == "up":
        info = up(args.state, Ports(args.prefect_port, args.mlflow_port))
        print(f"Prefect UI:  http://127.0.0.1:{args.prefect_port}")
        print(f"MLflow UI:   {info['MLFLOW_TRACKING_URI']}")
        print("Deployment csdw/full-pipeline is being served. Run it with:")
        print(f"  source {args.state}/env.sh && prefect deployment run csdw/full-pipeline --watch")
        print(f"Logs and PIDs: {args.state}/   Stop with: make down")
    elif args.action == "down":
        stopped = down(args.state)
        print("stopped: " + (", ".join(stopped) if stopped else "nothing was running"))
    else:
        print(json.dumps(status(args.state), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
