"""Through the CLI: a log with no active channel is refused (exit 2, nothing written; issue 10 item 3)."""

from __future__ import annotations

import json

import numpy as np
from lerobot_builders import make_lerobot_dataset, tracking_episode

from csdw_core.cli import run_app


def _run(argv, capsys):
    rc = run_app([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, " ".join(out.err.split())


def test_all_zero_log_is_refused_by_calibrate_and_its_calibration_by_score(tmp_path, capsys):
    zeros = [
        {"action": np.zeros((40, 2)), "observation.state": np.zeros((40, 2))} for _ in range(3)
    ]
    root = make_lerobot_dataset(tmp_path / "zeros", zeros, version="v2.1")
    out = tmp_path / "out"
    out.mkdir()
    rc, err = _run(["calibrate", root, "--out", out / "calibration.json"], capsys)
    assert rc == 2
    assert "no paired channel is active" in err and "joint_0: constant command" in err
    assert list(out.iterdir()) == []
    # a calibration file claiming no active channel (hand-made) is refused by score
    good = make_lerobot_dataset(
        tmp_path / "good", [tracking_episode(60, 2, seed=i) for i in range(3)], version="v2.1"
    )
    rc, err = _run(["calibrate", good, "--out", out / "c.json"], capsys)
    assert rc == 0, err
    data = json.loads((out / "c.json").read_text())
    for c in data["channels"]:
        c.update(active=False, inactive_reason="constant command")
    data["inactive"] = [c["name"] for c in data["channels"]]
    data["inactive_reasons"] = {}
    (out / "c.json").write_text(json.dumps(data))
    rc, err = _run(
        ["score", good, "--calibration", out / "c.json", "--out", out / "w.parquet"], capsys
    )
    assert rc == 2 and "no channel is active" in err
    assert not (out / "w.parquet").exists()
