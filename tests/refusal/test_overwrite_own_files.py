"""--overwrite replaces a single-file output only when csdw made it (its content signature)."""

from __future__ import annotations

import hashlib

import pytest
from lerobot_builders import make_lerobot_dataset, tracking_episode
from PIL import Image

from csdw_core.cli.app import run_app
from csdw_core.io.atomic import made_by_csdw


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("own")
    root = make_lerobot_dataset(tmp / "ds", [tracking_episode(60, 3, seed=i) for i in range(2)])
    calib = tmp / "calibration.json"
    assert run_app(["calibrate", str(root), "--out", str(calib)]) == 0
    weights = tmp / "weights.parquet"
    assert run_app(["score", str(root), "--calibration", str(calib), "--out", str(weights)]) == 0
    return root, calib, weights


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_outputs_csdw_made_carry_its_signature(dataset, tmp_path):
    root, calib, weights = dataset
    png = tmp_path / "ep.png"
    args = ["plot-episode", str(root), "--weights", str(weights), "--episode", "0"]
    assert run_app([*args, "--out", str(png)]) == 0
    assert made_by_csdw(calib) and made_by_csdw(weights) and made_by_csdw(png)
    # and csdw replaces its own outputs with --overwrite
    assert run_app(["calibrate", str(root), "--out", str(calib), "--overwrite"]) == 0
    assert run_app([*args, "--out", str(png), "--overwrite"]) == 0


@pytest.mark.parametrize("name", ["notes.txt", "calibration.json", "figure.png", "data.parquet"])
def test_overwrite_refuses_a_file_csdw_did_not_make(dataset, tmp_path, name, capsys):
    root, calib, weights = dataset
    out = tmp_path / name
    if name.endswith(".png"):
        Image.new("RGB", (4, 4)).save(out)
    elif name.endswith(".parquet"):
        import pandas as pd

        pd.DataFrame({"a": [1, 2]}).to_parquet(out)
    else:
        out.write_text('{"someone": "else"}\n')
    before = _digest(out)
    if name.endswith(".png"):
        argv = ["plot-episode", str(root), "--weights", str(weights), "--episode", "0"]
    elif name.endswith(".parquet"):
        argv = ["score", str(root), "--calibration", str(calib)]
    else:
        argv = ["calibrate", str(root)]
    assert run_app([*argv, "--out", str(out), "--overwrite"]) == 2
    assert "not an output csdw made" in capsys.readouterr().err.replace("\n", " ")
    assert _digest(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]
