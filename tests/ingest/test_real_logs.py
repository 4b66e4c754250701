"""Issue 10, items 1, 2, 4, 5: logs shaped like third-party robots ingest to their known answers."""

from __future__ import annotations

import numpy as np
import pytest
from ingest_helpers import FPS, NS, T0_NS, read_dataset
from real_logs import (
    JOINTS6,
    ros2_control_log,
    ros2_control_map,
    shared_topic_log,
    shared_topic_map,
    trajectory_log,
)
from synth import SynthStream, write_synthetic_mcap

from csdw_core.constants import ACTION, OBS_STATE
from csdw_core.ingest import TopicMap, ingest_mcap
from csdw_core.ingest import errors as E
from csdw_core.ingest.align import TOLERANCE_NS
from csdw_core.ingest.errors import McapIngestError
from csdw_core.ingest.mcap_source import read_recording


def _ingest(path, tmap, tmp_path, name="ds"):
    ingest_mcap([path], TopicMap.model_validate(tmap), tmp_path / name, FPS, progress=False)
    data = read_dataset(tmp_path / name)
    return np.stack(data[ACTION]).astype(np.float64), np.stack(data[OBS_STATE]).astype(np.float64)


@pytest.mark.parametrize("encoding", ["cdr", "json", "protobuf"])
def test_command_and_state_on_one_topic_are_both_read(tmp_path, encoding):
    path, u = shared_topic_log(tmp_path / "frame.mcap", encoding)
    ts = "header_stamp" if encoding != "json" else "log_time"
    action, state = _ingest(path, shared_topic_map(ts), tmp_path)
    np.testing.assert_allclose(action, u, atol=1e-6)
    assert not np.array_equal(action, state)
    np.testing.assert_array_equal(state[1:], action[:-1])  # lag exactly one frame


def test_misspelled_field_names_the_entry_topic_and_existing_fields(tmp_path):
    path, _ = shared_topic_log(tmp_path / "frame.mcap")
    tmap = shared_topic_map()
    tmap["command"][0]["field"] = "acton"
    with pytest.raises(McapIngestError) as err:
        read_recording(path, TopicMap.model_validate(tmap))
    msg = str(err.value)
    assert err.value.kind == E.BAD_FIELD
    assert "command[0]" in msg and "/robot/frame" in msg and "'acton'" in msg
    assert "action[3]" in msg and "observation_state[3]" in msg


def test_misspelled_stamp_field_is_refused_even_under_log_time(tmp_path):
    path, _ = shared_topic_log(tmp_path / "frame.mcap")
    tmap = shared_topic_map()
    tmap["state"][0]["stamp_field"] = "header.stmp"
    with pytest.raises(McapIngestError, match=r"state\[0\].*header\.stmp"):
        read_recording(path, TopicMap.model_validate(tmap))


def test_missing_topic_lists_the_file_topics(tmp_path):
    path, _ = shared_topic_log(tmp_path / "frame.mcap")
    tmap = shared_topic_map()
    tmap["state"][0]["topic"] = "/robot/state"
    with pytest.raises(McapIngestError, match=r"/robot/frame \(csdw_msgs/msg/RobotFrame\)"):
        read_recording(path, TopicMap.model_validate(tmap))


def test_ros2_control_log_ingests_back_to_the_generating_arrays(tmp_path):
    truth = ros2_control_log(tmp_path / "r2c.mcap")
    assert list(truth["order"]) != JOINTS6  # the fixture does shuffle
    action, state = _ingest(tmp_path / "r2c.mcap", ros2_control_map(), tmp_path)
    n = min(len(action), len(truth["command"]))
    assert n >= 80
    np.testing.assert_allclose(action[:n], truth["command"][:n], atol=1e-6)
    t = (np.arange(len(state)) * NS) // FPS / NS  # grid starts at T0 (first command)
    expect = truth["a"] + truth["b"] * t[:, None]
    inside = t <= truth["last_stamp_s"]  # past the last state message the value is held
    assert inside.sum() >= len(t) - 1
    # a frame within TOLERANCE_NS (0.1 ms) of a message takes that message's value
    atol = np.abs(truth["b"]).max() * TOLERANCE_NS / NS + 1e-6
    np.testing.assert_allclose(state[inside], expect[inside], rtol=0, atol=atol)


def _joint_streams(names_per_msg, n=60):
    t = T0_NS + (np.arange(n, dtype=np.int64) * NS) // FPS
    v = np.tile(np.arange(3.0), (n, 1))
    return (
        t,
        v,
        [
            SynthStream("/cmd", "joint", t, v, ["a", "b", "c"]),
            SynthStream("/state", "joint", t, v, names_per_msg),
        ],
    )


def _jmap():
    return TopicMap.model_validate(
        {
            "command": [{"topic": "/cmd", "field": "position", "joints": ["a", "b", "c"]}],
            "state": [{"topic": "/state", "field": "position", "joints": ["a", "b", "c"]}],
        }
    )


def test_repeated_joint_names_are_an_error(tmp_path):
    *_, streams = _joint_streams(["a", "b", "b"])
    path = write_synthetic_mcap(tmp_path / "dup.mcap", streams)
    with pytest.raises(McapIngestError, match=r"repeats joint names \['b'\]"):
        read_recording(path, _jmap())


def test_names_not_covering_the_declared_joints_are_an_error(tmp_path):
    *_, streams = _joint_streams(["a", "b", "x"])
    path = write_synthetic_mcap(tmp_path / "cover.mcap", streams)
    with pytest.raises(McapIngestError) as err:
        read_recording(path, _jmap())
    assert err.value.kind == E.JOINT_NAMES and "['c']" in str(err.value)


def test_name_order_changing_between_messages_is_refused(tmp_path):
    t, v, streams = _joint_streams(["a", "b", "c"])
    path = tmp_path / "reorder.mcap"
    # second half of the state messages publishes another order
    first = SynthStream("/state", "joint", t[:30], v[:30], ["a", "b", "c"])
    second = SynthStream("/state2", "joint", t[30:], v[30:], ["c", "a", "b"])
    second.topic = "/state"
    write_synthetic_mcap(path, [streams[0], first, second])
    with pytest.raises(McapIngestError, match="name order changes at message 30"):
        read_recording(path, _jmap())


def test_joint_trajectory_commands_match_by_joint_names(tmp_path):
    u = trajectory_log(tmp_path / "traj.mcap")
    tmap = {
        "command": [
            {
                "topic": "/arm_controller/joint_trajectory",
                "field": "points[0].positions",
                "joints": JOINTS6,
            }
        ],
        "state": [{"topic": "/joint_states", "field": "position", "joints": JOINTS6}],
    }
    action, state = _ingest(tmp_path / "traj.mcap", tmap, tmp_path)
    np.testing.assert_allclose(action, u, atol=1e-6)
    np.testing.assert_array_equal(state[1:], action[:-1])


@pytest.mark.parametrize("style", ["nanosec", "nsec", "float", "int"])
def test_json_stamp_styles_are_read(tmp_path, style):
    path, u = shared_topic_log(tmp_path / "frame.mcap", "json", stamp_style=style)
    rec = read_recording(path, TopicMap.model_validate(shared_topic_map("header_stamp")))
    expect = T0_NS + (np.arange(len(u), dtype=np.int64) * NS) // FPS
    tol = 1_000 if style == "float" else 0  # float seconds carry ~0.2 us at this epoch
    assert np.abs(rec.command[0].times_ns - expect).max() <= tol


@pytest.mark.parametrize(
    ("stamp", "what"), [(0, "zero"), (10 * NS, "before 2000"), (5_000_000_000 * NS, "after 2100")]
)
def test_implausible_header_stamps_name_file_topic_and_message(tmp_path, stamp, what):
    t = T0_NS + (np.arange(30, dtype=np.int64) * NS) // FPS
    stamps = t.copy()
    stamps[5:] = stamp + np.arange(25)
    v = np.zeros((30, 3))
    cmd = SynthStream("/cmd", "joint", t, v, ["a", "b", "c"])
    s = SynthStream("/state", "joint", t, v, ["a", "b", "c"], stamps_ns=stamps)
    path = write_synthetic_mcap(tmp_path / "stamps.mcap", [cmd, s], encoding="json")
    tmap = _jmap().model_copy(update={"time_source": "header_stamp"})
    with pytest.raises(McapIngestError) as err:
        read_recording(path, tmap)
    msg = str(err.value)
    assert err.value.kind == E.BAD_STAMP and what in msg and "message 5:" in msg
    assert str(path) in msg and "/state" in msg


def test_two_command_entries_may_read_two_fields_of_one_topic(tmp_path):
    path, u = shared_topic_log(tmp_path / "frame.mcap")
    tmap = shared_topic_map()
    tmap["command"] = [
        {"topic": "/robot/frame", "field": "action", "names_field": "name", "joints": ["a", "b"]},
        {"topic": "/robot/frame", "field": "observation_state"},
    ]
    rec = read_recording(path, TopicMap.model_validate(tmap))
    np.testing.assert_array_equal(rec.command[0].values, u[:, :2])
    np.testing.assert_array_equal(rec.command[1].values, rec.state[0].values)
    assert not np.array_equal(rec.command[0].values, rec.command[1].values[:, :2])
