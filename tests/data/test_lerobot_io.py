"""Reading LeRobot datasets (v3.0 through lerobot, v2.1 from its layout)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from lerobot_builders import make_lerobot_dataset, tracking_episode

from csdw_core.channels import ChannelMap
from csdw_core.errors import ChannelMapError, ConfigError, DatasetError
from csdw_core.io.lerobot_io import (
    feature_names,
    iter_episode_frames,
    paired_episodes,
    parse_episode_spec,
    read_info,
    read_parquet,
    split_episodes,
)

NAMES = ["left_waist", "left_elbow", "left_gripper"]


def _episodes(lengths, channels=3, seed=0):
    return [tracking_episode(n, channels, seed=seed + i) for i, n in enumerate(lengths)]


@pytest.fixture(scope="module")
def v3_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("v3") / "ds"
    eps = _episodes([12, 7, 9])
    names = {"action": {"motors": NAMES}, "observation.state": [NAMES]}
    make_lerobot_dataset(root, eps, fps=30, names=names)
    return root, eps


@pytest.mark.parametrize(
    ("names", "expected"),
    [
        (["a", "b"], ["a", "b"]),
        ([["a", "b"]], ["a", "b"]),
        ({"motors": ["a", "b"]}, ["a", "b"]),
        ({"left": ["a"], "right": ["b"]}, ["a", "b"]),
        (None, ["0", "1"]),
    ],
)
def test_feature_names_flat_nested_dict(names, expected):
    assert feature_names({"dtype": "float32", "shape": [2], "names": names}) == expected


def test_feature_names_count_must_match_shape():
    with pytest.raises(DatasetError, match="3 names") as err:
        feature_names({"shape": [2], "names": ["a", "b", "c"]}, key="action")
    assert err.value.field == "action"


def test_read_info_v3(v3_dataset):
    root, _eps = v3_dataset
    info = read_info(root)
    assert info.codebase_version == "v3.0"
    assert info.fps == 30
    assert info.num_episodes == 3
    assert info.episode_lengths == {0: 12, 1: 7, 2: 9}
    assert info.num_frames == 28
    assert info.names["action"] == NAMES
    assert info.names["observation.state"] == NAMES
    assert info.tasks == {0: "test task"}


def test_iter_episode_frames_v3_returns_what_was_written(v3_dataset):
    root, eps = v3_dataset
    got = list(iter_episode_frames(root, ["action", "observation.state"]))
    assert [ep for ep, _ in got] == [0, 1, 2]
    offset = 0
    for (_ep, arrays), written in zip(got, eps, strict=True):
        n = len(written["action"])
        assert arrays["action"].shape == (n, 3)
        np.testing.assert_allclose(arrays["action"], written["action"].astype(np.float32))
        np.testing.assert_allclose(
            arrays["observation.state"], written["observation.state"].astype(np.float32)
        )
        np.testing.assert_array_equal(arrays["frame_index"], np.arange(n))
        np.testing.assert_array_equal(arrays["index"], np.arange(offset, offset + n))
        np.testing.assert_allclose(arrays["timestamp"], np.arange(n) / 30, atol=1e-6)
        offset += n


def test_iter_selected_episodes_only(v3_dataset):
    root, _ = v3_dataset
    assert [ep for ep, _ in iter_episode_frames(root, ["action"], episodes=[2, 0])] == [0, 2]
    with pytest.raises(DatasetError) as err:
        list(iter_episode_frames(root, ["action"], episodes=[7]))
    assert err.value.episode == 7


def test_unknown_key_names_the_field(v3_dataset):
    root, _ = v3_dataset
    with pytest.raises(DatasetError, match="no feature") as err:
        list(iter_episode_frames(root, ["observation.velocity"]))
    assert err.value.field == "observation.velocity"
    assert err.value.file.endswith("info.json")


def test_paired_episodes_streams_twice(v3_dataset):
    root, eps = v3_dataset
    channels, source = paired_episodes(root)
    assert channels.names == NAMES
    assert channels.is_gripper.tolist() == [False, False, True]
    first = list(source())
    second = list(source())
    assert [e.episode_index for e in first] == [e.episode_index for e in second] == [0, 1, 2]
    assert first[1].command.shape == (7, 3)
    np.testing.assert_allclose(first[1].state, eps[1]["observation.state"], atol=1e-6)


def test_missing_dataset(tmp_path):
    with pytest.raises(DatasetError, match="does not exist") as err:
        read_info(tmp_path / "nope")
    assert err.value.file == str(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"info\.json is missing"):
        read_info(tmp_path / "empty")


def test_malformed_info_and_unknown_version(tmp_path, v3_dataset):
    root = tmp_path / "ds"
    shutil.copytree(v3_dataset[0], root)
    info = root / "meta/info.json"
    info.write_text("{not json")
    with pytest.raises(DatasetError, match="cannot read") as err:
        read_info(root)
    assert err.value.file == str(info)
    info.write_text(json.dumps({"codebase_version": "v1.6"}))
    with pytest.raises(DatasetError, match="unsupported") as err:
        read_info(root)
    assert err.value.field == "codebase_version"


def test_missing_data_file_names_the_file(tmp_path, v3_dataset):
    root = tmp_path / "ds"
    shutil.copytree(v3_dataset[0], root)
    data = next((root / "data").rglob("*.parquet"))
    data.unlink()
    with pytest.raises(DatasetError, match="missing") as err:
        list(iter_episode_frames(root, ["action"]))
    assert err.value.file == str(data)


def test_nan_and_inf_name_episode_and_field(tmp_path):
    eps = _episodes([6, 6])
    eps[1]["observation.state"][3, 2] = np.nan
    root = make_lerobot_dataset(tmp_path / "ds", eps, names={"action": NAMES})
    out = iter_episode_frames(root, ["action", "observation.state"])
    assert next(out)[0] == 0
    with pytest.raises(DatasetError, match="frame 3") as err:
        next(out)
    assert (err.value.episode, err.value.field) == (1, "observation.state")
    eps[1]["observation.state"][3, 2] = 0.5
    eps[0]["action"][2, 0] = np.inf
    root = make_lerobot_dataset(tmp_path / "ds_inf", eps, names={"action": NAMES})
    with pytest.raises(DatasetError, match="action coordinate 'left_waist' is inf") as err:
        list(iter_episode_frames(root, ["action"]))
    assert err.value.episode == 0


def test_episode_shorter_than_two_frames(tmp_path):
    root = make_lerobot_dataset(tmp_path / "ds", _episodes([5, 1]))
    with pytest.raises(DatasetError, match="at least 2") as err:
        paired_episodes(root)
    assert (err.value.episode, err.value.field) == (1, "length")
    _channels, source = paired_episodes(root, episodes=[0])
    assert [e.num_frames for e in source()] == [5]


def test_leader_6d_follower_7d_needs_a_map(tmp_path):
    rng = np.random.default_rng(3)
    leader = [f"j{i}" for i in range(5)] + ["gripper"]
    follower = [f"j{i}" for i in range(5)] + ["j4_shadow", "gripper"]
    eps = [
        {"action": rng.random((8, 6)), "observation.state": rng.random((8, 7))} for _ in range(2)
    ]
    root = make_lerobot_dataset(
        tmp_path / "ds", eps, names={"action": leader, "observation.state": {"motors": follower}}
    )
    with pytest.raises(ChannelMapError, match="channel map is required") as err:
        paired_episodes(root)
    assert err.value.file.endswith("info.json")
    specs = [{"name": n, "command": n, "state": n} for n in leader]
    channels, source = paired_episodes(root, ChannelMap(channels=specs))
    assert channels.state_index.tolist() == [0, 1, 2, 3, 4, 6]
    ep = next(source())
    np.testing.assert_allclose(ep.state[:, 5], eps[0]["observation.state"][:, 6], atol=1e-6)
    bad = tmp_path / "map.yaml"
    bad.write_text("channels:\n  - {name: g, command: gripper, state: wrist}\n")
    with pytest.raises(ChannelMapError, match="not a state coordinate") as err:
        paired_episodes(root, bad)
    assert (err.value.file, err.value.field) == (str(bad), "channels[0].state")


def test_unknown_command_key(v3_dataset):
    with pytest.raises(DatasetError) as err:
        paired_episodes(v3_dataset[0], command_key="action.leader")
    assert err.value.field == "action.leader"


def test_v21_layout_reads_like_v3(tmp_path):
    eps = _episodes([10, 4, 6], seed=5)
    names = {"action": NAMES, "observation.state": {"motors": NAMES}}
    v21 = make_lerobot_dataset(tmp_path / "v21", eps, names=names, version="v2.1")
    v3 = make_lerobot_dataset(tmp_path / "v3", eps, names=names)
    i21, i3 = read_info(v21), read_info(v3)
    assert i21.codebase_version == "v2.1"
    assert (i21.episode_lengths, i21.names["action"], i21.fps) == (
        i3.episode_lengths,
        i3.names["action"],
        i3.fps,
    )
    keys = ["action", "observation.state"]
    for (e21, a21), (e3, a3) in zip(
        iter_episode_frames(v21, keys), iter_episode_frames(v3, keys), strict=True
    ):
        assert e21 == e3
        for k in [*keys, "index", "frame_index"]:
            np.testing.assert_array_equal(a21[k], a3[k])


@pytest.mark.slow
def test_v21_reader_agrees_with_lerobots_converter(tmp_path):
    """lerobot's own v2.1 -> v3.0 converter, read back through lerobot's metadata."""
    from lerobot.scripts.convert_dataset_v21_to_v30 import convert_dataset

    eps = _episodes([9, 5], seed=9)
    v21 = make_lerobot_dataset(tmp_path / "v21", eps, names={"action": NAMES}, version="v2.1")
    direct = list(iter_episode_frames(v21, ["action", "observation.state"]))
    converted = tmp_path / "converted"
    shutil.copytree(v21, converted)
    convert_dataset(repo_id="test/converted", root=converted, push_to_hub=False)
    assert read_info(converted).codebase_version == "v3.0"
    via_lerobot = list(iter_episode_frames(converted, ["action", "observation.state"]))
    assert [e for e, _ in direct] == [e for e, _ in via_lerobot]
    for (_, a), (_, b) in zip(direct, via_lerobot, strict=True):
        np.testing.assert_array_equal(a["action"], b["action"])
        np.testing.assert_array_equal(a["observation.state"], b["observation.state"])


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("0-3,7", [0, 1, 2, 3, 7]),
        ("8-", [8, 9]),
        ("-1", [0, 1]),
        ("5, 2 ,2", [2, 5]),
        ("all", list(range(10))),
        ("", list(range(10))),
        (None, list(range(10))),
    ],
)
def test_parse_episode_spec(spec, expected):
    assert parse_episode_spec(spec, range(10)) == expected


@pytest.mark.parametrize("spec", ["train", "3-1", "12", "a-b", "1-2-3"])
def test_parse_episode_spec_rejects(spec):
    with pytest.raises(ConfigError) as err:
        parse_episode_spec(spec, range(10))
    assert err.value.field == "--episodes"


def test_read_parquet_selects_exactly_and_refuses_missing_columns(tmp_path):
    """``ParquetFile.read`` drops unknown columns silently and selects by dotted prefix:
    ``read_parquet`` returns the columns asked for, in that order, or raises naming them."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = tmp_path / "f.parquet"
    pq.write_table(
        pa.table(
            {
                "observation.state": [[1.0, 2.0], [3.0, 4.0]],
                "observation.state.extra": [[9.0], [9.0]],
                "episode_index": [0, 0],
            }
        ),
        path,
    )
    got = read_parquet(path, ["episode_index", "observation.state"])
    assert got.column_names == ["episode_index", "observation.state"]
    assert got.column("observation.state").to_pylist() == [[1.0, 2.0], [3.0, 4.0]]
    assert read_parquet(path).num_columns == 3
    with pytest.raises(KeyError, match="action"):
        read_parquet(path, ["action", "episode_index"])


def test_data_file_without_a_column_names_file_and_episode(tmp_path, v3_dataset):
    import pyarrow.parquet as pq

    root = tmp_path / "ds"
    shutil.copytree(v3_dataset[0], root)
    data = sorted((root / "data").rglob("*.parquet"))[0]
    table = pq.read_table(data)
    pq.write_table(table.drop_columns(["action"]), data)
    with pytest.raises(DatasetError, match="action") as err:
        list(iter_episode_frames(root, ["action"]))
    assert err.value.file == str(data) and err.value.episode is not None


def test_split_episodes_keeps_file_order_and_finds_every_episode():
    import pyarrow as pa

    # interleaved episodes (a v3.0 file may hold many), frame order scrambled within each
    table = pa.table({"episode_index": [5, 2, 5, 2, 5, 9], "frame_index": [2, 1, 0, 0, 1, 0]})
    got = dict(split_episodes(table, [2, 5, 7, 9]))
    assert got[2].column("frame_index").to_pylist() == [1, 0]  # file order, not sorted
    assert got[5].column("frame_index").to_pylist() == [2, 0, 1]
    assert got[7].num_rows == 0 and got[9].num_rows == 1
    one = pa.table({"episode_index": [3, 3], "frame_index": [0, 1]})
    assert next(split_episodes(one, [3]))[1] is one  # v2.1: the file is the episode
