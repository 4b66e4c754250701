"""MCAP logs of `csdw simulate`: topics, rates, schemas, metadata, topic map, CLI errors."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from csdw_core.cli import run_app
from csdw_core.errors import OutputExistsError
from csdw_core.ingest.topic_map import TopicMap
from csdw_core.sim import recorder
from csdw_core.sim.teleop import run_demo


@pytest.fixture(scope="module")
def demo():
    return run_demo("cable_insertion", 2)


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        msgs: dict[str, list] = {}
        for _, channel, message, ros in reader.iter_decoded_messages():
            msgs.setdefault(channel.topic, []).append((message.log_time, ros))
    return summary, schemas, meta, msgs


def test_mcap_topics_rates_and_metadata(demo, tmp_path):
    path = recorder.write_mcap(demo, tmp_path / "ep.mcap")
    summary, schemas, meta, msgs = _read(path)
    assert summary.statistics is not None
    assert schemas == {
        "/left/joint_command": "sensor_msgs/msg/JointState",
        "/right/joint_command": "sensor_msgs/msg/JointState",
        "/left/joint_states": "sensor_msgs/msg/JointState",
        "/right/joint_states": "sensor_msgs/msg/JointState",
        "/objects/poses": "geometry_msgs/msg/PoseArray",
        "/gt/phase": "std_msgs/msg/Int32",
    }
    assert meta["episode"]["task"] == "cable_insertion" and meta["episode"]["seed"] == "2"
    assert "socket" in meta["episode"]["task_text"]
    duration = demo.num_frames / 30
    for topic, rate in (
        ("/left/joint_command", 30),
        ("/right/joint_states", 100),
        ("/gt/phase", 30),
    ):
        n = len(msgs[topic])
        assert abs(n - rate * duration) <= 2, (topic, n)
    # commands replay exactly; states carry jittered stamps at a 10 ms mean period
    cmd = np.array([m.position for _, m in msgs["/left/joint_command"]])
    np.testing.assert_allclose(cmd, demo.commands[:, :7])
    stamps = np.array(
        [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in msgs["/left/joint_states"]]
    )
    period = np.diff(stamps)
    assert period.mean() == pytest.approx(0.01, abs=1e-4) and period.std() > 1e-4
    log = np.array([t for t, _ in msgs["/left/joint_states"]])
    assert np.all(np.diff(log) > 0)
    names = msgs["/right/joint_states"][0][1].name
    assert names[0] == "right_waist" and names[-1] == "right_gripper"
    poses = msgs["/objects/poses"][0][1].poses
    assert len(poses) == 2 and poses[0].orientation.w == pytest.approx(demo.env_state[0, 3])
    phases = np.array([m.data for _, m in msgs["/gt/phase"]])
    np.testing.assert_array_equal(phases, demo.phases)


def test_topic_map_matches_the_ingest_model(tmp_path):
    path = recorder.write_topic_map(tmp_path, "package_transfer")
    tm = TopicMap.model_validate(yaml.safe_load(path.read_text()))
    assert [s.topic for s in tm.command] == ["/left/joint_command", "/right/joint_command"]
    assert tm.state[1].joints[-1] == "right_gripper"
    assert tm.extras["gt_phase"].dtype == "int64"
    assert len(tm.environment_state[0].names) == 4 * 7
    assert tm.grippers == ["left_gripper", "right_gripper"]


def test_refuses_existing_files_resumes_and_overwrites(tmp_path, demo):
    p = recorder.write_mcap(demo, tmp_path / "x.mcap")
    with pytest.raises(OutputExistsError):
        recorder.write_mcap(demo, p)
    recorder.write_mcap(demo, p, overwrite=True)
    assert not list(tmp_path.glob(".*tmp"))  # no temporary leftovers


@pytest.mark.slow
def test_cli_simulate_then_errors(tmp_path):
    out = tmp_path / "logs"
    argv = ["simulate", "package_transfer", "--episodes", "1", "--out", str(out), "--seed", "4"]
    assert run_app(argv) == 0
    files = sorted(out.glob("*.mcap"))
    assert [f.name for f in files] == ["package_transfer_000004.mcap"]
    assert (out / "topics.yaml").exists()
    assert run_app(argv) == 2  # exists, no --overwrite
    mtime = files[0].stat().st_mtime_ns
    assert run_app([*argv, "--resume"]) == 0
    assert files[0].stat().st_mtime_ns == mtime  # kept, not re-recorded
    bad = tmp_path / "ctrl.yaml"
    bad.write_text("arm:\n  stiffness: [1, 2]\n")
    assert run_app([*argv, "--overwrite", "--controller", str(bad)]) == 2
    assert run_app(["simulate", "peg_in_hole", "--out", str(out)]) == 2
