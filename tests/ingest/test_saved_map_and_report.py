"""Issue 10 items 3 (ingest report part), 6 and 7: the saved channel map is used, cameras are not
dropped silently, inactive channels are listed."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from ingest_helpers import FPS, lag_map
from real_logs import zero_log
from test_from_lerobot import FOLLOWER, LEADER, _channel_map, _episodes

from csdw_core.cli import run_app
from csdw_core.constants import OBS_ENV_STATE, OBS_STATE
from csdw_core.errors import ChannelMapError, DatasetError
from csdw_core.ingest import ingest_lerobot, ingest_mcap
from csdw_core.io.lerobot_io import paired_episodes

NAMES = {"leader.pos": LEADER, OBS_STATE: FOLLOWER, OBS_ENV_STATE: [f"e{i}" for i in range(7)]}


@pytest.fixture
def ingested(tmp_path, lerobot_dataset):
    src = lerobot_dataset(tmp_path / "src", _episodes(), fps=30, names=NAMES)
    out = tmp_path / "out"
    ingest_lerobot(
        src, out, command_key="leader.pos", channel_map=_channel_map(tmp_path), progress=False
    )
    return out


def test_saved_channel_map_is_used_without_the_flag(ingested):
    channels, source = paired_episodes(ingested)
    assert channels.names[-1] == "gripper" and channels.is_gripper[-1]
    assert channels.state_names[channels.state_index[-1]] == "finger"
    ep = next(source())
    assert ep.command.shape[1] == 6


def test_consistent_explicit_map_wins(ingested, tmp_path):
    subset = tmp_path / "subset.yaml"
    subset.write_text(
        yaml.safe_dump({"channels": [{"name": "w", "command": "waist", "state": "waist"}]})
    )
    channels, _ = paired_episodes(ingested, subset)
    assert channels.names == ["w"]


def test_conflicting_explicit_map_is_an_error(ingested, tmp_path):
    bad = tmp_path / "bad.yaml"
    chans = [{"name": "g", "command": "gripper", "state": "forearm_roll"}]
    bad.write_text(yaml.safe_dump({"channels": chans}))
    with pytest.raises(ChannelMapError, match="saved at ingest") as err:
        paired_episodes(ingested, bad)
    assert err.value.file == str(bad)


def test_calibrate_cli_uses_the_saved_map(ingested, tmp_path):
    out = tmp_path / "calibration.json"
    assert run_app(["calibrate", str(ingested), "--out", str(out)]) == 0
    names = [c["name"] for c in json.loads(out.read_text())["channels"]]
    assert names[-1] == "gripper"


def _with_camera(src):
    path = src / "meta" / "info.json"
    info = json.loads(path.read_text())
    info["features"]["observation.images.top"] = {
        "dtype": "video",
        "shape": [8, 8, 3],
        "names": ["height", "width", "channels"],
    }
    path.write_text(json.dumps(info))
    return src


def test_dropped_cameras_are_reported_and_printed(tmp_path, lerobot_dataset, capsys):
    src = _with_camera(lerobot_dataset(tmp_path / "src", _episodes(), fps=30, names=NAMES))
    out = tmp_path / "out"
    args = ["ingest", "lerobot", str(src), "--out", str(out), "--command-key", "leader.pos"]
    args += ["--channel-map", str(_channel_map(tmp_path))]
    assert run_app(args) == 0
    assert "observation.images.top" in capsys.readouterr().out
    meta = json.loads((out / "meta" / "csdw_ingest.json").read_text())
    assert meta["report"]["dropped_features"] == ["observation.images.top"]


def test_cameras_refuse_is_an_error_before_writing(tmp_path, lerobot_dataset):
    src = _with_camera(lerobot_dataset(tmp_path / "src", _episodes(), fps=30, names=NAMES))
    with pytest.raises(DatasetError, match="camera features"):
        ingest_lerobot(
            src,
            tmp_path / "out",
            command_key="leader.pos",
            channel_map=_channel_map(tmp_path),
            cameras="refuse",
            progress=False,
        )
    assert not (tmp_path / "out").exists()


def test_all_zero_log_lists_every_channel_inactive(tmp_path):
    path = zero_log(tmp_path / "zero.mcap")
    report = ingest_mcap([path], lag_map(), tmp_path / "ds", FPS, progress=False)
    got = {c.name: c.reasons for c in report.inactive_channels}
    both = ["constant_command", "constant_state", "command_equals_state"]
    assert got == {n: both for n in ("arm_shoulder", "arm_elbow", "arm_wrist")}
    assert "3 inactive channel(s)" in report.notes()[0]


def test_lerobot_ingest_lists_a_channel_whose_state_is_the_command(tmp_path, lerobot_dataset):
    eps = _episodes()
    rng = np.random.default_rng(1)
    for ep in eps:
        ep[OBS_STATE] = ep[OBS_STATE] + rng.normal(0, 0.01, ep[OBS_STATE].shape)
        ep[OBS_STATE][:, 0] = ep["leader.pos"][:, 0]  # waist: state == command
        ep[OBS_STATE][:, 6] = 0.25  # finger never moves
    src = lerobot_dataset(tmp_path / "src", eps, fps=30, names=NAMES)
    report = ingest_lerobot(
        src,
        tmp_path / "out",
        command_key="leader.pos",
        channel_map=_channel_map(tmp_path),
        progress=False,
    )
    got = {c.name: c.reasons for c in report.inactive_channels}
    assert got == {"waist": ["command_equals_state"], "gripper": ["constant_state"]}
    assert np.isfinite(report.seconds)
