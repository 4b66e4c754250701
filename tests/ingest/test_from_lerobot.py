"""``csdw ingest lerobot``: leader/follower datasets (v2.1 and v3.0) -> LeRobot v3, incl. a
6-D leader commanding a 7-D follower."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from ingest_helpers import read_dataset

from csdw_core.cli import run_app
from csdw_core.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from csdw_core.errors import ChannelMapError
from csdw_core.ingest import ingest_lerobot
from csdw_core.ingest.writer import INGEST_META

LEADER = ["waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate", "gripper"]
FOLLOWER = ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "finger"]


def _episodes(n_eps=2, n=40):
    rng = np.random.default_rng(0)
    eps = []
    for _ in range(n_eps):
        cmd = rng.normal(size=(n, 6))
        lag = np.vstack([cmd[:1], cmd[:-1]])  # the follower reaches the command a frame later
        st = np.concatenate([lag[:, :3], rng.normal(size=(n, 1)), lag[:, 3:]], axis=1)
        eps.append({"leader.pos": cmd, OBS_STATE: st, OBS_ENV_STATE: rng.normal(size=(n, 7))})
    return eps


def _channel_map(tmp_path):
    chans = [{"name": n, "command": n, "state": n} for n in LEADER[:5]]
    chans.append({"name": "gripper", "command": "gripper", "state": "finger", "gripper": True})
    path = tmp_path / "channels.yaml"
    path.write_text(yaml.safe_dump({"channels": chans}))
    return path


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_leader_follower_of_different_lengths(tmp_path, lerobot_dataset, version):
    eps = _episodes()
    src = lerobot_dataset(
        tmp_path / "src",
        eps,
        fps=30,
        names={
            "leader.pos": LEADER,
            OBS_STATE: FOLLOWER,
            OBS_ENV_STATE: [f"e{i}" for i in range(7)],
        },
        version=version,
        task="fold the towel",
    )
    out = tmp_path / "out"
    report = ingest_lerobot(
        src, out, command_key="leader.pos", channel_map=_channel_map(tmp_path), progress=False
    )
    assert [e.status for e in report.kept] == ["kept", "kept"]
    data = read_dataset(out)
    for i, ep in enumerate(eps):
        rows = data["episode_index"] == i
        np.testing.assert_allclose(np.stack(data[ACTION][rows]), ep["leader.pos"], atol=1e-6)
        np.testing.assert_allclose(np.stack(data[OBS_STATE][rows]), ep[OBS_STATE], atol=1e-6)
        np.testing.assert_allclose(
            np.stack(data[OBS_ENV_STATE][rows]), ep[OBS_ENV_STATE], atol=1e-6
        )
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["features"][ACTION]["names"] == LEADER
    assert info["features"][OBS_STATE]["names"] == FOLLOWER
    meta = json.loads((out / INGEST_META).read_text())
    assert meta["source_codebase_version"] == version
    assert meta["channels"]["state_index"][-1] == FOLLOWER.index("finger")
    assert meta["grippers"] == ["gripper"]
    assert all(len(s["sha256"]) == 64 for s in meta["sources"])


def test_different_lengths_without_a_map_exit_2(tmp_path, lerobot_dataset, capsys):
    src = lerobot_dataset(
        tmp_path / "src", _episodes(1), names={"leader.pos": LEADER, OBS_STATE: FOLLOWER}
    )
    with pytest.raises(ChannelMapError):
        ingest_lerobot(src, tmp_path / "o", command_key="leader.pos", progress=False)
    rc = run_app(
        ["ingest", "lerobot", str(src), "--out", str(tmp_path / "o"), "--command-key", "leader.pos"]
    )
    assert rc == 2
    assert not (tmp_path / "o").exists()
    assert "channel map" in capsys.readouterr().err
