"""Malformed v2.1/v3.0 metadata and paths leaving the dataset root are refused (issue 11, items 9
and 10), and reading a dataset does not import lerobot (issue 10, item 8)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest
from lerobot_builders import make_lerobot_dataset, tracking_episode

from csdw_core.errors import DatasetError
from csdw_core.io.lerobot_io import iter_episode_frames, paired_episodes, read_info


@pytest.fixture(scope="module", params=["v3.0", "v2.1"])
def dataset(request, tmp_path_factory):
    root = tmp_path_factory.mktemp(request.param.replace(".", "")) / "ds"
    eps = [tracking_episode(10, 3, seed=i) for i in range(2)]
    return make_lerobot_dataset(root, eps, version=request.param)


def _edit_info(src, dst, **changes):
    shutil.copytree(src, dst)
    path = dst / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.update(changes)
    path.write_text(json.dumps(info))
    return dst


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"fps": 0}, "fps"),
        ({"fps": "abc"}, "fps"),
        ({"fps": float("nan")}, "fps"),
        ({"features": ["action", "observation.state"]}, "features"),
        ({"data_path": "data/{nope}.parquet"}, "data_path"),
        ({"data_path": "data/{0}.parquet"}, "data_path"),
        ({"data_path": "data/{chunk_index"}, "data_path"),
    ],
)
def test_malformed_info_names_file_and_field(dataset, tmp_path, changes, field):
    root = _edit_info(dataset, tmp_path / "bad", **changes)
    with pytest.raises(DatasetError) as err:
        read_info(root)
    assert err.value.field == field
    assert err.value.file == str(root / "meta" / "info.json")


def test_v21_chunks_size_zero_is_refused(tmp_path):
    src = make_lerobot_dataset(tmp_path / "v21", [tracking_episode(10, 3)], version="v2.1")
    root = _edit_info(src, tmp_path / "bad", chunks_size=0)
    with pytest.raises(DatasetError) as err:
        read_info(root)
    assert err.value.field == "chunks_size"


@pytest.mark.parametrize("template", ["../outside/{episode_index}.parquet", "/etc/{x}.parquet"])
def test_data_path_outside_the_root_is_refused(dataset, tmp_path, template):
    version = json.loads((dataset / "meta" / "info.json").read_text())["codebase_version"]
    if "{x}" in template:
        template = template.replace(
            "{x}", "{chunk_index}" if version == "v3.0" else "{episode_index}"
        )
    elif version == "v3.0":
        template = template.replace("{episode_index}", "{file_index}")
    (tmp_path / "outside").mkdir()
    root = _edit_info(dataset, tmp_path / "bad", data_path=template)
    with pytest.raises(DatasetError, match="outside the dataset root") as err:
        read_info(root)
    assert err.value.field == "data_path"


def test_data_file_symlinked_out_of_the_root_is_refused(dataset, tmp_path):
    root = tmp_path / "bad"
    shutil.copytree(dataset, root)
    info = read_info(root)
    target = info.episode_files[0]
    moved = tmp_path / "elsewhere.parquet"
    shutil.move(target, moved)
    target.symlink_to(moved)
    with pytest.raises(DatasetError, match="outside the dataset root"):
        read_info(root)


def test_negative_episode_length_is_refused(tmp_path):
    src = make_lerobot_dataset(tmp_path / "v21", [tracking_episode(10, 3)], version="v2.1")
    path = src / "meta" / "episodes.jsonl"
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    rows[0]["length"] = -3
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(DatasetError) as err:
        read_info(src)
    assert err.value.field == "length" and err.value.episode == 0


def test_reading_a_v3_dataset_does_not_import_lerobot(dataset):
    code = (
        "import sys\n"
        "from csdw_core.io.lerobot_io import paired_episodes\n"
        f"ch, src = paired_episodes({str(dataset)!r})\n"
        "eps = list(src())\n"
        "assert len(eps) == 2, eps\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('lerobot', 'torch'))\n"
        "print('IMPORTED', bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "IMPORTED []" in out.stdout, out.stdout + out.stderr


def test_direct_v3_reader_matches_lerobots_metadata(dataset):
    info = read_info(dataset)
    if info.codebase_version != "v3.0":
        pytest.skip("lerobot 0.6 reads v3.0 only")
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id="local/ds", root=dataset)
    assert info.fps == meta.fps
    assert info.features == {k: dict(v) for k, v in meta.features.items()}
    eps = meta.episodes.to_dict()
    assert info.episode_lengths == dict(zip(eps["episode_index"], eps["length"], strict=True))
    assert info.tasks == {int(r.task_index): str(t) for t, r in meta.tasks.iterrows()}
    _, src = paired_episodes(dataset)
    assert [e.episode_index for e in src()] == [0, 1]
    assert len(list(iter_episode_frames(info, ["action"]))) == 2


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["ingest", "mcap", "x.mcap", "--map", "m.yaml", "--fps", "30"],
        ["ingest", "lerobot", "/nonexistent", "--out", "/tmp/never"],
        ["calibrate", "/nonexistent", "--out", "/tmp/never.json"],
    ],
)
def test_help_and_argument_errors_import_neither_lerobot_nor_torch(argv):
    code = (
        "import sys\n"
        "from csdw_core.cli import run_app\n"
        f"rc = run_app({argv!r})\n"
        "bad = sorted({m.split('.')[0] for m in sys.modules} & {'lerobot', 'torch'})\n"
        "print('RC', rc, 'IMPORTED', bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "IMPORTED []" in out.stdout, out.stdout + out.stderr
    assert "RC 0" in out.stdout if argv == ["--help"] else "RC 0" not in out.stdout
