"""Start-up cost of the CLI with and without compiled bytecode (issue 16).

A 4-episode LeRobot v3.0 dataset (300 frames x 14 channels, lerobot's writer)
is calibrated by the console script, and the same run times ``python -c pass``
(the floor) and ``csdw --help``. Each command runs with the venv's bytecode
cache (what ``make setup`` now compiles: ``uv sync --compile-bytecode``) and
without one (``PYTHONPYCACHEPREFIX`` pointed at an empty directory with
``PYTHONDONTWRITEBYTECODE=1``, so every module is compiled from source, as in a
venv installed without bytecode). Median of 3 wall times each, and the median
CPU time (user + system of the child) of the cached runs, the steadier figure on
a shared machine; the top cumulative import costs of ``csdw calibrate`` come from
``python -X importtime``, which also says whether scipy.ndimage or numba (neither
needed at this size since issue 16) was imported.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
BEFORE_COMMIT = "03b2346"
"""``csdw_core`` before issue 16's scoring changes (scipy.ndimage imported, no numba)."""


def vs_commit(root: Path, tmp: Path, env: dict[str, str], repeats: int = 5) -> dict:
    """``csdw calibrate`` on ``root``: this tree vs ``csdw_core`` of :data:`BEFORE_COMMIT`.

    The old package is ``git archive``-d into ``tmp`` and put first on ``PYTHONPATH``
    (same venv, same interpreter); both run ``repeats`` times, interleaved, after one
    warm-up run each (bytecode written). Skipped without git history.
    """
    old = tmp / "before"
    old.mkdir()
    try:
        archive = subprocess.run(
            ["git", "archive", BEFORE_COMMIT, "csdw_core"], cwd=ROOT, capture_output=True
        )
        if archive.returncode != 0:
            return {"skipped": "no git history"}
        subprocess.run(["tar", "-x", "-C", str(old)], input=archive.stdout, check=True)
    except OSError:
        return {"skipped": "no git"}
    code = "import sys; from csdw_core.cli import main; main(sys.argv[1:])"
    cmd = [sys.executable, "-c", code, "calibrate", str(root), "--out", str(tmp / "vs.json")]
    cmd.append("--overwrite")
    envs = {
        f"before_{BEFORE_COMMIT}": {**env, "PYTHONPATH": str(old)},
        "this_tree": {k: v for k, v in env.items() if k != "PYTHONPATH"},
    }
    for e in envs.values():
        _run(cmd, e)
    runs: dict[str, list[tuple[float, float]]] = {k: [] for k in envs}
    for _ in range(repeats):
        for name, e in envs.items():
            runs[name].append(_run(cmd, e))
    out: dict = {"repeats": f"median of {repeats}, interleaved"}
    for name, r in runs.items():
        out[name] = {
            "wall_s": round(statistics.median(w for w, _ in r), 2),
            "cpu_s": round(statistics.median(c for _, c in r), 3),
        }
    before, now = out[f"before_{BEFORE_COMMIT}"]["cpu_s"], out["this_tree"]["cpu_s"]
    out["cpu_this_over_before"] = round(now / before, 3)
    return out


def _run(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall and CPU seconds (user + system of the child) of one run of ``cmd``."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _wall(cmd: list[str], env: dict[str, str]) -> float:
    return _run(cmd, env)[0]


def _import_top(cmd: list[str], env: dict[str, str], top: int = 6) -> dict:
    run = subprocess.run(
        [sys.executable, "-X", "importtime", *cmd], env=env, capture_output=True, text=True
    )
    rows, names = [], set()
    for line in run.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \|(\s*)(\S+)", line)
        if m:
            names.add(m.group(4))
        if m and len(m.group(3)) <= 2:  # top-level imports only
            rows.append((int(m.group(2)) / 1e6, m.group(4)))
    return {
        "top_s": [[name, round(s, 2)] for s, name in sorted(rows, reverse=True)[:top]],
        "imports_scipy_ndimage": "scipy.ndimage" in names,
        "imports_numba": "numba" in names,
    }


def main(quick: bool = False) -> dict:
    sys.path.insert(0, str(ROOT / "tests"))
    from lerobot_builders import make_lerobot_dataset, tracking_episode

    repeats = 1 if quick else 3
    tmp = Path(tempfile.mkdtemp(prefix="csdw_bench_startup_"))
    try:
        eps = [tracking_episode(300, 14, seed=i) for i in range(4)]
        root = make_lerobot_dataset(tmp / "ds", eps, fps=30)
        csdw = str(BIN / "csdw")
        base = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        base.update(HF_HUB_OFFLINE="1", MPLBACKEND="Agg")
        empty = tmp / "no_pycache"
        uncached = {**base, "PYTHONPYCACHEPREFIX": str(empty), "PYTHONDONTWRITEBYTECODE": "1"}
        cal = tmp / "cal.json"
        commands = {
            "python -c pass": [sys.executable, "-c", "pass"],
            "csdw --help": [csdw, "--help"],
            "csdw calibrate (4 episodes, v3.0)": [
                csdw,
                "calibrate",
                str(root),
                "--out",
                str(cal),
                "--overwrite",
            ],
        }
        out: dict = {"repeats": f"median of {repeats}", "commands": {}}
        for name, cmd in commands.items():
            row = {}
            for label, env in (("bytecode_cached", base), ("no_bytecode", uncached)):
                empty.mkdir(exist_ok=True)
                row[label + "_s"] = round(
                    statistics.median(_wall(cmd, env) for _ in range(repeats)), 2
                )
            row["uncached_over_cached"] = round(row["no_bytecode_s"] / row["bytecode_cached_s"], 2)
            cpu = statistics.median(_run(cmd, base)[1] for _ in range(repeats))
            row["bytecode_cached_cpu_s"] = round(cpu, 2)
            out["commands"][name] = row
        floor = out["commands"]["python -c pass"]["bytecode_cached_s"]
        calib = out["commands"]["csdw calibrate (4 episodes, v3.0)"]["bytecode_cached_s"]
        out["calibrate_over_python_pass"] = round(calib / floor, 1)
        out["calibrate_vs_before"] = vs_commit(root, tmp, base, repeats=max(repeats, 5))
        out["load_average"] = [round(x, 1) for x in os.getloadavg()]
        out["calibrate_imports"] = _import_top(
            [
                "-c",
                "import sys; from csdw_core.cli import main; main(sys.argv[1:])",
                "calibrate",
                str(root),
                "--out",
                str(cal),
                "--overwrite",
            ],
            base,
        )
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    print(json.dumps(main(quick="--quick" in sys.argv), indent=2))
