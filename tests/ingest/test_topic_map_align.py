"""Topic map parsing (the ARCHITECTURE.md shape) and the pure alignment functions."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from synth import arm_joint_names

from csdw_core.errors import ConfigError
from csdw_core.ingest.align import (
    frame_grid,
    interpolate_linear,
    nearest_indices,
    sample_and_hold,
    split_by_gap,
    split_by_markers,
)
from csdw_core.ingest.topic_map import TopicMap, load_topic_map

ARCH_YAML = """
time_source: log_time
command:
  - {topic: /left/joint_command, field: position, names_field: name,
     joints: [%(L)s]}
  - {topic: /right/joint_command, field: position, names_field: name, joints: [%(R)s]}
state:
  - {topic: /left/joint_states, field: position, names_field: name, joints: [%(L)s]}
  - {topic: /right/joint_states, field: position, names_field: name, joints: [%(R)s]}
environment_state:
  - {topic: /objects/poses, field: poses}
extras:
  gt_phase: {topic: /gt/phase, field: data, dtype: int64}
images:
  top: {topic: /camera/top/image/compressed}
grippers: [left_gripper, right_gripper]
split: null
""".replace("%(L)s", ", ".join(arm_joint_names("left"))).replace(
    "%(R)s", ", ".join(arm_joint_names("right"))
)


def test_architecture_yaml_is_accepted_as_is(tmp_path):
    path = tmp_path / "topics.yaml"
    path.write_text(ARCH_YAML)
    tm = load_topic_map(path)
    assert [s.topic for s in tm.command] == ["/left/joint_command", "/right/joint_command"]
    assert tm.command[0].joints == arm_joint_names("left")
    assert tm.extras["gt_phase"].dtype == "int64"
    assert tm.images["top"].topic == "/camera/top/image/compressed"
    assert tm.split is None
    assert "/gt/phase" in tm.topics()
    # JSON spelling of the same map
    jpath = tmp_path / "topics.json"
    jpath.write_text(tm.model_dump_json())
    assert load_topic_map(jpath) == tm


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"time_source": "wall_clock"}, "time_source"),
        ({"command": []}, "command"),
        ({"split": {"by_gap_s": 1.0, "by_topic": "/m"}}, "split"),
        ({"split": {"by_gap_s": -1}}, "split.by_gap_s"),
        ({"grippers": ["left_toe"]}, None),
        ({"max_gap_s": 0}, "max_gap_s"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_map_names_the_field(tmp_path, patch, field):
    data = yaml.safe_load(ARCH_YAML)
    data.update(patch)
    path = tmp_path / "topics.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        load_topic_map(path)
    assert err.value.file == str(path)
    if field is not None:
        assert err.value.field is not None and err.value.field.startswith(field)


def test_duplicate_joint_across_arms_is_refused():
    with pytest.raises(ValueError, match="repeat"):
        TopicMap.model_validate(
            {
                "command": [
                    {"topic": "/a", "joints": ["j"]},
                    {"topic": "/b", "joints": ["j"]},
                ],
                "state": [{"topic": "/s"}],
            }
        )


def test_frame_grid_is_exact_in_integer_ns():
    g = frame_grid(10, 10 + 1_000_000_000, 30)
    assert len(g) == 31
    assert g[0] == 10 and g[-1] == 10 + 1_000_000_000
    assert np.all(np.diff(g) >= 33_333_333)


def test_sample_and_hold_takes_last_command_at_or_before():
    times = np.array([0, 10, 20])
    values = np.array([[1.0], [2.0], [3.0]])
    grid = np.array([0, 5, 10, 19, 20, 100])
    held = sample_and_hold(times, values, grid, tol_ns=0)
    np.testing.assert_array_equal(held[:, 0], [1, 1, 2, 2, 3, 3])
    # a command stamped just after the frame (other rounding) counts as at the frame
    np.testing.assert_array_equal(
        sample_and_hold(times, values, grid - 1, tol_ns=1)[:, 0], [1, 1, 2, 2, 3, 3]
    )


def test_linear_interpolation_of_states():
    times = np.array([0, 10, 30])
    values = np.array([[0.0, 1.0], [10.0, 1.0], [30.0, -1.0]])
    grid = np.array([0, 5, 10, 20, 30, 40])
    out = interpolate_linear(times, values, grid, tol_ns=0)
    np.testing.assert_allclose(out[:, 0], [0, 5, 10, 20, 30, 30])
    np.testing.assert_allclose(out[:, 1], [1, 1, 1, 0, -1, -1])


def test_nearest_images():
    times = np.array([0, 100, 200])
    grid = np.array([0, 49, 51, 150, 199, 1000])
    np.testing.assert_array_equal(nearest_indices(times, grid), [0, 0, 1, 1, 2, 2])


def test_splits():
    t = np.array([0, 1, 2, 10, 11, 30])
    assert split_by_gap(t, 5) == [(0, 3), (10, 12), (30, 31)]
    assert split_by_markers(np.array([1, 11]), 30) == [(1, 11), (11, 31)]
