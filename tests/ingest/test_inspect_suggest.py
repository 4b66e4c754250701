"""Issue 10 items 9 and 10: ``csdw inspect`` and ``csdw ingest mcap --suggest-map``."""

from __future__ import annotations

import numpy as np
import pytest
from ingest_helpers import FPS, NS, read_dataset
from real_logs import (
    JOINTS6,
    ros2_control_log,
    shared_topic_log,
    trajectory_log,
)
from synth import teleop_streams, teleop_topic_map, write_synthetic_mcap

from csdw_core.cli import run_app
from csdw_core.constants import ACTION, OBS_STATE


def _suggest(capsys, path, tmp_path):
    capsys.readouterr()
    assert run_app(["ingest", "mcap", str(path), "--suggest-map"]) == 0
    text = capsys.readouterr().out
    out = tmp_path / "topics.yaml"
    out.write_text(text)
    return out, text


def _ingest(capsys, path, tmap, out):
    assert (
        run_app(
            ["ingest", "mcap", str(path), "--map", str(tmap), "--out", str(out), "--fps", str(FPS)]
        )
        == 0
    )
    data = read_dataset(out)
    return np.stack(data[ACTION]).astype(np.float64), np.stack(data[OBS_STATE]).astype(np.float64)


def test_inspect_lists_topics_rates_and_field_paths(tmp_path, capsys):
    ros2_control_log(tmp_path / "r2c.mcap")
    assert run_app(["inspect", str(tmp_path / "r2c.mcap")]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "/joint_states" in ln)
    assert "sensor_msgs/msg/JointState" in line and "100.0 Hz" in line and "300 msgs" in line
    assert "name[6] position[6]" in line and line.rstrip().endswith("header.stamp")
    cmd = next(ln for ln in out.splitlines() if "/forward_position_controller" in ln)
    assert "std_msgs/msg/Float64MultiArray" in cmd and "30.0 Hz" in cmd and "data[6]" in cmd


def test_inspect_a_dataset_lists_features_fps_and_episodes(tmp_path, capsys, lerobot_dataset):
    from lerobot_builders import tracking_episode

    root = lerobot_dataset(tmp_path / "ds", [tracking_episode(10, 3) for _ in range(2)], fps=25)
    assert run_app(["inspect", str(root)]) == 0
    out = capsys.readouterr().out
    assert "25 fps" in out and "2 episodes" in out and "20 frames" in out
    assert "action  float32[3]" in out


def test_suggested_map_ingests_the_ros2_control_log_unchanged(tmp_path, capsys):
    truth = ros2_control_log(tmp_path / "r2c.mcap")
    tmap, text = _suggest(capsys, tmp_path / "r2c.mcap", tmp_path)
    assert "# GUESS" in text and "header_stamp" in text
    action, state = _ingest(capsys, tmp_path / "r2c.mcap", tmap, tmp_path / "ds")
    n = min(len(action), len(truth["command"]))
    np.testing.assert_allclose(action[:n], truth["command"][:n], atol=1e-6)
    t = (np.arange(len(state)) * NS) // FPS / NS
    expect = truth["a"] + truth["b"] * t[:, None]
    inside = t <= truth["last_stamp_s"]
    np.testing.assert_allclose(state[inside], expect[inside], atol=1e-4)


@pytest.mark.parametrize("encoding", ["cdr", "json", "protobuf"])
def test_suggested_map_ingests_the_shared_topic_log_unchanged(tmp_path, capsys, encoding):
    path, u = shared_topic_log(tmp_path / "frame.mcap", encoding)
    tmap, _ = _suggest(capsys, path, tmp_path)
    action, state = _ingest(capsys, path, tmap, tmp_path / "ds")
    np.testing.assert_allclose(action, u, atol=1e-6)
    np.testing.assert_array_equal(state[1:], action[:-1])


def test_suggested_map_pairs_joint_trajectory_by_name(tmp_path, capsys):
    u = trajectory_log(tmp_path / "traj.mcap")
    tmap, text = _suggest(capsys, tmp_path / "traj.mcap", tmp_path)
    assert "points[0].positions" in text
    action, _ = _ingest(capsys, tmp_path / "traj.mcap", tmap, tmp_path / "ds")
    np.testing.assert_allclose(action, u[:, [JOINTS6.index(j) for j in sorted(JOINTS6)]], atol=1e-6)


def test_suggested_map_for_a_simulator_log_matches_its_own_map(tmp_path, capsys):
    path = write_synthetic_mcap(
        tmp_path / "sim.mcap", teleop_streams(2.0, seed=1, with_env=False, with_phase=False)
    )
    tmap, _ = _suggest(capsys, path, tmp_path)
    a1, s1 = _ingest(capsys, path, tmap, tmp_path / "suggested")
    own = tmp_path / "own.yaml"
    import yaml

    own.write_text(yaml.safe_dump(teleop_topic_map(with_env=False, with_phase=False)))
    a2, s2 = _ingest(capsys, path, own, tmp_path / "own")
    # same columns; the suggested map orders joints by name, the simulator's along the arm
    assert a1.shape == a2.shape and s1.shape == s2.shape
    assert sorted(map(tuple, a1.T.round(6))) == sorted(map(tuple, a2.T.round(6)))
    assert sorted(map(tuple, s1.T.round(6))) == sorted(map(tuple, s2.T.round(6)))


def test_suggest_without_a_command_topic_is_exit_2_listing_the_topics(tmp_path, capsys):
    streams = [s for s in teleop_streams(1.0) if "state" in s.topic]
    path = write_synthetic_mcap(tmp_path / "states.mcap", streams)
    assert run_app(["ingest", "mcap", str(path), "--suggest-map"]) == 2
    err = capsys.readouterr().err
    assert "no command topic" in err and "/left/joint_states" in err


def test_missing_out_without_suggest_is_exit_2(tmp_path, capsys):
    path, _ = shared_topic_log(tmp_path / "frame.mcap")
    assert run_app(["ingest", "mcap", str(path), "--map", "x.yaml", "--fps", "30"]) == 2
    assert "--out" in capsys.readouterr().err


def test_controller_state_reference_and_feedback_become_command_and_state(tmp_path):
    """A control_msgs/JointTrajectoryControllerState (JSON): reference is the command,
    feedback the measured state, paired by joint_names."""
    import json

    from mcap.writer import Writer

    from csdw_core.ingest.inspect import suggest_topic_map, summarize_mcap

    path = tmp_path / "ctrl.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(
            "control_msgs/msg/JointTrajectoryControllerState", "jsonschema", b"{}"
        )
        ch = w.register_channel("/arm_controller/controller_state", "json", sid)
        for i in range(30):
            t = 1_700_000_000 * NS + i * NS // FPS
            msg = {
                "header": {"stamp": {"sec": t // NS, "nanosec": t % NS}},
                "joint_names": ["j2", "j1"],
                "reference": {"positions": [0.1 * i, -0.1 * i]},
                "feedback": {"positions": [0.1 * (i - 1), -0.1 * (i - 1)]},
            }
            w.add_message(ch, log_time=t, publish_time=t, data=json.dumps(msg).encode())
        w.finish()
    mapping, notes = suggest_topic_map([summarize_mcap(path)])
    assert mapping["command"][0]["field"] == "reference.positions"
    assert mapping["state"][0]["field"] == "feedback.positions"
    assert mapping["command"][0]["joints"] == ["j1", "j2"]
    assert mapping["command"][0]["names_field"] == "joint_names"
    assert mapping["time_source"] == "header_stamp"
    assert any("reference.positions is the command" in n for n in notes)
    from csdw_core.ingest import TopicMap, ingest_mcap

    ingest_mcap([path], TopicMap.model_validate(mapping), tmp_path / "ds", FPS, progress=False)
    data = read_dataset(tmp_path / "ds")
    action, state = np.stack(data[ACTION]), np.stack(data[OBS_STATE])
    i = np.arange(len(action))
    np.testing.assert_allclose(action, np.stack([-0.1 * i, 0.1 * i], axis=1), atol=1e-6)
    np.testing.assert_allclose(state[1:], action[:-1], atol=1e-6)
