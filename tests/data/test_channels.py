"""Pairing command and state coordinates, with and without a channel map."""

from __future__ import annotations

import json

import numpy as np
import pytest

from csdw_core.channels import ChannelMap, ChannelSpec, pair_channels
from csdw_core.errors import ChannelMapError
from csdw_core.io.configs import load_channel_map

BIMANUAL = [
    *(f"left_{j}" for j in ("waist", "shoulder", "elbow", "gripper")),
    *(f"right_{j}" for j in ("waist", "shoulder", "elbow", "gripper")),
]


def test_identical_names_pair_with_defaults():
    ch = pair_channels(BIMANUAL, BIMANUAL)
    assert ch.names == BIMANUAL
    np.testing.assert_array_equal(ch.command_index, np.arange(8))
    np.testing.assert_array_equal(ch.state_index, np.arange(8))
    assert ch.is_gripper.tolist() == [False, False, False, True] * 2
    assert ch.arms == ["left"] * 4 + ["right"] * 4


def test_same_names_in_another_order_pair_by_name():
    state = list(reversed(BIMANUAL))
    ch = pair_channels(BIMANUAL, state)
    assert [state[i] for i in ch.state_index] == BIMANUAL


def test_arm_default_without_side_prefix():
    ch = pair_channels(["shoulder_pan", "gripper"], ["shoulder_pan", "gripper"])
    assert ch.arms == ["arm", "arm"]
    assert ch.is_gripper.tolist() == [False, True]


def test_different_lengths_require_a_map():
    with pytest.raises(ChannelMapError, match="channel map is required") as err:
        pair_channels(BIMANUAL[:6], BIMANUAL[:7], file="info.json")
    assert err.value.file == "info.json"
    assert err.value.field == "names"


def test_different_names_require_a_map():
    with pytest.raises(ChannelMapError, match="channel map is required"):
        pair_channels(["a", "b"], ["a", "c"])


def test_empty_vectors_have_no_paired_channels():
    with pytest.raises(ChannelMapError, match="no paired channels"):
        pair_channels([], [])


def test_map_pairs_a_6d_leader_with_a_7d_follower():
    leader = ["waist", "shoulder", "elbow", "wrist_angle", "wrist_rotate", "gripper"]
    follower = ["waist", "shoulder", "shoulder_shadow", "elbow", "wrist_angle", "wrist_rotate"]
    follower.append("gripper_opening")
    cmap = ChannelMap(
        channels=[
            ChannelSpec(name="waist", command="waist", state=0),
            ChannelSpec(name="shoulder", command=1, state="shoulder"),
            ChannelSpec(name="elbow", command="elbow", state="elbow"),
            ChannelSpec(name="wrist_angle", command=3, state=4),
            ChannelSpec(name="wrist_rotate", command=4, state=5),
            ChannelSpec(name="grip", command="gripper", state="gripper_opening", gripper=True),
        ]
    )
    ch = pair_channels(leader, follower, cmap)
    assert ch.command_index.tolist() == [0, 1, 2, 3, 4, 5]
    assert ch.state_index.tolist() == [0, 1, 3, 4, 5, 6]
    assert ch.is_gripper.tolist() == [False] * 5 + [True]
    cmd = np.arange(12.0).reshape(2, 6)
    st = np.arange(14.0).reshape(2, 7) * 10
    c, s = ch.select(cmd, st)
    assert c.shape == s.shape == (2, 6)
    np.testing.assert_array_equal(s[:, 2], st[:, 3])


@pytest.mark.parametrize(
    ("spec", "field", "match"),
    [
        ({"name": "x", "command": "nope", "state": 0}, "channels[0].command", "not a command"),
        ({"name": "x", "command": 0, "state": 9}, "channels[0].state", "out of range"),
    ],
)
def test_map_that_does_not_fit_names_the_field(spec, field, match):
    cmap = ChannelMap(channels=[spec])
    with pytest.raises(ChannelMapError, match=match) as err:
        pair_channels(["a", "b"], ["a", "b"], cmap, file="map.yaml")
    assert err.value.field == field
    assert err.value.file == "map.yaml"


def test_map_using_one_coordinate_twice_is_refused():
    cmap = ChannelMap(
        channels=[
            {"name": "x", "command": 0, "state": 0},
            {"name": "y", "command": 1, "state": 0},
        ]
    )
    with pytest.raises(ChannelMapError, match="same state coordinate") as err:
        pair_channels(["a", "b"], ["a", "b"], cmap)
    assert err.value.field == "channels[1].state"


def test_channel_map_loads_yaml_and_json(tmp_path):
    yml = tmp_path / "map.yaml"
    yml.write_text(
        "channels:\n"
        "  - {name: left_waist, command: left_waist, state: left_waist, arm: left}\n"
        "  - {name: left_gripper, command: 1, state: 1, gripper: true}\n"
    )
    cmap = load_channel_map(yml)
    assert cmap.channels[1].command == 1
    assert cmap.channels[1].resolved_gripper is True
    js = tmp_path / "map.json"
    js.write_text(json.dumps(cmap.model_dump()))
    assert load_channel_map(js) == cmap


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("channels:\n  - {name: a, command: 0, state: 0, colour: red}\n", "channels.0.colour"),
        ("channels:\n  - {name: a, command: -1, state: 0}\n", "channels.0.command"),
        ("channels: []\n", "channels"),
        (
            "channels:\n  - {name: a, command: 0, state: 0}\n  - {name: a, command: 1, state: 1}\n",
            "channels",
        ),
    ],
)
def test_bad_channel_map_file_names_file_and_field(tmp_path, text, field):
    path = tmp_path / "map.yaml"
    path.write_text(text)
    with pytest.raises(ChannelMapError) as err:
        load_channel_map(path)
    assert err.value.file == str(path)
    assert err.value.field is not None and err.value.field.startswith(field)
