"""Rerun recordings (``csdw view``): entities, counts, timelines and values read back from the .rrd."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
import rerun.chunk as rrc

from csdw_core.cli.app import run_app
from csdw_core.io.lerobot_io import iter_episode_frames, read_info
from csdw_core.io.sidecar import TERMS, read_ingest_clocks
from csdw_core.io.weights_io import read_weights

# the SDK only warns when it cannot log a value (and drops it): fail instead
pytestmark = pytest.mark.filterwarnings("error::rerun.error_utils.RerunWarning")


def _entities(path) -> dict[str, list]:
    """Entity path -> the non-static chunks' record batches (properties and static rows left out)."""
    out: dict[str, list] = {}
    for chunk in rrc.RrdReader(path).store().stream():
        if chunk.is_static or chunk.entity_path.startswith("/__"):
            continue
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def _column(batches, name) -> list:
    return [v for b in batches for v in b.column(name).to_pylist()]


def _scalars(batches) -> np.ndarray:
    order = np.argsort(_column(batches, "frame_index"), kind="stable")
    return np.array([v[0] for v in _column(batches, "Scalars:scalars")])[order]


def _statics(path) -> set[str]:
    return {c.entity_path for c in rrc.RrdReader(path).store().stream() if c.is_static}


def test_mcap_episode_recording(scored, tmp_path):
    ep = 1
    out = tmp_path / "ep1.rrd"
    argv = ["view", str(scored.dataset), "--weights", str(scored.weights), "--episode", str(ep)]
    assert run_app([*argv, "--out", str(out)]) == 0
    info = read_info(scored.dataset)
    n = info.episode_lengths[ep]
    table, _ = read_weights(scored.weights)
    rows = table[table["episode_index"] == ep].sort_values("frame_index")
    _, data = next(iter_episode_frames(info, ["action", "observation.state"], [ep]))
    names = info.names["action"]

    ents = _entities(out)
    want = {f"/joints/{j}/{k}" for j in names for k in ("command", "state")}
    want |= {"/csdw/weight", "/csdw/score", "/csdw/hybrid", "/cameras/top"}
    want |= {f"/csdw/terms/{t}" for t in TERMS}
    assert set(ents) == want
    for path, batches in ents.items():
        assert sum(b.num_rows for b in batches) == n, path
        frames = sorted(_column(batches, "frame_index"))
        assert frames == list(range(n)), path
    assert "/csdw/info" in _statics(out)

    np.testing.assert_array_equal(_scalars(ents["/csdw/weight"]), rows["weight"])
    for t in TERMS:
        np.testing.assert_array_equal(_scalars(ents[f"/csdw/terms/{t}"]), rows[t])
    np.testing.assert_array_equal(_scalars(ents["/csdw/hybrid"]), rows["hybrid"].astype(float))
    j = names.index("left_shoulder")  # the state names equal the command names here
    np.testing.assert_allclose(
        _scalars(ents["/joints/left_shoulder/command"]), data["action"][:, j]
    )
    np.testing.assert_allclose(
        _scalars(ents["/joints/left_shoulder/state"]), data["observation.state"][:, j]
    )

    # one timeline: frame_index, the dataset's time and the source log's clock
    weight = ents["/csdw/weight"]
    order = np.argsort(_column(weight, "frame_index"))
    dur = np.array([v.value for v in weight[0].column("time")])[order] / 1e9
    np.testing.assert_allclose(dur, data["timestamp"], atol=1e-6)
    src = np.array(weight[0].column("source_time").cast("int64").to_pylist())[order]
    np.testing.assert_array_equal(src, read_ingest_clocks(scored.dataset).episodes[ep].times_ns())

    # camera frames: the dataset's own encoded images, frame by frame
    cam = ents["/cameras/top"]
    blobs = _column(cam, "EncodedImage:blob")
    cam_frames = _column(cam, "frame_index")
    parquet = pq.read_table(info.episode_files[ep]).to_pydict()
    stored = {
        f: img["bytes"]
        for e, f, img in zip(
            parquet["episode_index"],
            parquet["frame_index"],
            parquet["observation.images.top"],
            strict=True,
        )
        if e == ep
    }
    assert len(stored) == n
    for f, blob in zip(cam_frames, blobs, strict=True):
        assert bytes(blob[0] if isinstance(blob, list) else blob) == stored[f]


def test_lerobot_dataset_recording_without_cameras(tmp_path):
    from lerobot_builders import make_lerobot_dataset, tracking_episode

    ds = make_lerobot_dataset(
        tmp_path / "lr", [tracking_episode(60, 3, seed=s) for s in (0, 1)], fps=20
    )
    calib, weights, out = tmp_path / "c.json", tmp_path / "w.parquet", tmp_path / "ep0.rrd"
    assert run_app(["calibrate", str(ds), "--out", str(calib)]) == 0
    assert run_app(["score", str(ds), "--calibration", str(calib), "--out", str(weights)]) == 0
    argv = ["view", str(ds), "--weights", str(weights), "--episode", "0", "--out", str(out)]
    assert run_app(argv) == 0
    ents = _entities(out)
    assert {e for e in ents if e.startswith("/joints/")} == {
        f"/joints/joint_{i}/{k}" for i in range(3) for k in ("command", "state")
    }
    assert not any(e.startswith("/cameras") for e in ents)
    for batches in ents.values():
        assert sum(b.num_rows for b in batches) == 60
        assert "source_time" not in batches[0].schema.names  # no source log to align with
    table, _ = read_weights(weights)
    rows = table[table["episode_index"] == 0].sort_values("frame_index")
    np.testing.assert_array_equal(_scalars(ents["/csdw/weight"]), rows["weight"])
    dur = np.array([v.value for v in ents["/csdw/weight"][0].column("time")]) / 1e9
    np.testing.assert_allclose(np.sort(dur), np.arange(60) / 20, atol=1e-6)


@pytest.mark.parametrize(
    ("episode", "field", "file_part"), [(9, "episode_index", "meta"), (1, "episode_index", "w")]
)
def test_bad_episode_exits_2_naming_it(scored, tmp_path, capsys, episode, field, file_part):
    weights = scored.weights
    if file_part == "w":  # weights of episode 0 only: episode 1 is in the dataset, not the weights
        from csdw_core.io.weights_io import write_weights

        table, meta = read_weights(scored.weights)
        weights = write_weights(
            tmp_path / "w.parquet",
            table[table["episode_index"] == 0],
            **{k: meta[k] for k in ("threshold", "gamma", "percentile", "config_hash")},
        )
    out = tmp_path / "ep.rrd"
    argv = ["view", str(scored.dataset), "--weights", str(weights), "--episode", str(episode)]
    assert run_app([*argv, "--out", str(out)]) == 2
    err = "".join(capsys.readouterr().err.split())
    assert f"episode={episode}" in err and f"field={field}" in err
    assert (str(weights) if file_part == "w" else "meta") in err
    assert not out.exists() and not list(tmp_path.glob(".ep.rrd*"))


def test_existing_recording_is_refused(scored, tmp_path, capsys):
    out = tmp_path / "ep.rrd"
    out.write_bytes(b"keep")
    argv = ["view", str(scored.dataset), "--weights", str(scored.weights), "--episode", "0"]
    assert run_app([*argv, "--out", str(out)]) == 2
    assert out.read_bytes() == b"keep"
    # --overwrite replaces only a recording csdw made, never a foreign file
    assert run_app([*argv, "--out", str(out), "--overwrite"]) == 2
    assert out.read_bytes() == b"keep"
    out.unlink()
    assert run_app([*argv, "--out", str(out)]) == 0
    assert run_app([*argv, "--out", str(out), "--overwrite", "--no-cameras"]) == 0
    ents = _entities(out)
    assert "/csdw/weight" in ents and not any(e.startswith("/cameras") for e in ents)


@pytest.mark.slow
def test_video_cameras_are_decoded_frame_by_frame(tmp_path):
    """A dataset with an MP4 camera: each frame decoded, close to the same log ingested as PNGs."""
    import io

    from PIL import Image
    from synth import teleop_streams, teleop_topic_map, write_synthetic_mcap

    from csdw_core.ingest import TopicMap, ingest_mcap

    # SVT-AV1 (lerobot's encoder) crashes on very small frames: 64x64 is the smallest used here
    log = write_synthetic_mcap(
        tmp_path / "a.mcap", teleop_streams(1.0, seed=0, image_shape=(64, 64), image_hz=10)
    )
    tm = TopicMap.model_validate(teleop_topic_map(with_images=True))
    for name, videos in (("vid", True), ("png", False)):
        ingest_mcap([log], tm, tmp_path / name, 30, progress=False, use_videos=videos)
    vid = tmp_path / "vid"
    calib, weights = tmp_path / "c.json", tmp_path / "w.parquet"
    assert run_app(["calibrate", str(vid), "--out", str(calib)]) == 0
    assert run_app(["score", str(vid), "--calibration", str(calib), "--out", str(weights)]) == 0
    out = tmp_path / "e.rrd"
    argv = ["view", str(vid), "--weights", str(weights), "--episode", "0", "--out", str(out)]
    assert run_app(argv) == 0
    n = read_info(vid).episode_lengths[0]
    cam = _entities(out)["/cameras/top"]
    frames = _column(cam, "frame_index")
    assert sorted(frames) == list(range(n))
    pngs = pq.read_table(read_info(tmp_path / "png").episode_files[0]).to_pydict()
    png = {
        f: img["bytes"]
        for f, img in zip(pngs["frame_index"], pngs["observation.images.top"], strict=True)
    }
    buffers = _column(cam, "Image:buffer")
    for f, buf in zip(frames, buffers, strict=True):
        got = np.asarray(buf, dtype=np.uint8).reshape(64, 64, 3).astype(float)
        want = np.asarray(Image.open(io.BytesIO(png[f])).convert("RGB"), dtype=float)
        # each synthetic image has a bright green row at its own index: AV1 is lossy, the row is not
        assert got[:, :, 1].mean(axis=1).argmax() == want[:, :, 1].mean(axis=1).argmax(), f
        assert np.abs(got - want).mean() < 8.0, f
    rows = {
        int(np.asarray(b, np.uint8).reshape(64, 64, 3)[:, :, 1].mean(axis=1).argmax())
        for b in buffers
    }
    assert len(rows) > 5  # the frames really change along the episode
