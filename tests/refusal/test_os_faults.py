"""Issue 11 item 9 (OS errors): a read-only or full file system under ``--out``.

Each case mounts a private tmpfs in a user+mount namespace (``unshare``), so it
needs neither root nor a real full disk; where namespaces are unavailable the
cases are skipped (the reason is printed). Checks as in the corpus: exit 2, no
traceback, the output named, the output area byte-identical.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from refusal_support import CSDW, Base

HERE = Path(__file__).parent


def _unshare_works() -> str | None:
    if shutil.which("unshare") is None:
        return "unshare is not installed"
    r = subprocess.run(
        ["unshare", "--user", "--map-root-user", "--mount", "true"], capture_output=True, text=True
    )
    return None if r.returncode == 0 else f"user namespaces unavailable: {r.stderr.strip()}"


def _train(base: Base, out):
    return [
        "train", base.ds, "--weights", base.weights, "--labels", base.labels, "--setting",
        "csdw", "--out", out, "--config", base.train_cfg, "--steps", "2",
    ]  # fmt: skip


# name -> (mode, command builder (base, area) -> argv, prefill (base) -> {rel: src}, slow, fix)
OS_CASES = {
    "score_read_only": ("ro", lambda b, a: ["score", b.ds, "--calibration", b.calibration, "--out", a / "w.parquet"], None, False, None),
    "calibrate_read_only": ("ro", lambda b, a: ["calibrate", b.ds, "--out", a / "c.json"], None, False, None),
    "score_overwrite_read_only": ("ro", lambda b, a: ["score", b.ds, "--calibration", b.calibration, "--out", a / "w.parquet", "--overwrite"], lambda b: {"w.parquet": b.weights}, False, None),
    "ingest_read_only": ("ro", lambda b, a: ["ingest", "lerobot", b.ds, "--out", a / "ds"], None, False, None),
    "train_read_only": ("ro", lambda b, a: _train(b, a / "run"), None, True, None),
    "score_disk_full": ("full", lambda b, a: ["score", b.ds, "--calibration", b.calibration, "--out", a / "w.parquet"], None, False, None),
    "calibrate_disk_full": ("full", lambda b, a: ["calibrate", b.ds, "--out", a / "c.json"], None, False, None),
    "score_overwrite_disk_full_keeps_old": ("full", lambda b, a: ["score", b.ds, "--calibration", b.calibration, "--out", a / "w.parquet", "--overwrite"], lambda b: {"w.parquet": b.weights}, False, None),
    "ingest_disk_full": ("full", lambda b, a: ["ingest", "lerobot", b.ds, "--out", a / "ds"], None, False, None),
    "train_disk_full": ("full", lambda b, a: _train(b, a / "run"), None, True, None),
}  # fmt: skip


def _params():
    out = []
    for name, (_, _, _, slow, _fix) in OS_CASES.items():
        marks = [pytest.mark.slow] if slow else []
        out.append(pytest.param(name, marks=marks))
    return out


@pytest.mark.parametrize("name", _params())
def test_os_error_is_a_clean_refusal(name, tmp_path, base):
    why = _unshare_works()
    if why:
        pytest.skip(why)
    mode, argv, prefill, _, _ = OS_CASES[name]
    area = tmp_path / "o"
    area.mkdir()
    spec = {
        "area": str(area),
        "size": "256k" if mode == "full" else "4m",
        "mode": mode,
        "prefill": {k: str(v) for k, v in (prefill(base) if prefill else {}).items()},
        "argv": [str(CSDW), *map(str, argv(base, area))],
    }
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    r = subprocess.run(
        ["unshare", "--user", "--map-root-user", "--mount", sys.executable,
         str(HERE / "ns_driver.py"), str(tmp_path / "spec.json")],
        capture_output=True, text=True, timeout=300, cwd=HERE,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    text = res["out"] + res["err"]
    assert res["rc"] == 2, text
    assert "Traceback" not in text, text
    flat = " ".join(text.split())
    reason = "read-only file system" if mode == "ro" else "no space left"
    assert reason in flat.lower() and str(area) in flat, text
    assert res["same"], f"the output area changed: {res.get('after')}"
