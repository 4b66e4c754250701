"""Fault injection: ``kill -9`` at renames of score, train and a directory overwrite.

Afterwards the output is absent or complete, the next run leaves no staging
debris, and its result equals a clean run (byte-equal files).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from refusal_support import ENV, Base, csdw, tree

HERE = Path(__file__).parent


def killed(name: str, when: str, nth: int, *args, exchange: bool = True, signal=None):
    cmd = [sys.executable, str(HERE / "fault_driver.py"), name, when, str(nth)]
    cmd += ["1" if exchange else "0", "--", *map(str, args)]
    env = ENV | ({"CSDW_FAULT_SIGNAL": signal} if signal else {})
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    return r if signal else r.returncode


def debris(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if ".csdw-" in p.name and p.name.endswith(".tmp"))


@pytest.mark.parametrize("when", ["before", "after"])
def test_score_killed_at_its_rename(when, tmp_path, base: Base):
    out = tmp_path / "weights.parquet"
    argv = ["score", base.ds, "--calibration", base.calibration, "--out", out]
    assert killed("weights.parquet", when, 1, *argv) == -9
    if when == "before":
        assert not out.exists() and debris(tmp_path)  # absent; the staging of the dead writer
    else:
        assert out.read_bytes() == base.weights.read_bytes()  # complete
    r = csdw(*argv, "--overwrite") if out.exists() else csdw(*argv)
    assert r.returncode == 0, r.stderr
    assert debris(tmp_path) == []
    assert out.read_bytes() == base.weights.read_bytes()  # equals the clean run


@pytest.mark.parametrize("sig,code", [("int", 130), ("term", 143)])
def test_interrupt_before_the_rename_writes_nothing_and_says_so(sig, code, tmp_path, base):
    """Ctrl-C (or SIGTERM) while the output is staged: exit 130 (143), a true message."""
    (tmp_path / "o").mkdir()
    out = tmp_path / "o" / "weights.parquet"
    argv = ["score", base.ds, "--calibration", base.calibration, "--out", out]
    r = killed("weights.parquet", "before", 1, *argv, signal=sig)
    assert r.returncode == code, r.stderr
    assert "nothing written" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert list((tmp_path / "o").iterdir()) == []  # and it is true: no output, no staging


@pytest.mark.slow
def test_interrupted_training_names_the_resumable_run(tmp_path, base, clean_run):
    out = tmp_path / "run"
    r = killed("step_0000004", "before", 1, *_train(base, out), signal="int")
    assert r.returncode == 130, r.stderr
    text = " ".join(r.stderr.split())
    assert "interrupted" in text and "step_0000002" in text and "Traceback" not in text, text
    r = csdw(*_train(base, out))  # resumes
    assert r.returncode == 0 and "resumed from step 2" in " ".join(r.stdout.split()), r.stdout
    _same_run(out, clean_run)


def _train(base: Base, out, steps=4):
    return [
        "train", base.ds, "--weights", base.weights, "--calibration", base.calibration,
        "--setting", "csdw", "--out", out, "--config", base.train_cfg, "--steps", str(steps),
    ]  # fmt: skip


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory, base):
    out = tmp_path_factory.mktemp("clean") / "run"
    r = csdw(*_train(base, out))
    assert r.returncode == 0, r.stderr
    return out


def _same_run(a: Path, b: Path) -> None:
    for rel in ("policy/model.safetensors", "labels.parquet", ".csdw-output.json"):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    # losses of a resumed run are read back from CSV: equal values, not always equal text
    pd.testing.assert_frame_equal(
        pd.read_csv(a / "losses.csv"), pd.read_csv(b / "losses.csv"), rtol=1e-9
    )
    ka = json.loads((a / "train_config.json").read_text())["resume_key"]
    kb = json.loads((b / "train_config.json").read_text())["resume_key"]
    assert ka == kb


@pytest.mark.slow
@pytest.mark.parametrize(
    "point",
    [
        ("run", "before", 1),  # the run directory is being published: nothing there yet
        ("step_0000002", "after", 1),  # first checkpoint in place
        ("step_0000004", "before", 1),  # second checkpoint staged, not renamed
        ("policy", "after", 1),  # final policy in place, no train_result.json yet
    ],
    ids=lambda p: f"{p[1]}-{p[0]}",
)
def test_train_killed_then_rerun_equals_clean(point, tmp_path, base, clean_run):
    out = tmp_path / "run"
    assert killed(*point, *_train(base, out)) == -9
    assert not out.exists() or (out / "train_config.json").is_file()  # absent or a valid run
    r = csdw(*_train(base, out))
    assert r.returncode == 0, r.stderr
    assert debris(tmp_path) == [] and debris(out / "checkpoints") == []
    _same_run(out, clean_run)


@pytest.mark.slow
@pytest.mark.parametrize("exchange", [True, False], ids=["exchange", "two-renames"])
def test_overwrite_killed_in_its_rename_window(exchange, tmp_path, base, clean_run):
    out = tmp_path / "run"
    shutil.copytree(clean_run, out)
    old = tree(out)
    when = "after" if exchange else "between"
    assert killed("run", when, 1, *_train(base, out), "--overwrite", exchange=exchange) == -9
    if exchange:
        assert json.loads((out / "train_config.json").read_text())  # the new run, complete
    else:
        assert not out.exists()  # between the two renames: the old run waits in the staging
    r = csdw(*_train(base, out))  # the next run repairs (puts the old run back) or resumes
    assert r.returncode == 0, r.stderr
    assert debris(tmp_path) == []
    if not exchange:
        assert tree(out) == old  # the old run is back, untouched
    _same_run(out, clean_run)
