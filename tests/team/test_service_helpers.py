"""Process and secret helpers of flows.services (no servers started)."""

from __future__ import annotations

import json
import os
import socket
import stat

import pytest

from flows.services import (
    ServiceError,
    check_ports_free,
    load_or_create_secrets,
    read_pid,
    write_env_sh,
)


def test_a_taken_port_is_refused_naming_port_and_holder():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ServiceError) as info:
            check_ports_free({"prefect": port})
    msg = str(info.value)
    assert f"prefect port {port}" in msg
    assert f"pid {os.getpid()}" in msg or "another process" in msg


def test_secrets_are_generated_once_private_and_reused(tmp_path):
    path = tmp_path / "secrets.json"
    first = load_or_create_secrets(path, ["a", "b"])
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert len(first["a"]) >= 24 and first["a"] != first["b"]
    assert load_or_create_secrets(path, ["a", "b"]) == first
    more = load_or_create_secrets(path, ["a", "c"])
    assert more["a"] == first["a"] and more["c"]
    path.chmod(0o644)
    with pytest.raises(ServiceError, match="readable by others"):
        load_or_create_secrets(path, ["a"])


def test_env_sh_is_private_and_shell_quoted(tmp_path):
    path = tmp_path / "env.sh"
    write_env_sh(path, {"A": "x y", "B": "it's"})
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert path.read_text() == "export A='x y'\nexport B='it'\"'\"'s'\n"


def test_a_pid_file_of_a_reused_pid_is_not_ours(tmp_path):
    (tmp_path / "me.pid").write_text(json.dumps({"pid": os.getpid(), "create_time": 1.0}))
    assert read_pid(tmp_path, "me") is None
    import psutil

    created = psutil.Process().create_time()
    (tmp_path / "me.pid").write_text(json.dumps({"pid": os.getpid(), "create_time": created}))
    assert read_pid(tmp_path, "me") == os.getpid()
    assert read_pid(tmp_path, "absent") is None


def test_a_drifted_start_time_is_ours_only_when_the_command_line_matches(tmp_path):
    import subprocess
    import sys

    # a console script's argv is [python, script, args...]; we record [script, args...]
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        started = [sys.executable, "-c", "import time; time.sleep(30)"]
        record = {"pid": proc.pid, "create_time": 1.0, "cmd": started}
        (tmp_path / "srv.pid").write_text(json.dumps(record))
        assert read_pid(tmp_path, "srv") == proc.pid  # clock drift: same command
        record["cmd"] = [sys.executable, "-c", "something else"]
        (tmp_path / "srv.pid").write_text(json.dumps(record))
        assert read_pid(tmp_path, "srv") is None  # a reused PID runs another command
    finally:
        proc.kill()
        proc.wait()


def test_the_servers_settings_are_prefect_settings_and_reach_the_recorder(monkeypatch):
    """Every server this project starts gets :data:`RECORDER_SETTINGS`; Prefect ignores an
    environment variable it does not know, so each one must parse into its setting."""
    from prefect.settings import Settings

    from flows.services import RECORDER_SETTINGS, prefect_server_env

    env = prefect_server_env(4200, "csdw:secret")
    assert RECORDER_SETTINGS.items() <= env.items()
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    recorder = Settings().server.services.task_run_recorder
    assert recorder.batch_size == int(
        RECORDER_SETTINGS["PREFECT_SERVER_SERVICES_TASK_RUN_RECORDER_BATCH_SIZE"]
    )
    assert recorder.batch_size > 1
    assert recorder.flush_interval == float(
        RECORDER_SETTINGS["PREFECT_SERVER_SERVICES_TASK_RUN_RECORDER_FLUSH_INTERVAL"]
    )
    assert recorder.enabled


def test_importing_flows_turns_prefect_and_mlflow_client_telemetry_off():
    """Outside CI both clients report usage by default; the package switches them off
    before either is imported, unless the user set the variables themselves."""
    import subprocess
    import sys

    code = (
        "import os, flows\n"
        "from prefect._internal.analytics import is_telemetry_enabled\n"
        "from mlflow.telemetry.utils import is_telemetry_disabled\n"
        "print(os.environ['DO_NOT_TRACK'], is_telemetry_enabled(), is_telemetry_disabled())\n"
    )
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("CI", "DO_NOT_TRACK", "MLFLOW_DISABLE_TELEMETRY")
        and not k.startswith("PYTEST")
    }
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["true", "False", "True"]
    env["DO_NOT_TRACK"] = "0"  # the user's own choice is kept
    out = subprocess.run(
        [sys.executable, "-c", "import os, flows; print(os.environ['DO_NOT_TRACK'])"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "0"
