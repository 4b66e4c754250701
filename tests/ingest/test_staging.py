"""Issue 11, item 4: no staging debris after kills, the real OS error, an atomic --overwrite."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ingest_helpers import FPS, lag_map, lag_streams
from synth import teleop_streams, write_synthetic_mcap

from csdw_core.errors import IngestError, OutputExistsError
from csdw_core.ingest import ingest_mcap
from csdw_core.ingest import staging as S
from csdw_core.io import atomic


def _log(tmp_path: Path) -> Path:
    return write_synthetic_mcap(tmp_path / "ep.mcap", lag_streams(n=60))


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from synth import teleop_topic_map
from csdw_core.ingest import TopicMap, ingest_mcap
ingest_mcap({logs!r}, TopicMap.model_validate(teleop_topic_map()), {out!r}, 30, progress=False)
"""


def _start_ingest(tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(10):
        write_synthetic_mcap(logs / f"ep{i}.mcap", teleop_streams(8.0, seed=i))
    out = tmp_path / "ds"
    code = _SCRIPT.format(tests=str(Path(__file__).parents[1]), logs=[str(logs)], out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        dirs = S.staging_dirs(out)
        # lerobot's create() has written meta/info.json: the episodes are being written
        if dirs and any((d / "ds" / "meta" / "info.json").exists() for d in dirs):
            return proc, out
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"ingest never got to writing: {proc.stderr.read() if proc.stderr else ''}")


def test_sigkill_debris_is_removed_by_the_next_run(tmp_path):
    proc, out = _start_ingest(tmp_path)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert S.staging_dirs(out) and not out.exists()  # what a kill leaves
    ingest_mcap([_log(tmp_path)], lag_map(), out, FPS, progress=False)
    assert S.staging_dirs(out) == []
    assert (out / "meta" / "csdw_ingest.json").is_file()


def test_sigterm_removes_its_own_staging(tmp_path):
    proc, out = _start_ingest(tmp_path)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert S.staging_dirs(out) == [] and not out.exists()


def test_enospc_is_reported_not_buried_under_lerobots_cleanup(tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    def full(self, *a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "x.parquet"))

    def broken_cleanup(self, *a, **k):
        raise KeyError("size")

    monkeypatch.setattr(LeRobotDataset, "save_episode", full)
    monkeypatch.setattr(LeRobotDataset, "clear_episode_buffer", broken_cleanup)
    out = tmp_path / "ds"
    with pytest.raises(IngestError, match="No space left on device") as err:
        ingest_mcap([_log(tmp_path)], lag_map(), out, FPS, progress=False)
    assert err.value.file == str(out)
    assert not out.exists() and S.staging_dirs(out) == []


def test_overwrite_swaps_atomically_and_never_renames_the_old_output_away(tmp_path, monkeypatch):
    out = tmp_path / "ds"
    ingest_mcap([_log(tmp_path)], lag_map(), out, FPS, progress=False)
    real_replace = os.replace

    def guarded(src, dst):
        if Path(src) == out:
            raise AssertionError("the old output was renamed away: --out would be missing")
        return real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", guarded)
    other = write_synthetic_mcap(tmp_path / "other.mcap", lag_streams(n=90, seed=5))
    ingest_mcap([other], lag_map(), out, FPS, overwrite=True, progress=False)
    meta = json.loads((out / "meta" / "csdw_ingest.json").read_text())
    assert [s["name"] for s in meta["sources"]] == ["other.mcap"]
    assert S.staging_dirs(out) == []


def test_dataset_stranded_between_two_renames_is_put_back(tmp_path):
    out = tmp_path / "ds"
    ingest_mcap([_log(tmp_path)], lag_map(), out, FPS, progress=False)
    before = _tree(out)
    # a staging directory named by a writer of this host that has died
    staging = tmp_path / (
        atomic._staging_prefix(out).replace(f"-{os.getpid()}-", f"-{_dead_pid()}-") + "abc.tmp"
    )
    staging.mkdir()
    os.replace(out, staging / "ds.old")  # the fallback path was killed here
    removed, unknown = S.clean_stale(out)
    assert removed == [staging] and unknown == []
    assert _tree(out) == before


def test_unowned_debris_is_reported_and_left(tmp_path, capsys):
    out = tmp_path / "ds"
    old = tmp_path / ".ds.zzz.tmp"
    old.mkdir()
    ingest_mcap([_log(tmp_path)], lag_map(), out, FPS, progress=False)
    assert old.is_dir()
    assert str(old) in capsys.readouterr().err


def test_overwrite_refuses_a_directory_ingest_did_not_make(tmp_path):
    out = tmp_path / "precious"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputExistsError, match="is not a csdw lerobot-dataset output"):
        ingest_mcap([_log(tmp_path)], lag_map(), out, FPS, overwrite=True, progress=False)
    assert _tree(out) == {"notes.txt": b"mine"}
    assert S.staging_dirs(out) == []
