"""`csdw calibrate | score | plot-episode`: end to end, bad input, --help, --version."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot_builders import make_lerobot_dataset, tracking_episode

from csdw_core.cli import run_app
from csdw_core.io.calibration_io import load_calibration
from csdw_core.io.weights_io import WEIGHTS_COLUMNS, read_weights

NAMES = ["left_shoulder", "left_elbow", "left_gripper", "right_shoulder"]
CSDW = Path(sys.executable).parent / "csdw"


def _wall_episodes(num=5, frames=80):
    """Tracking episodes; in episode 1 the left_shoulder command is held against a wall."""
    eps = [tracking_episode(frames, len(NAMES), seed=i, lag=2) for i in range(num)]
    s = eps[1]["observation.state"]
    s[30:60, 0] = s[30, 0]
    eps[1]["action"][30:60, 0] = s[30, 0] + 0.25
    return eps


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("cli") / "ds"
    names = {"action": {"motors": NAMES}, "observation.state": [NAMES]}
    return make_lerobot_dataset(root, _wall_episodes(), fps=30, names=names)


def _run(argv: list[str], capsys) -> tuple[int, str, str]:
    rc = run_app([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.slow
def test_calibrate_score_plot_end_to_end(dataset, tmp_path, capsys):
    calib_path = tmp_path / "calibration.json"
    weights = tmp_path / "weights.parquet"
    fig = tmp_path / "fig.png"
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("gamma: 2.0\nhybrid_percentile: 70\n")

    rc, _, err = _run(
        ["calibrate", dataset, "--out", calib_path, "--episodes", "0-3", "--config", cfg], capsys
    )
    assert rc == 0, err
    calib = load_calibration(calib_path)
    assert calib.names == NAMES
    assert calib.episodes == [0, 1, 2, 3]
    assert [c.gripper for c in calib.channels] == [False, False, True, False]
    assert "calibrate" in err  # the progress bar is drawn on stderr

    rc, _, err = _run(
        ["score", dataset, "--calibration", calib_path, "--out", weights, "--config", cfg], capsys
    )
    assert rc == 0, err
    table, meta = read_weights(weights)
    assert list(pq.read_schema(weights).names) == list(WEIGHTS_COLUMNS)
    assert len(table) == 5 * 80
    assert np.array_equal(table["index"], np.arange(400))
    assert meta["gamma"] == 2.0 and meta["percentile"] == 70.0
    assert isinstance(meta["config_hash"], str) and len(meta["config_hash"]) == 12
    w = table["weight"].to_numpy()
    assert np.all(w >= 1.0) and np.all(w <= 3.0)
    np.testing.assert_allclose(w, 1 + 2.0 * table["score"].to_numpy())
    train = table[table["episode_index"].isin(calib.episodes)]["score"].to_numpy()
    assert meta["threshold"] == pytest.approx(float(np.percentile(train, 70)))
    s = table["score"].to_numpy()
    np.testing.assert_array_equal(table["hybrid"], (s >= meta["threshold"]) & (s > 0))
    # the wall hold is where the weight concentrates
    ep1 = table[table["episode_index"] == 1]
    held = ep1["frame_index"].between(34, 58)
    assert ep1["weight"][held].median() > ep1["weight"][~held].median()

    rc, _, err = _run(
        ["plot-episode", dataset, "--weights", weights, "--episode", 1, "--out", fig], capsys
    )
    assert rc == 0, err
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = iio.imread(fig)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200

    fig2 = tmp_path / "fig_calibrated.png"
    rc, _, err = _run(
        ["plot-episode", dataset, "--weights", weights, "--episode", 2, "--out", fig2,
         "--calibration", calib_path],
        capsys,
    )  # fmt: skip
    assert rc == 0, err
    assert iio.imread(fig2).ndim == 3

    # an existing output is refused without --overwrite and left untouched
    before = weights.read_bytes()
    rc, _, err = _run(["score", dataset, "--calibration", calib_path, "--out", weights], capsys)
    assert rc == 2 and "--overwrite" in err
    assert weights.read_bytes() == before


def test_v21_and_leader_follower_with_map(tmp_path, capsys):
    rng = np.random.default_rng(0)
    leader = ["waist", "shoulder", "elbow", "wrist", "roll", "gripper"]
    follower = ["waist", "shoulder", "shoulder_shadow", "elbow", "wrist", "roll", "gripper"]
    eps = []
    for i in range(3):
        ep = tracking_episode(40, 6, seed=i)
        state = np.insert(ep["observation.state"], 2, ep["observation.state"][:, 1], axis=1)
        eps.append({"action": ep["action"], "observation.state": state + rng.normal(0, 1e-4)})
    root = make_lerobot_dataset(
        tmp_path / "ds21", eps, names={"action": leader, "observation.state": follower},
        version="v2.1",
    )  # fmt: skip
    out = tmp_path / "calib.json"
    rc, _, err = _run(["calibrate", root, "--out", out], capsys)
    assert rc == 2 and "channel map is required" in err
    assert not out.exists()
    cmap = tmp_path / "map.yaml"
    cmap.write_text(
        "channels:\n" + "".join(f"  - {{name: {n}, command: {n}, state: {n}}}\n" for n in leader)
    )
    rc, _, err = _run(["calibrate", root, "--out", out, "--channel-map", cmap], capsys)
    assert rc == 0, err
    assert load_calibration(out).names == leader
    weights = tmp_path / "w.parquet"
    rc, _, err = _run(["score", root, "--calibration", out, "--out", weights], capsys)
    assert rc == 2 and "channel map is required" in err  # scoring needs the same map
    assert not weights.exists()
    rc, _, err = _run(
        ["score", root, "--calibration", out, "--out", weights, "--channel-map", cmap], capsys
    )
    assert rc == 0, err
    assert len(read_weights(weights)[0]) == 120


def _bad_datasets(tmp: Path) -> dict[str, tuple[Path, list[str], str]]:
    """name -> (dataset root, extra argv, text the error must contain)."""
    cases = {}
    cases["missing dataset"] = (tmp / "nowhere", [], "does not exist")
    only_action = [{"action": np.random.default_rng(0).random((10, 2))}]
    cases["unknown key"] = (
        make_lerobot_dataset(tmp / "only_action", only_action),
        [],
        "no feature 'observation.state'",
    )
    differ = [tracking_episode(10, 2)]
    cases["no paired channels"] = (
        make_lerobot_dataset(
            tmp / "differ", differ, names={"action": ["a", "b"], "observation.state": ["c", "d"]}
        ),
        [],
        "channel map is required",
    )
    nan = [tracking_episode(10, 2, seed=i) for i in range(2)]
    nan[1]["action"][4, 1] = np.nan
    cases["nan in a frame"] = (
        make_lerobot_dataset(tmp / "nan", nan),
        [],
        "action coordinate 'joint_1' is nan at frame 4",
    )
    inf = [tracking_episode(10, 2, seed=i) for i in range(2)]
    inf[0]["observation.state"][7, 0] = np.inf
    cases["inf in a frame"] = (
        make_lerobot_dataset(tmp / "inf", inf),
        [],
        "observation.state coordinate 'joint_0' is inf at frame 7",
    )
    # short episodes are skipped with a count; with none left calibration refuses
    short = [tracking_episode(1, 2), tracking_episode(2, 2)]
    cases["only too-short episodes"] = (make_lerobot_dataset(tmp / "short", short), [], "short")
    ok = make_lerobot_dataset(tmp / "ok", [tracking_episode(10, 2, seed=i) for i in range(2)])
    bad_map = tmp / "bad_map.yaml"
    bad_map.write_text("channels:\n  - {name: j, command: joint_0, state: 5}\n")
    cases["map does not fit"] = (ok, ["--channel-map", str(bad_map)], "channels[0].state")
    cases["bad episode spec"] = (ok, ["--episodes", "train"], "'train' are not supported")
    bad_cfg = tmp / "cfg.yaml"
    bad_cfg.write_text("gamma: -1\n")
    cases["bad config"] = (ok, ["--config", str(bad_cfg)], "gamma")
    return cases


@pytest.fixture(scope="module")
def bad_datasets(tmp_path_factory):
    return _bad_datasets(tmp_path_factory.mktemp("bad"))


@pytest.mark.parametrize(
    "case",
    [
        "missing dataset",
        "unknown key",
        "no paired channels",
        "nan in a frame",
        "inf in a frame",
        "only too-short episodes",
        "map does not fit",
        "bad episode spec",
        "bad config",
    ],
)
def test_bad_input_exits_2_and_writes_nothing(bad_datasets, case, tmp_path, capsys):
    root, extra, expected = bad_datasets[case]
    out = tmp_path / "calibration.json"
    rc, _, err = _run(["calibrate", root, "--out", out, *extra], capsys)
    assert rc == 2, err
    assert expected in " ".join(err.split()), err  # rich wraps long lines
    assert "error" in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temp file left behind either


def test_cli_error_names_file_episode_and_field(bad_datasets, tmp_path, capsys):
    root, extra, _ = bad_datasets["nan in a frame"]
    rc, _, err = _run(["calibrate", root, "--out", tmp_path / "c.json", *extra], capsys)
    assert rc == 2
    text = " ".join(err.split())
    assert "episode=1" in text and "field=action" in text and "file=" in text


def test_bad_weights_file_for_plot(dataset, tmp_path, capsys):
    bogus = tmp_path / "w.parquet"
    bogus.write_text("not parquet")
    fig = tmp_path / "fig.png"
    rc, _, err = _run(
        ["plot-episode", dataset, "--weights", bogus, "--episode", 0, "--out", fig], capsys
    )
    assert rc == 2 and "w.parquet" in err
    assert not fig.exists()


@pytest.mark.parametrize("command", ["calibrate", "score", "plot-episode"])
def test_help_on_every_command(command, capsys):
    rc, out, _ = _run([command, "--help"], capsys)
    assert rc == 0
    text = " ".join(out.split()).lower()
    assert "dataset_root" in text and "--out" in text and "--overwrite" in text


@pytest.mark.slow  # two subprocesses start the real console script
def test_version_and_errors_through_the_console_script(tmp_path):
    assert CSDW.exists(), CSDW
    version = subprocess.run([CSDW, "--version"], capture_output=True, text=True, timeout=120)
    assert version.returncode == 0
    from csdw_core import __version__

    assert version.stdout.strip() == f"csdw {__version__}"
    out = tmp_path / "c.json"
    proc = subprocess.run(
        [CSDW, "calibrate", tmp_path / "missing", "--out", out],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "DatasetError" in proc.stderr and "missing" in proc.stderr
    assert not out.exists()


def test_calibration_json_is_plain_json(dataset, tmp_path, capsys):
    out = tmp_path / "c.json"
    rc, _, err = _run(["calibrate", dataset, "--out", out, "--episodes", "2,4"], capsys)
    assert rc == 0, err
    data = json.loads(out.read_text())
    assert data["episodes"] == [2, 4]
    assert data["fps"] == 30
