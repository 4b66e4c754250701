"""Sidecar MCAP (``csdw score --sidecar-mcap``): weights on the source log's clock, for Foxglove."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader

from csdw_core.cli.app import run_app
from csdw_core.errors import DatasetError
from csdw_core.io.sidecar import (
    CHANNEL_TERMS,
    TERMS,
    TOPIC_HYBRID,
    TOPIC_TERMS,
    TOPIC_WEIGHT,
    frame_times_ns,
    write_sidecars,
)
from csdw_core.io.weights_io import read_weights, write_weights

NS = 1_000_000_000


def _messages(path, topic):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        return [
            (msg.log_time, msg.publish_time, json.loads(msg.data), schema, channel)
            for schema, channel, msg in reader.iter_messages(topics=[topic])
        ]


def _source_start(log, topic_map) -> tuple[int, int, int]:
    """(frame-0 time, first, last message time) of a log, from its own messages.

    Frame 0 is when every command and state topic has begun (log time).
    """
    topics = [s["topic"] for s in (*topic_map["command"], *topic_map["state"])]
    first: dict[str, int] = {}
    lo, hi = None, None
    with open(log, "rb") as fh:
        for _, channel, msg in make_reader(fh).iter_messages():
            lo = msg.log_time if lo is None else min(lo, msg.log_time)
            hi = msg.log_time if hi is None else max(hi, msg.log_time)
            if channel.topic in topics:
                first.setdefault(channel.topic, msg.log_time)
    assert set(first) == set(topics)
    return max(first.values()), lo, hi


def test_sidecar_times_are_the_source_frames_and_values_the_weights(scored):
    table, meta = read_weights(scored.weights)
    ingest = json.loads((scored.dataset / "meta" / "csdw_ingest.json").read_text())
    kept = {e["source"]: e for e in ingest["report"]["episodes"] if e["status"] == "kept"}
    assert sorted(p.name for p in scored.sidecars.iterdir()) == [
        "take0.csdw.mcap",
        "take1.csdw.mcap",
    ]
    for log in scored.logs:
        side = scored.sidecars / (log.stem + ".csdw.mcap")
        ep = kept[log.name]["episode_index"]
        rows = table[table["episode_index"] == ep].sort_values("frame_index")
        n = len(rows)
        assert n == kept[log.name]["num_frames"] > 30
        t0, first, last = _source_start(log, scored.topic_map)
        want_ns = [t0 + round(k * NS / 30) for k in range(n)]

        weight = _messages(side, TOPIC_WEIGHT)
        assert [m[0] for m in weight] == want_ns  # log time = the source frame's time
        assert [m[1] for m in weight] == want_ns
        assert first <= weight[0][0] and weight[-1][0] <= last  # inside the bag's span
        assert [m[2]["frame_index"] for m in weight] == list(range(n))
        assert {m[2]["episode_index"] for m in weight} == {ep}
        np.testing.assert_array_equal([m[2]["weight"] for m in weight], rows["weight"])
        np.testing.assert_array_equal([m[2]["score"] for m in weight], rows["score"])
        assert weight[0][3].encoding == "jsonschema" and weight[0][4].message_encoding == "json"
        assert json.loads(weight[0][3].data)["properties"]["weight"]["type"] == "number"

        terms = _messages(side, TOPIC_TERMS)
        assert [m[0] for m in terms] == want_ns
        for term in TERMS:
            np.testing.assert_array_equal([m[2][term] for m in terms], rows[term])
        # per-channel values: pooled with the config's rule (max) over channels they give X, E, r
        names = [c["name"] for c in terms[0][2]["channels"]]
        assert "left_shoulder" in names and len(names) == 14
        for term in CHANNEL_TERMS:
            per = np.array([[c[term] for c in m[2]["channels"]] for m in terms])
            assert per.shape == (n, 14)
            np.testing.assert_allclose(per.max(axis=1), rows[term], rtol=0, atol=1e-12)

        hybrid = _messages(side, TOPIC_HYBRID)
        assert [m[0] for m in hybrid] == want_ns
        assert [m[2]["hybrid"] for m in hybrid] == rows["hybrid"].tolist()
        assert {m[2]["threshold"] for m in hybrid} == {meta["threshold"]}

        with open(side, "rb") as fh:
            records = list(make_reader(fh).iter_metadata())
        info = {r.name: r.metadata for r in records}["csdw"]
        assert info["source"] == log.name
        assert info["config_hash"] == meta["config_hash"]
        src_sha = {s["name"]: s["sha256"] for s in ingest["sources"]}[log.name]
        assert info["source_sha256"] == src_sha


def test_frame_times_match_the_ingest_grid():
    from csdw_core.ingest.align import frame_grid
    from csdw_core.ingest.writer import INGEST_META
    from csdw_core.io import sidecar

    assert sidecar.INGEST_META == INGEST_META
    for fps in (7, 15, 30, 50, 60):
        for t0 in (0, 1_700_000_000_001_506_770, 999):
            grid = frame_grid(t0, t0 + 3 * NS, fps)
            np.testing.assert_array_equal(frame_times_ns(t0, len(grid), fps), grid)


def test_not_from_mcap_is_refused_before_scoring(tmp_path, capsys):
    from lerobot_builders import make_lerobot_dataset, tracking_episode

    ds = make_lerobot_dataset(tmp_path / "lr", [tracking_episode(40, 2, seed=s) for s in (0, 1)])
    out = tmp_path / "w.parquet"
    code = run_app(
        ["score", str(ds), "--calibration", str(tmp_path / "c.json"), "--out", str(out),
         "--sidecar-mcap", str(tmp_path / "side")]
    )  # fmt: skip
    assert code == 2
    err = "".join(capsys.readouterr().err.split())  # rich wraps the message
    assert "notingestedfromMCAP" in err and "field=source_kind" in err
    assert not out.exists() and not (tmp_path / "side").exists()


def test_lerobot_ingest_is_refused_naming_the_source_kind(scored, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(scored.dataset, ds)
    meta = ds / "meta" / "csdw_ingest.json"
    body = json.loads(meta.read_text())
    body["source_kind"] = "lerobot"
    meta.write_text(json.dumps(body))
    with pytest.raises(DatasetError) as exc:
        write_sidecars(ds, scored.weights, tmp_path / "side")
    assert exc.value.field == "source_kind" and exc.value.file == str(meta)


def test_dataset_ingested_without_start_times_names_episode_and_field(scored, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(scored.dataset, ds)
    meta = ds / "meta" / "csdw_ingest.json"
    body = json.loads(meta.read_text())
    del body["report"]["episodes"][1]["t_start_ns"]  # as written before start times were kept
    meta.write_text(json.dumps(body))
    with pytest.raises(DatasetError) as exc:
        write_sidecars(ds, scored.weights, tmp_path / "side")
    assert exc.value.episode == body["report"]["episodes"][1]["episode_index"]
    assert exc.value.field == "report.episodes.t_start_ns"
    assert not list((tmp_path).glob("side/*"))  # nothing half-written
    # a malformed start time is refused the same way
    body["report"]["episodes"][1]["t_start_ns"] = -5
    meta.write_text(json.dumps(body))
    with pytest.raises(DatasetError, match="t_start_ns"):
        write_sidecars(ds, scored.weights, tmp_path / "side")


def test_weights_of_another_dataset_are_refused(scored, tmp_path):
    table, meta = read_weights(scored.weights)
    shifted = table.copy()
    shifted["episode_index"] = shifted["episode_index"] + 7
    bad = write_weights(tmp_path / "w.parquet", shifted, **{k: meta[k] for k in
                        ("threshold", "gamma", "percentile", "config_hash")})  # fmt: skip
    with pytest.raises(DatasetError) as exc:
        write_sidecars(scored.dataset, bad, tmp_path / "side")
    assert exc.value.episode == 7 and exc.value.field == "episode_index"
    assert exc.value.file == str(bad)
    # a weight outside [1, 1 + gamma] is refused, naming the column
    broken = table.copy()
    broken.loc[broken.index[3], "weight"] = np.inf
    bad = write_weights(tmp_path / "w2.parquet", broken, **{k: meta[k] for k in
                        ("threshold", "gamma", "percentile", "config_hash")})  # fmt: skip
    with pytest.raises(DatasetError) as exc:
        write_sidecars(scored.dataset, bad, tmp_path / "side")
    assert exc.value.field == "weight"
    assert not (tmp_path / "side").exists()


def test_existing_sidecar_is_refused_unless_overwrite(scored, tmp_path):
    side = tmp_path / "side"
    first = write_sidecars(scored.dataset, scored.weights, side)
    assert sorted(first) == ["take0.mcap", "take1.mcap"]
    before = {p: p.read_bytes() for p in first.values()}
    table, _ = read_weights(scored.weights)
    one = tmp_path / "one.parquet"
    # only episode 0 scored: only its log gets a sidecar; the existing one is refused
    _, meta = read_weights(scored.weights)
    write_weights(one, table[table["episode_index"] == 0], **{k: meta[k] for k in
                  ("threshold", "gamma", "percentile", "config_hash")})  # fmt: skip
    code = run_app(
        ["score", str(scored.dataset), "--calibration", str(scored.calibration), "--out",
         str(tmp_path / "w.parquet"), "--sidecar-mcap", str(side)]
    )  # fmt: skip
    assert code == 2 and not (tmp_path / "w.parquet").exists()
    assert {p: p.read_bytes() for p in first.values()} == before
    again = write_sidecars(scored.dataset, one, side, overwrite=True)
    assert list(again) == ["take0.mcap"]
    assert len(_messages(again["take0.mcap"], TOPIC_WEIGHT)) == int(
        (table["episode_index"] == 0).sum()
    )
    assert sorted(p.name for p in side.iterdir()) == ["take0.csdw.mcap", "take1.csdw.mcap"]
    assert pd.Series([p.name for p in side.iterdir()]).str.startswith(".").sum() == 0


@pytest.mark.slow
def test_simulated_log_sidecar_is_on_the_log_clock(tmp_path):
    """A real simulated teleop log (``csdw simulate``'s recorder) through ingest, score and sidecar."""
    pytest.importorskip("mujoco")
    import yaml

    from csdw_core.ingest import ingest_mcap
    from csdw_core.sim.recorder import record_episodes

    logs = record_episodes("cable_insertion", [0], tmp_path / "logs", progress=False)
    topic_map = yaml.safe_load((tmp_path / "logs" / "topics.yaml").read_text())
    ds = tmp_path / "ds"
    ingest_mcap(logs, tmp_path / "logs" / "topics.yaml", ds, 30, progress=False)
    calib, weights, side = tmp_path / "c.json", tmp_path / "w.parquet", tmp_path / "side"
    assert run_app(["calibrate", str(ds), "--out", str(calib)]) == 0
    argv = ["score", str(ds), "--calibration", str(calib), "--out", str(weights)]
    assert run_app([*argv, "--sidecar-mcap", str(side)]) == 0
    table, _ = read_weights(weights)
    sidecar = side / (logs[0].stem + ".csdw.mcap")
    t0, first, last = _source_start(logs[0], topic_map)
    msgs = _messages(sidecar, TOPIC_WEIGHT)
    assert len(msgs) == len(table) > 100
    assert [m[0] for m in msgs] == [t0 + round(k * NS / 30) for k in range(len(table))]
    assert first <= msgs[0][0] and msgs[-1][0] <= last
    np.testing.assert_array_equal(
        [m[2]["weight"] for m in msgs], table.sort_values("index")["weight"]
    )
    assert table["weight"].max() > 1.0
