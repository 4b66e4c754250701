"""CLI start-up: ``csdw --help``, an argument error and ``csdw calibrate`` on a small v3.0 dataset.

Each command runs as a fresh process (the console script's entry point,
``csdw_core.cli.main``), wall time median of ``repeats``, against ``python -c pass``
in the same run; CPU time (user + sys of the child) is recorded too, as wall
time on a shared machine includes waiting for a core. Targets (issue 10): argument errors under 1 s, calibrate on a
4-episode v3.0 dataset under 2 s on two cores. ``python -X importtime`` of the
calibrate command gives the top import costs.
"""

from __future__ import annotations

import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_TESTS = Path(__file__).resolve().parents[1] / "tests"
if str(_TESTS) not in sys.path:
    sys.path.insert(0, str(_TESTS))

_ENTRY = "from csdw_core.cli import main; main()"


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(args: list[str], env: dict[str, str]) -> tuple[float, float, int]:
    """Wall and CPU (user + sys) seconds of one child process, and its exit code."""
    c0, t0 = _cpu(), time.perf_counter()
    proc = subprocess.run(args, capture_output=True, env=env, check=False)
    return time.perf_counter() - t0, _cpu() - c0, proc.returncode


def _timed(args: list[str], env: dict[str, str], repeats: int) -> dict:
    runs = [_run(args, env) for _ in range(repeats)]
    return {
        "median_wall_s": round(statistics.median(r[0] for r in runs), 3),
        "median_cpu_s": round(statistics.median(r[1] for r in runs), 3),
        "exit": runs[0][2],
    }


def _import_top(args: list[str], env: dict[str, str], n: int = 8) -> list[tuple[str, float]]:
    """Top ``n`` imports by cumulative time (s) of a command, from ``-X importtime``."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", *args], capture_output=True, text=True, env=env
    )
    rows = []
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, cum, name = (x.strip() for x in line.removeprefix("import time:").split("|"))
        if cum.isdigit() and not name.startswith(" ") and "." not in name.strip():
            rows.append((name.strip(), int(cum) / 1e6))
    return sorted(rows, key=lambda r: -r[1])[:n]


def main(quick: bool = False) -> dict:
    from lerobot_builders import make_lerobot_dataset, tracking_episode

    repeats = 1 if quick else 3
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MPLBACKEND": "Agg"}
    tmp = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        ds = make_lerobot_dataset(
            tmp / "ds", [tracking_episode(300, 14, seed=i) for i in range(4)], fps=30
        )
        py = [sys.executable]
        cli = [sys.executable, "-c", _ENTRY]
        cal = [*cli, "calibrate", str(ds), "--out", str(tmp / "calibration.json"), "--overwrite"]
        cases = {
            "python -c pass": [*py, "-c", "pass"],
            "csdw --help": [*cli, "--help"],
            "csdw calibrate (no arguments: usage error)": [*cli, "calibrate"],
            "csdw calibrate missing-dataset --out x (exit 2)": [
                *cli,
                "calibrate",
                str(tmp / "missing"),
                "--out",
                str(tmp / "x.json"),
            ],
            "csdw calibrate, 4 episodes x 300 frames x 14 channels, v3.0": cal,
        }
        out = {name: _timed(args, env, repeats) for name, args in cases.items()}
        out["import_top_calibrate_s"] = _import_top(["-c", _ENTRY, *cal[3:]], env)
        out["import_top_help_s"] = _import_top(["-c", _ENTRY, "--help"], env)
        base = out["python -c pass"]["median_wall_s"]
        for name in cases:
            out[name]["wall_over_python_s"] = round(out[name]["median_wall_s"] - base, 3)
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
