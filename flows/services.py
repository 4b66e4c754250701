"""Local servers for ``make serve`` / ``make down``: Prefect, MLflow, and the deployment.

``python -m flows.services up`` starts, all on 127.0.0.1:
- a Prefect server (sqlite) on port 4200, with API basic auth (a secret generated
  into ``<state>/env.sh``, mode 0600) and CORS limited to the UI's own origin,
- an MLflow server (sqlite + local artifact store, one worker, no job runner) on 5000,
  which refuses requests whose ``Host`` is not loopback (MLflow's own check),
- a process serving the ``csdw/full-pipeline`` deployment (``flow.serve``),
and waits until each answers. PID files and logs live under one state directory
(default ``.state/serve``). ``down`` stops them with SIGTERM (the servers ignore
SIGINT when started from a non-interactive shell), ``status`` reports them.

The process helpers here (spawn, PID files that remember the process start time,
health waits, listener ownership, stop with the whole process tree) are shared
with the team stack of :mod:`flows.team`.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import secrets
import shlex
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import psutil

from csdw_core.errors import CsdwError

HOST = "127.0.0.1"
AUTH_USER = "csdw"
"""User name of the Prefect API's basic auth (the password is generated per state dir)."""


class ServiceError(CsdwError):
    """A local server could not be started or stopped (port taken, crashed, unhealthy)."""


@dataclass(frozen=True)
class Ports:
    prefect: int = 4200
    mlflow: int = 5000


# --------------------------------------------------------------- secret files
def write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically with mode 0600 (never world-readable, even briefly)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def load_or_create_secrets(path: Path, names: Iterable[str]) -> dict[str, str]:
    """Secrets kept in ``path`` (JSON, 0600); any name missing is generated and saved."""
    data: dict[str, str] = {}
    if path.exists():
        if path.stat().st_mode & 0o077:
            raise ServiceError(
                "secrets file is readable by others; `chmod 600` it or delete it", file=path
            )
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ServiceError(f"not valid JSON ({exc})", file=path) from exc
        if not isinstance(data, dict) or not all(isinstance(v, str) for v in data.values()):
            raise ServiceError("expected an object of strings", file=path)
    missing = [n for n in names if not data.get(n)]
    for n in missing:
        data[n] = secrets.token_urlsafe(24)
    if missing or not path.exists():
        write_private(path, json.dumps(data, indent=2))
    return data


def write_env_sh(path: Path, values: Mapping[str, str]) -> None:
    """``export K=V`` lines (shell-quoted), mode 0600: ``source`` it to reach the servers."""
    write_private(path, "".join(f"export {k}={shlex.quote(v)}\n" for k, v in values.items()))


def basic_auth_header(auth_string: str) -> dict[str, str]:
    """The ``Authorization`` header Prefect's client sends for ``PREFECT_API_AUTH_STRING``."""
    return {"Authorization": "Basic " + base64.b64encode(auth_string.encode()).decode()}


RECORDER_SETTINGS = {
    "PREFECT_SERVER_SERVICES_TASK_RUN_RECORDER_BATCH_SIZE": "100",
    "PREFECT_SERVER_SERVICES_TASK_RUN_RECORDER_FLUSH_INTERVAL": "1",
}
"""The task-run recorder writes up to 100 task-run events per transaction, at least every
second (Prefect's default: each event in a transaction of its own, flushed every 5 s).
Prefect 3 clients report task-run states as events that this service writes to the
database; a flow of 50 trivial task runs cost the server 2.63 s of CPU one event per
transaction, 0.61 s batched, every task run recorded COMPLETED in both
(``python -m benchmarks task_recorder``, BENCHMARKS.md), CPU the stages would otherwise
have. The records are the same: the recorder's bulk path is Prefect's own."""


def prefect_server_env(port: int, auth_string: str) -> dict[str, str]:
    """Settings of a Prefect server this project starts: basic auth on, CORS only for its
    own UI, task-run events recorded in batches (:data:`RECORDER_SETTINGS`)."""
    return {
        **RECORDER_SETTINGS,
        "PREFECT_SERVER_API_HOST": HOST,
        "PREFECT_SERVER_API_PORT": str(port),
        "PREFECT_SERVER_API_AUTH_STRING": auth_string,
        "PREFECT_API_AUTH_STRING": auth_string,
        "PREFECT_SERVER_API_CORS_ALLOWED_ORIGINS": f"http://{HOST}:{port}",
        "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
        "PREFECT_API_URL": f"http://{HOST}:{port}/api",
    }


# ------------------------------------------------------------------ processes
def bin_path(name: str) -> str:
    """An executable of this virtual environment."""
    return str(Path(sys.executable).parent / name)


def spawn(
    state: Path,
    name: str,
    cmd: list[str],
    env: Mapping[str, str],
    *,
    user: str | None = None,
    cwd: str | Path | None = None,
) -> int:
    """Start ``cmd`` in its own session, log to ``<state>/<name>.log``, record its PID file."""
    fd = os.open(state / f"{name}.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
    with os.fdopen(fd, "ab") as log:
        proc = subprocess.Popen(
            cmd,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=dict(env),
            start_new_session=True,
            cwd=str(cwd or os.getcwd()),
            user=user,
        )
    record = {
        "pid": proc.pid,
        "create_time": psutil.Process(proc.pid).create_time(),
        "cmd": [str(c) for c in cmd],
    }
    (state / f"{name}.pid").write_text(json.dumps(record))
    return proc.pid


def alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def read_pid(state: Path, name: str) -> int | None:
    """PID of ``name`` if its PID file names a live process started when we started it."""
    f = state / f"{name}.pid"
    if not f.exists():
        return None
    text = f.read_text().strip()
    try:
        record = json.loads(text) if text.startswith("{") else {"pid": int(text or 0)}
        pid = int(record["pid"])
    except (ValueError, KeyError, TypeError):
        return None
    if not pid or not alive(pid):
        return None
    created = record.get("create_time")
    # psutil derives start times from the kernel's boot time, which some VMs and
    # containers report with jitter that grows with the clock's drift: 10 s, or
    # else the command line we started (a reused PID would run something else).
    try:
        if created is None or abs(psutil.Process(pid).create_time() - float(created)) <= 10.0:
            return pid
        return pid if _same_command(psutil.Process(pid).cmdline(), record.get("cmd")) else None
    except (psutil.Error, ValueError, TypeError):
        return None


def _same_command(live: list[str], started: object) -> bool:
    """True if ``live`` (a process's argv) runs the ``started`` command list.

    A console script's argv is ``[python, /path/script, args...]`` where we started
    ``[/path/script, args...]``: the arguments must match exactly and the program's
    name must appear in the live argv.
    """
    if not isinstance(started, list) or not started or not live:
        return False
    args = [str(a) for a in started[1:]]
    if args and live[-len(args) :] != args:
        return False
    program = Path(str(started[0])).name
    return any(Path(a).name == program for a in live[: len(live) - len(args)])


def process_tree(pid: int) -> list[psutil.Process]:
    """``pid`` and all its descendants that are alive now."""
    try:
        root = psutil.Process(pid)
        return [root, *root.children(recursive=True)]
    except psutil.Error:
        return []


def listening_ports(pid: int) -> set[int]:
    """TCP ports on which ``pid`` or a descendant listens."""
    ports: set[int] = set()
    for p in process_tree(pid):
        try:
            conns = p.net_connections(kind="tcp")
        except psutil.Error:
            continue
        ports |= {c.laddr.port for c in conns if c.status == psutil.CONN_LISTEN}
    return ports


def port_in_use(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((HOST, port))
        except OSError:
            return True
    return False


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def holder_of(port: int) -> str:
    """Who listens on ``port`` (``pid NNN (name)`` where the OS lets us see it)."""
    try:
        for c in psutil.net_connections(kind="tcp"):
            if c.laddr and c.laddr.port == port and c.status == psutil.CONN_LISTEN and c.pid:
                try:
                    return f"pid {c.pid} ({psutil.Process(c.pid).name()})"
                except psutil.Error:
                    return f"pid {c.pid}"
    except psutil.Error:
        pass
    return "another process"


def check_ports_free(ports: Mapping[str, int]) -> None:
    """Refuse to start when a port we are about to bind is taken, naming the port and holder."""
    clashes = [(n, p) for n, p in ports.items() if port_in_use(p)]
    if clashes:
        what = ", ".join(f"{n} port {p} is held by {holder_of(p)}" for n, p in clashes)
        raise ServiceError(
            f"cannot start: {what}. Stop that process or pick other ports "
            "(delete the state directory's ports.json to draw new random ones)."
        )


def wait_until(
    probe, timeout: float, name: str, state: Path, what: str, poll: float = 0.3
) -> float:
    """Call ``probe()`` until it returns true; fail early when ``name``'s process died."""
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        try:
            if probe():
                return time.monotonic() - start
        except Exception:
            pass
        if read_pid(state, name) is None:
            tail = _log_tail(state / f"{name}.log")
            raise ServiceError(
                f"{name} exited during start-up:\n{tail}", file=state / f"{name}.log"
            )
        time.sleep(poll)
    raise ServiceError(
        f"{name}: {what} not reached within {timeout:.0f}s", file=state / f"{name}.log"
    )


def http_ok(url: str, headers: Mapping[str, str] | None = None) -> bool:
    req = urllib.request.Request(url, headers=dict(headers or {}))
    with urllib.request.urlopen(req, timeout=2) as r:
        return r.status < 400


def _log_tail(path: Path, n: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


def stop(state: Path, name: str, sig: int = signal.SIGTERM, timeout: float = 30.0) -> bool:
    """Stop ``name`` and every descendant (signal, wait, then SIGKILL). True if it was running."""
    pid = read_pid(state, name)
    if pid is None:
        (state / f"{name}.pid").unlink(missing_ok=True)
        return False
    tree = process_tree(pid)
    for p in tree:
        try:
            p.send_signal(sig if p.pid == pid else signal.SIGTERM)
        except psutil.Error:
            pass
    _, left = psutil.wait_procs(tree, timeout=timeout)
    for p in left:
        try:
            p.kill()
        except psutil.Error:
            pass
    psutil.wait_procs(left, timeout=5)
    (state / f"{name}.pid").unlink(missing_ok=True)
    return True


# ------------------------------------------------------------ local Prefect API
LOCAL_API_STATE = Path(".state/prefect-api")
"""State directory of the local Prefect API of :func:`local_api` (PID, port, secret, DB)."""


def local_api(state: Path = LOCAL_API_STATE, timeout: float = 120.0) -> dict[str, str]:
    """A Prefect server in a process of its own for local flow runs, started once and reused.

    Prefect's ephemeral API starts (and migrates a fresh database) on every run, about
    15-20 s on a 2-core machine. This one is ``prefect server start`` on a random
    127.0.0.1 port with basic auth (secret in ``<state>/secrets.json``, 0600) and a
    sqlite database in ``<state>/home``; a later call finds it by its PID file and
    port and reuses it when it still answers. Stop it with :func:`local_api_down`
    (``python -m flows.services api-down``).

    Returns:
        The client settings: ``PREFECT_API_URL``, ``PREFECT_API_AUTH_STRING``.
    """
    state = state.resolve()
    state.mkdir(parents=True, exist_ok=True)
    os.chmod(state, 0o700)
    creds = load_or_create_secrets(state / "secrets.json", ["prefect_api_password"])
    auth = f"{AUTH_USER}:{creds['prefect_api_password']}"
    port_file = state / "port"
    pid = read_pid(state, "prefect")
    if pid is not None:
        try:
            port = int(port_file.read_text())
            if port in listening_ports(pid) and http_ok(f"http://{HOST}:{port}/api/ready"):
                return _local_api_env(port, auth)
        except (OSError, ValueError):
            pass
        stop(state, "prefect")  # ours but not answering: start afresh
    port = free_port()
    env = dict(
        os.environ,
        **prefect_server_env(port, auth),
        PREFECT_HOME=str(state / "home"),
        PYTHONUNBUFFERED="1",
    )
    port_file.write_text(str(port))
    spawn(
        state,
        "prefect",
        [bin_path("prefect"), "server", "start", "--host", HOST, "--port", str(port)],
        env,
    )
    wait_until(
        lambda: http_ok(f"http://{HOST}:{port}/api/ready"), timeout, "prefect", state, "/api/ready"
    )
    return _local_api_env(port, auth)


def _local_api_env(port: int, auth: str) -> dict[str, str]:
    return {"PREFECT_API_URL": f"http://{HOST}:{port}/api", "PREFECT_API_AUTH_STRING": auth}


def local_api_down(state: Path = LOCAL_API_STATE, timeout: float = 30.0) -> bool:
    """Stop the server of :func:`local_api` (True if it was running)."""
    return stop(state.resolve(), "prefect", timeout=timeout)


# ------------------------------------------------------------------ make serve
NAMES = ("deployment", "mlflow", "prefect")
"""Processes of ``make serve``, in stopping order."""


def _env(state: Path, ports: Ports, auth_string: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(prefect_server_env(ports.prefect, auth_string))
    env.update(
        PREFECT_HOME=str(state / "prefect"),
        MLFLOW_TRACKING_URI=f"http://{HOST}:{ports.mlflow}",
        MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false",
        PYTHONUNBUFFERED="1",
    )
    return env


def _deployment_registered(env: Mapping[str, str]) -> bool:
    url = env["PREFECT_API_URL"] + "/deployments/name/csdw/full-pipeline"
    return http_ok(url, basic_auth_header(env["PREFECT_API_AUTH_STRING"]))


def up(state: Path, ports: Ports = Ports(), timeout: float = 120.0) -> dict[str, str]:
    """Start the three processes (those not already running) and wait for them."""
    state = state.resolve()
    state.mkdir(parents=True, exist_ok=True)
    (state / "prefect").mkdir(exist_ok=True)
    creds = load_or_create_secrets(state / "secrets.json", ["prefect_api_password"])
    auth_string = f"{AUTH_USER}:{creds['prefect_api_password']}"
    env = _env(state, ports, auth_string)
    to_bind = {}
    if read_pid(state, "prefect") is None:
        to_bind["prefect"] = ports.prefect
    if read_pid(state, "mlflow") is None:
        to_bind["mlflow"] = ports.mlflow
    check_ports_free(to_bind)
    if "prefect" in to_bind:
        spawn(
            state,
            "prefect",
            [bin_path("prefect"), "server", "start", "--host", HOST, "--port", str(ports.prefect)],
            env,
        )
    if "mlflow" in to_bind:
        (state / "mlflow-artifacts").mkdir(exist_ok=True)
        spawn(
            state,
            "mlflow",
            [
                bin_path("mlflow"),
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
    wait_until(
        lambda: http_ok(f"http://{HOST}:{ports.prefect}/api/health"),
        timeout,
        "prefect",
        state,
        "/api/health",
    )
    wait_until(
        lambda: http_ok(f"http://{HOST}:{ports.mlflow}/health"), timeout, "mlflow", state, "/health"
    )
    if read_pid(state, "deployment") is None:
        spawn(state, "deployment", [sys.executable, "-m", "flows.serve"], env)
    wait_until(
        lambda: _deployment_registered(env),
        timeout,
        "deployment",
        state,
        "deployment csdw/full-pipeline registered",
    )
    info = {
        "PREFECT_API_URL": env["PREFECT_API_URL"],
        "PREFECT_API_AUTH_STRING": auth_string,
        "MLFLOW_TRACKING_URI": env["MLFLOW_TRACKING_URI"],
        "PREFECT_HOME": env["PREFECT_HOME"],
        "state": str(state),
    }
    write_private(state / "env.json", json.dumps(info, indent=2))
    write_env_sh(state / "env.sh", {k: v for k, v in info.items() if k != "state"})
    return info


def down(state: Path, timeout: float = 30.0) -> list[str]:
    """SIGTERM every process with a PID file (and its descendants), wait, then SIGKILL."""
    return [name for name in NAMES if stop(state, name, timeout=timeout)]


def status(state: Path) -> dict[str, int | None]:
    return {name: read_pid(state, name) for name in ("prefect", "mlflow", "deployment")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flows.services", description=__doc__)
    parser.add_argument("action", choices=["up", "down", "status", "api-down"])
    parser.add_argument("--state", type=Path, default=Path(".state/serve"))
    parser.add_argument("--prefect-port", type=int, default=4200)
    parser.add_argument("--mlflow-port", type=int, default=5000)
    args = parser.parse_args(argv)
    try:
        if args.action == "up":
            info = up(args.state, Ports(args.prefect_port, args.mlflow_port))
            print(f"Prefect UI:  http://127.0.0.1:{args.prefect_port}")
            print(f"  (log in with the password in PREFECT_API_AUTH_STRING of {args.state}/env.sh)")
            print(f"MLflow UI:   {info['MLFLOW_TRACKING_URI']}")
            print("Deployment csdw/full-pipeline is being served. Run it with:")
            print(
                f"  source {args.state}/env.sh && prefect deployment run csdw/full-pipeline --watch"
            )
            print(f"Logs and PIDs: {args.state}/   Stop with: make down")
        elif args.action == "api-down":
            print("local Prefect API " + ("stopped" if local_api_down() else "was not running"))
        elif args.action == "down":
            stopped = down(args.state)
            print("stopped: " + (", ".join(stopped) if stopped else "nothing was running"))
        else:
            print(json.dumps(status(args.state), indent=2))
    except ServiceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
