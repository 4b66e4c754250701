"""weights.parquet / labels.parquet: schema, metadata, atomic writes, typed errors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from csdw_core.errors import DatasetError, OutputExistsError
from csdw_core.io.weights_io import (
    WEIGHTS_COLUMNS,
    LabelTable,
    read_labels,
    read_weights,
    weights_summary,
    write_label_table,
    write_labels,
    write_weights,
)

META = {"threshold": 0.125, "gamma": 1.5, "percentile": 60.0, "config_hash": "abc123def456"}


def _table(n=7, seed=0):
    rng = np.random.default_rng(seed)
    score = rng.random(n)
    df = pd.DataFrame(
        {
            "index": np.arange(n)[::-1] + 100,
            "episode_index": np.repeat([3, 4], [3, n - 3]),
            "frame_index": np.r_[np.arange(3), np.arange(n - 3)],
            **{c: rng.random(n) for c in ("X", "E", "r", "C_r", "C_l", "C_e")},
            "score": score,
            "weight": 1 + 1.5 * score,
            "hybrid": score >= 0.125,
            "extra": np.zeros(n),
        }
    )
    return df


def test_weights_roundtrip_schema_and_metadata(tmp_path):
    path = tmp_path / "weights.parquet"
    df = _table()
    write_weights(path, df, **META)
    back, meta = read_weights(path)
    assert list(back.columns) == list(WEIGHTS_COLUMNS)
    assert meta == META
    assert back["index"].is_monotonic_increasing
    expected = df.sort_values("index").reset_index(drop=True)[list(WEIGHTS_COLUMNS)]
    pd.testing.assert_frame_equal(back, expected, check_dtype=False)
    schema = pq.read_schema(path)
    assert schema.field("hybrid").type == "bool"
    assert schema.field("index").type == "int64"
    raw = {k.decode(): v.decode() for k, v in schema.metadata.items()}
    assert raw["csdw.threshold"] == "0.125"
    assert raw["csdw.config_hash"] == '"abc123def456"'


def test_weights_refuse_overwrite_and_missing_columns(tmp_path):
    path = tmp_path / "weights.parquet"
    write_weights(path, _table(), **META)
    before = path.read_bytes()
    with pytest.raises(OutputExistsError):
        write_weights(path, _table(seed=1), **META)
    assert path.read_bytes() == before
    write_weights(path, _table(seed=1), **META, overwrite=True)
    assert path.read_bytes() != before
    other = tmp_path / "other.parquet"
    with pytest.raises(DatasetError) as err:
        write_weights(other, _table().drop(columns=["C_e"]), **META)
    assert err.value.field == "C_e"
    assert not other.exists()
    assert list(tmp_path.iterdir()) == [path]  # no temp file left behind


def test_read_weights_errors_name_file_and_column(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        read_weights(tmp_path / "none.parquet")
    path = tmp_path / "w.parquet"
    _table().drop(columns=["hybrid"]).to_parquet(path)
    with pytest.raises(DatasetError) as err:
        read_weights(path)
    assert (err.value.file, err.value.field) == (str(path), "hybrid")
    _table().to_parquet(path)
    with pytest.raises(DatasetError) as err:
        read_weights(path)
    assert err.value.field == "csdw.threshold"


def test_labels_roundtrip(tmp_path):
    n, d = 5, 4
    rng = np.random.default_rng(2)
    keys = pd.DataFrame(
        {"index": np.arange(n), "episode_index": np.zeros(n, int), "frame_index": np.arange(n)}
    )
    targets = {k: rng.random((n, d)) for k in ("action.command", "action.state", "action.hybrid")}
    mask = np.array([True, False, True, False, False])
    path = write_labels(tmp_path / "labels.parquet", keys, targets, mask, threshold=0.3)
    schema = pq.read_schema(path)
    field_type = schema.field("action.state").type
    assert field_type.num_fields == 1 and str(field_type.value_type) == "float"
    lt = read_labels(path)
    assert lt.metadata["threshold"] == 0.3
    np.testing.assert_array_equal(lt.hybrid_mask, mask)
    for k, v in targets.items():
        np.testing.assert_allclose(lt.targets[k], v.astype(np.float32))
    again = write_label_table(tmp_path / "again.parquet", lt)
    assert read_labels(again).targets.keys() == lt.targets.keys()
    with pytest.raises(DatasetError) as err:
        write_labels(tmp_path / "bad.parquet", keys, {"action.state": np.zeros((3, d))}, mask,
                     threshold=0.0)  # fmt: skip
    assert err.value.field == "action.state"
    assert not (tmp_path / "bad.parquet").exists()


def test_label_table_requires_threshold(tmp_path):
    lt = LabelTable(
        index=np.arange(2),
        episode_index=np.zeros(2, int),
        frame_index=np.arange(2),
        targets={},
        hybrid_mask=np.zeros(2, bool),
    )
    with pytest.raises(DatasetError):
        write_label_table(tmp_path / "l.parquet", lt)


def test_weights_summary_streams_row_groups_and_matches_pandas(tmp_path):
    """``csdw score``'s summary line, read one row group at a time, equals the whole-table figures."""
    path = tmp_path / "w.parquet"
    df = _table(n=2000, seed=3)
    df["episode_index"] = np.repeat(np.arange(40), 50)
    write_weights(path, df, **META)
    small = tmp_path / "w_groups.parquet"
    pq.write_table(pq.read_table(path), small, row_group_size=64)  # many row groups
    assert pq.ParquetFile(small).num_row_groups > 10
    got = weights_summary(small)
    w = df["weight"].to_numpy()
    assert got["frames"] == 2000 and got["episodes"] == 40
    assert got["mean_weight"] == pytest.approx(w.mean(), rel=1e-12)
    assert got["share_above_high"] == pytest.approx((w > 1.2).mean())
    assert got["hybrid_share"] == pytest.approx(df["hybrid"].mean())
    bad = tmp_path / "bad.parquet"
    pq.write_table(pq.read_table(path).drop_columns(["hybrid"]), bad)
    with pytest.raises(DatasetError, match="hybrid") as err:
        weights_summary(bad)
    assert err.value.file == str(bad) and err.value.field == "hybrid"
    (tmp_path / "junk.parquet").write_bytes(b"not parquet")
    with pytest.raises(DatasetError, match="cannot read"):
        weights_summary(tmp_path / "junk.parquet")
