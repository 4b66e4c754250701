"""The corpus of broken recordings: each gives a typed error naming file, topic and time.

Every file is built here from a good recording (``mcap_ros2`` writer), then
damaged: truncated, bytes flipped in a chunk, a topic dropped, joints renamed,
NaN, empty, duplicate / backwards stamps, a clock jump, an unsupported encoding.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from ingest_helpers import FPS, NS, lag_map, lag_streams, read_dataset
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from synth import write_synthetic_mcap

from csdw_core.cli import run_app
from csdw_core.ingest import errors as E
from csdw_core.ingest import ingest_mcap
from csdw_core.ingest.align import build_episodes
from csdw_core.ingest.errors import McapIngestError
from csdw_core.ingest.mcap_source import read_recording
from csdw_core.ingest.writer import INGEST_META


def _load(path: Path, tm=None):
    tm = tm or lag_map()
    return build_episodes(read_recording(path, tm), tm, FPS)


def _good(path: Path, **kw) -> Path:
    return write_synthetic_mcap(path, lag_streams(), **kw)


def _streams_with(fn) -> list:
    streams = lag_streams()
    fn(streams)
    return streams


def _set_value(streams, k, i, j, v):
    vals = streams[k].values.copy()
    vals[i, j] = v
    streams[k].values = vals


def _set_time(streams, k, i, t):
    times = streams[k].times_ns.copy()
    times[i] = t
    streams[k].times_ns = times


T = lag_streams()[0].times_ns  # frame times of the fixture, ns


def make_truncated(p):
    _good(p)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) * 6 // 10])
    return {"kind": E.TRUNCATED}


def make_corrupt_chunk(p):
    _good(p, compression=CompressionType.NONE)
    data = bytearray(p.read_bytes())
    mid = len(data) // 3
    data[mid : mid + 8] = bytes(b ^ 0xFF for b in data[mid : mid + 8])
    p.write_bytes(bytes(data))
    return {"kind": E.CORRUPT_CHUNK}


def make_corrupt_zstd_chunk(p):
    _good(p)
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 16] = bytes(16)
    p.write_bytes(bytes(data))
    return {"kind": (E.CORRUPT_CHUNK, E.TRUNCATED)}


def make_missing_state(p):
    write_synthetic_mcap(p, lag_streams()[:1])
    return {"kind": E.MISSING_TOPIC, "topic": "/state"}


def make_renamed_joints(p):
    s = lag_streams()
    s[0].names = ["shoulder", "elbow", "wrist"]
    write_synthetic_mcap(p, s)
    return {"kind": E.JOINT_NAMES, "topic": "/cmd", "time": int(T[0])}


def make_nan(p):
    write_synthetic_mcap(p, _streams_with(lambda s: _set_value(s, 1, 40, 1, np.nan)))
    return {"kind": E.NON_FINITE, "topic": "/state", "time": int(T[40])}


def make_empty(p):
    s = lag_streams()
    for st in s:
        st.times_ns = st.times_ns[:0]
        st.values = st.values[:0]
    write_synthetic_mcap(p, s)
    return {"kind": E.EMPTY_EPISODE}


def make_duplicate_stamp(p):
    write_synthetic_mcap(p, _streams_with(lambda s: _set_time(s, 0, 30, int(T[29]))))
    return {"kind": E.DUPLICATE_TIMESTAMP, "topic": "/cmd", "time": int(T[29])}


def make_backwards_stamp(p):
    write_synthetic_mcap(p, _streams_with(lambda s: _set_time(s, 1, 30, int(T[28]))))
    return {"kind": E.BACKWARDS_TIMESTAMP, "topic": "/state", "time": int(T[28])}


def make_clock_jump(p):
    def jump(s):
        times = s[0].times_ns.copy()
        times[50:] += 5 * NS
        s[0].times_ns = times

    write_synthetic_mcap(p, _streams_with(jump))
    return {"kind": E.CLOCK_JUMP, "topic": "/cmd", "time": int(T[50]) + 5 * NS}


def make_unsupported_encoding(p):
    with open(p, "wb") as f:
        w = McapWriter(f)
        w.start(profile="", library="test")
        s_json = w.register_schema("csdw.joint", "jsonschema", b"{}")
        s_cbor = w.register_schema("csdw.joint", "cbor-schema", b"{}")
        cmd = w.register_channel("/cmd", "json", s_json)
        st = w.register_channel("/state", "cbor", s_cbor)
        for t in T[:20]:
            msg = {"name": ["arm_shoulder", "arm_elbow", "arm_wrist"], "position": [0.0, 0.0, 0.0]}
            w.add_message(cmd, log_time=int(t), data=json.dumps(msg).encode(), publish_time=int(t))
            w.add_message(st, log_time=int(t), data=b"\xa0", publish_time=int(t))
        w.finish()
    return {"kind": E.UNSUPPORTED_ENCODING, "topic": "/state", "time": int(T[0])}


CORPUS = {
    "truncated": make_truncated,
    "corrupt_chunk": make_corrupt_chunk,
    "corrupt_zstd_chunk": make_corrupt_zstd_chunk,
    "missing_state": make_missing_state,
    "renamed_joints": make_renamed_joints,
    "nan": make_nan,
    "empty": make_empty,
    "duplicate_stamp": make_duplicate_stamp,
    "backwards_stamp": make_backwards_stamp,
    "clock_jump": make_clock_jump,
    "unsupported_encoding": make_unsupported_encoding,
}


@pytest.mark.parametrize("case", sorted(CORPUS))
def test_each_broken_file_gives_a_typed_error(tmp_path, case):
    path = tmp_path / f"{case}.mcap"
    expect = CORPUS[case](path)
    with pytest.raises(McapIngestError) as err:
        _load(path)
    exc = err.value
    kinds = expect["kind"] if isinstance(expect["kind"], tuple) else (expect["kind"],)
    assert exc.kind in kinds, str(exc)
    assert exc.file == str(path)
    assert str(path) in str(exc)
    if "topic" in expect:
        assert exc.field == expect["topic"]
        assert expect["topic"] in str(exc)
    if "time" in expect:
        assert exc.time_ns == expect["time"]
        assert "t=" in str(exc)


def test_good_file_passes_the_same_checks(tmp_path):
    eps = _load(_good(tmp_path / "good.mcap"))
    assert len(eps) == 1 and eps[0].num_frames == 90


def test_header_stamp_time_source_reads_stamps(tmp_path):
    s = lag_streams()
    for st in s:  # stamps a fixed 7 ms before the log times
        st.stamps_ns = st.times_ns - 7_000_000
    path = write_synthetic_mcap(tmp_path / "stamped.mcap", s)
    tm = lag_map(time_source="header_stamp")
    rec = read_recording(path, tm)
    np.testing.assert_array_equal(rec.command[0].times_ns, s[0].times_ns - 7_000_000)


def test_split_by_gap_makes_two_episodes(tmp_path):
    def gap(s):
        for st in s:
            t = st.times_ns.copy()
            t[45:] += 3 * NS
            st.times_ns = t

    path = write_synthetic_mcap(tmp_path / "two.mcap", _streams_with(gap))
    with pytest.raises(McapIngestError) as err:
        _load(path)
    assert err.value.kind == E.CLOCK_JUMP
    eps = _load(path, lag_map(split={"by_gap_s": 1.0}))
    assert [e.num_frames for e in eps] == [45, 45]
    assert [e.segment for e in eps] == [0, 1]


def _corpus_dir(tmp_path: Path, bad: list[str]) -> Path:
    d = tmp_path / "logs"
    d.mkdir()
    _good(d / "a_good.mcap")
    _good(d / "z_good.mcap")
    for case in bad:
        CORPUS[case](d / f"m_{case}.mcap")
    return d


def test_without_skip_bad_nothing_is_written_and_exit_2(tmp_path, capsys):
    d = _corpus_dir(tmp_path, ["nan"])
    mp = tmp_path / "topics.json"
    mp.write_text(lag_map().model_dump_json())
    out = tmp_path / "ds"
    rc = run_app(["ingest", "mcap", str(d), "--map", str(mp), "--out", str(out), "--fps", str(FPS)])
    assert rc == 2
    assert not out.exists()
    assert not any(p.name.startswith(".ds.") for p in tmp_path.iterdir())  # no temp left behind
    err = capsys.readouterr().err
    assert "m_nan.mcap" in err and "/state" in err


def test_with_skip_bad_good_files_are_ingested_and_bad_reported(tmp_path):
    bad = ["truncated", "renamed_joints", "unsupported_encoding"]
    d = _corpus_dir(tmp_path, bad)
    mp = tmp_path / "topics.json"
    mp.write_text(lag_map().model_dump_json())
    out = tmp_path / "ds"
    report_file = tmp_path / "report.json"
    argv = ["ingest", "mcap", str(d / "*.mcap"), "--map", str(mp), "--out", str(out)]
    argv += ["--fps", str(FPS), "--skip-bad", "--report", str(report_file)]
    assert run_app(argv) == 0
    rep = json.loads(report_file.read_text())
    kept = [e for e in rep["episodes"] if e["status"] == "kept"]
    rejected = {e["source"]: e["kind"] for e in rep["episodes"] if e["status"] == "rejected"}
    assert [e["source"] for e in kept] == ["a_good.mcap", "z_good.mcap"]
    assert rejected == {
        "m_truncated.mcap": E.TRUNCATED,
        "m_renamed_joints.mcap": E.JOINT_NAMES,
        "m_unsupported_encoding.mcap": E.UNSUPPORTED_ENCODING,
    }
    data = read_dataset(out)
    assert sorted(set(data["episode_index"].tolist())) == [0, 1]
    meta = json.loads((out / INGEST_META).read_text())
    assert {s["name"] for s in meta["sources"]} >= {"a_good.mcap", "z_good.mcap"}
    good = next(s for s in meta["sources"] if s["name"] == "a_good.mcap")
    import hashlib

    assert good["sha256"] == hashlib.sha256((d / "a_good.mcap").read_bytes()).hexdigest()
    # an existing dataset is never overwritten without --overwrite
    assert run_app(argv) == 2
    assert run_app([*argv, "--overwrite"]) == 0


def test_no_input_is_an_error(tmp_path):
    with pytest.raises(McapIngestError) as err:
        ingest_mcap([str(tmp_path / "*.mcap")], lag_map(), tmp_path / "o", FPS, progress=False)
    assert err.value.kind == E.NO_INPUT
