"""Helpers and inputs of the refusal corpus, built by the tests (nothing downloaded).

``base`` holds a tiny v2.1 dataset (4 episodes x 60 frames, 3 channels), its
calibration, weights and labels made by the real console script, and a finished
two-step training run made with ``--calibration`` (labels built by ``csdw train``).
Cases copy what they damage into their own ``tmp_path``; ``base`` is never changed.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from lerobot_builders import make_lerobot_dataset, tracking_episode

CSDW = Path(sys.executable).parent / "csdw"
"""The real console script of this environment."""

ENV = {
    **os.environ,
    "HF_HUB_OFFLINE": "1",
    "MPLBACKEND": "Agg",
    "MUJOCO_GL": "egl",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "COLUMNS": "200",
}
TRAIN_CFG = (
    "batch_size: 8\ncheckpoint_every: 2\nlog_every: 1\nwarmup_steps: 1\nnum_threads: 1\n"
    "policy:\n  chunk_size: 4\n  n_action_steps: 2\n  hidden_dim: 16\n"
)


def csdw(*args, timeout: float = 120, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``csdw args...`` in a subprocess; text output."""
    return subprocess.run(
        [str(CSDW), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env or ENV,
        stdin=subprocess.DEVNULL,
    )


def tree(path: Path) -> dict[str, str]:
    """Relative path -> sha256 (or ``<dir>``/``<link>``) of everything under ``path``, hidden included."""
    path = Path(path)
    if not path.exists():
        return {}
    if path.is_file():
        return {path.name: hashlib.sha256(path.read_bytes()).hexdigest()}
    out = {}
    for p in sorted(path.rglob("*")):
        rel = str(p.relative_to(path))
        if p.is_symlink():
            out[rel] = "<link>"
        elif p.is_dir():
            out[rel] = "<dir>"
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def episodes(num: int = 4, frames: int = 60, channels: int = 3) -> list[dict]:
    eps = [tracking_episode(frames, channels, seed=i, lag=2) for i in range(num)]
    for e in eps:
        e["observation.environment_state"] = e["observation.state"][:, :2] * 1.0
    return eps


@dataclass(frozen=True)
class Base:
    root: Path
    ds: Path
    calibration: Path
    weights: Path
    labels: Path
    train_cfg: Path
    run: Path
    """A finished run: ``train ds --weights --calibration --setting csdw --steps 2``."""


def _ok(r: subprocess.CompletedProcess) -> None:
    assert r.returncode == 0, r.stdout + r.stderr


def build_base(root: Path) -> Base:
    ds = make_lerobot_dataset(root / "ds", episodes(), fps=30, version="v2.1")
    calib, weights, labels = root / "calibration.json", root / "weights.parquet", root / "labels"
    _ok(csdw("calibrate", ds, "--out", calib))
    _ok(csdw("score", ds, "--calibration", calib, "--out", weights))
    cfg = root / "train.yaml"
    cfg.write_text(TRAIN_CFG)
    run = root / "run"
    _ok(
        csdw(
            "train", ds, "--weights", weights, "--calibration", calib, "--setting", "csdw",
            "--out", run, "--config", cfg, "--steps", "2",
        )
    )  # fmt: skip
    labels = root / "labels.parquet"
    shutil.copy(run / "labels.parquet", labels)
    return Base(root, ds, calib, weights, labels, cfg, run)


def build_v30(root: Path) -> Path:
    """A tiny v3.0 dataset (lerobot's writer: about 11 s of imports, so only slow cases use it)."""
    return make_lerobot_dataset(root / "ds", episodes(num=2, frames=40), fps=30, version="v3.0")
