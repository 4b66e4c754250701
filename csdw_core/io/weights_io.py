"""``weights.parquet`` and ``labels.parquet``: the scoring and label artifacts.

Both are keyed by LeRobot's global frame ``index`` (with ``episode_index`` and
``frame_index`` beside it) and carry their provenance as parquet key-value
metadata, each value a JSON string:

* ``weights.parquet``: ``index, episode_index, frame_index, X, E, r, C_r, C_l,
  C_e, score, weight, hybrid``; metadata ``csdw.threshold``, ``csdw.gamma``,
  ``csdw.percentile``, ``csdw.config_hash``.
* ``labels.parquet``: ``index, episode_index, frame_index`` + one
  ``list<float32>`` column per target (``action.command``, ``action.state``,
  ``action.hybrid``) + ``hybrid_mask``; metadata ``csdw.threshold``.

Writes are atomic (temp sibling, rename) and refuse an existing file unless
``overwrite=True``; reads raise :class:`~csdw_core.errors.DatasetError` naming
the file and the missing column.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from csdw_core.constants import (
    EPISODE_INDEX,
    FRAME_INDEX,
    HYBRID_MASK,
    INDEX,
    WEIGHT_COLUMNS,
)
from csdw_core.errors import DatasetError
from csdw_core.io.atomic import atomic_path

KEY_COLUMNS = (INDEX, EPISODE_INDEX, FRAME_INDEX)
WEIGHTS_COLUMNS = (*KEY_COLUMNS, *WEIGHT_COLUMNS, "hybrid")
"""Columns of ``weights.parquet``, in order."""
WEIGHTS_METADATA = ("threshold", "gamma", "percentile", "config_hash")
"""Metadata keys of ``weights.parquet`` (stored as ``csdw.<key>``)."""
META_PREFIX = "csdw."


def _meta_bytes(meta: Mapping[str, Any]) -> dict[bytes, bytes]:
    return {f"{META_PREFIX}{k}".encode(): json.dumps(v).encode() for k, v in meta.items()}


def _read_meta(schema: pa.Schema, path: Path) -> dict[str, Any]:
    out = {}
    for k, v in (schema.metadata or {}).items():
        key = k.decode()
        if key.startswith(META_PREFIX):
            try:
                out[key.removeprefix(META_PREFIX)] = json.loads(v.decode())
            except json.JSONDecodeError as exc:
                raise DatasetError(
                    f"metadata {key} is not JSON: {exc}", file=path, field=key
                ) from exc
    return out


def _require(columns: list[str], required: tuple[str, ...], path: Path | str | None) -> None:
    for col in required:
        if col not in columns:
            raise DatasetError(
                f"column {col!r} is missing (need {list(required)})", file=path, field=col
            )


def _keys(frame_table: pd.DataFrame) -> dict[str, np.ndarray]:
    return {k: frame_table[k].to_numpy(dtype=np.int64) for k in KEY_COLUMNS}


def write_weights(
    path: str | Path,
    frame_table: pd.DataFrame,
    *,
    threshold: float,
    gamma: float,
    percentile: float,
    config_hash: str,
    overwrite: bool = False,
) -> Path:
    """Write ``weights.parquet`` atomically, rows sorted by ``index``.

    Args:
        path: the output file.
        frame_table: one row per frame with :data:`WEIGHTS_COLUMNS` (extra columns
            are dropped).
        threshold: the Hybrid threshold on ``score``.
        gamma: the weight scale of ``w_t = 1 + gamma * score_t``.
        percentile: the percentile of training scores that gave ``threshold``.
        config_hash: :meth:`CsdwConfig.config_hash` of the scoring config.
        overwrite: replace an existing file.

    Raises:
        DatasetError: a required column is missing (``field``), or ``index`` repeats.
        OutputExistsError: ``path`` exists and ``overwrite`` is False.
    """
    path = Path(path)
    _require(list(frame_table.columns), WEIGHTS_COLUMNS, path)
    table = frame_table.loc[:, list(WEIGHTS_COLUMNS)].sort_values(INDEX, kind="stable")
    if table[INDEX].duplicated().any():
        dup = int(table[INDEX][table[INDEX].duplicated()].iloc[0])
        raise DatasetError(f"frame index {dup} appears twice", file=path, field=INDEX)
    arrays = {k: pa.array(v) for k, v in _keys(table).items()}
    for col in WEIGHT_COLUMNS:
        arrays[col] = pa.array(table[col].to_numpy(dtype=np.float64))
    arrays["hybrid"] = pa.array(table["hybrid"].to_numpy(dtype=bool))
    meta = {
        "threshold": float(threshold),
        "gamma": float(gamma),
        "percentile": float(percentile),
        "config_hash": str(config_hash),
    }
    pa_table = pa.table(arrays).replace_schema_metadata(_meta_bytes(meta))
    with atomic_path(path, overwrite=overwrite) as tmp:
        pq.write_table(pa_table, tmp)
    return path


def _open(path: Path, what: str) -> pa.Table:
    if not path.is_file():
        raise DatasetError(f"{what} file {path} does not exist", file=path)
    try:
        return pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DatasetError(f"cannot read {what} file: {exc}", file=path) from exc


def read_weights(path: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read ``weights.parquet`` -> (frame table, metadata).

    The metadata dict holds ``threshold``, ``gamma``, ``percentile`` and
    ``config_hash``. Raises :class:`DatasetError` naming the file and the missing
    column or metadata key.
    """
    path = Path(path)
    table = _open(path, "weights")
    _require(table.column_names, WEIGHTS_COLUMNS, path)
    meta = _read_meta(table.schema, path)
    for key in WEIGHTS_METADATA:
        if key not in meta:
            raise DatasetError(
                f"metadata csdw.{key} is missing", file=path, field=f"{META_PREFIX}{key}"
            )
    return table.to_pandas(), meta


def _list_column(values: np.ndarray) -> pa.Array:
    """``(N, D)`` -> ``list<float32>`` (or ``list<bool>``) column."""
    n, d = values.shape
    offsets = pa.array(np.arange(0, n * d + 1, d, dtype=np.int32))
    flat = values.reshape(-1)
    child = (
        pa.array(flat.astype(bool)) if values.dtype == bool else pa.array(flat.astype(np.float32))
    )
    return pa.ListArray.from_arrays(offsets, child)


@dataclass
class LabelTable:
    """The contents of ``labels.parquet``.

    Attributes:
        index: ``(N,)`` global frame indices (LeRobot ``index``).
        episode_index: ``(N,)``.
        frame_index: ``(N,)``.
        targets: target name (``action.command``, ``action.state``, ``action.hybrid``)
            -> ``(N, D_u)`` float32.
        hybrid_mask: ``(N,)`` or ``(N, D_u)`` bool: where Hybrid takes command targets.
        metadata: ``threshold`` and any other ``csdw.*`` keys.
    """

    index: np.ndarray
    episode_index: np.ndarray
    frame_index: np.ndarray
    targets: dict[str, np.ndarray]
    hybrid_mask: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)


def write_labels(
    path: str | Path,
    keys: pd.DataFrame | Mapping[str, np.ndarray],
    targets: Mapping[str, np.ndarray],
    hybrid_mask: np.ndarray,
    *,
    threshold: float,
    metadata: Mapping[str, Any] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``labels.parquet`` atomically.

    Args:
        path: the output file.
        keys: ``index``, ``episode_index``, ``frame_index`` columns, ``(N,)`` each.
        targets: target name -> ``(N, D_u)`` array, one ``list<float32>`` column each.
        hybrid_mask: ``(N,)`` bool column, or ``(N, D_u)`` stored as ``list<bool>``.
        threshold: the Hybrid threshold (``csdw.threshold``).
        metadata: extra ``csdw.*`` metadata (JSON-serialisable values).
        overwrite: replace an existing file.
    """
    path = Path(path)
    cols = list(keys.columns) if isinstance(keys, pd.DataFrame) else list(keys)
    _require(cols, KEY_COLUMNS, path)
    key_arrays = {k: np.asarray(keys[k], dtype=np.int64) for k in KEY_COLUMNS}
    n = len(key_arrays[INDEX])
    arrays: dict[str, pa.Array] = {k: pa.array(v) for k, v in key_arrays.items()}
    for name, values in targets.items():
        values = np.asarray(values)
        if values.ndim != 2 or values.shape[0] != n:
            raise DatasetError(
                f"target {name!r} has shape {values.shape}, expected ({n}, D)",
                file=path,
                field=name,
            )
        arrays[name] = _list_column(values)
    mask = np.asarray(hybrid_mask, dtype=bool)
    if mask.shape[0] != n or mask.ndim not in (1, 2):
        raise DatasetError(
            f"hybrid_mask has shape {mask.shape}, expected ({n},) or ({n}, D)",
            file=path,
            field=HYBRID_MASK,
        )
    arrays[HYBRID_MASK] = pa.array(mask) if mask.ndim == 1 else _list_column(mask)
    meta = {"threshold": float(threshold), **dict(metadata or {})}
    table = pa.table(arrays).replace_schema_metadata(_meta_bytes(meta))
    with atomic_path(path, overwrite=overwrite) as tmp:
        pq.write_table(table, tmp)
    return path


def write_label_table(path: str | Path, table: LabelTable, *, overwrite: bool = False) -> Path:
    """Write a :class:`LabelTable` (e.g. from the labels stage, :mod:`csdw_core.pipeline.stages.labels`)."""
    meta = dict(table.metadata)
    if "threshold" not in meta:
        raise DatasetError("label metadata lacks 'threshold'", file=path, field="csdw.threshold")
    threshold = meta.pop("threshold")
    keys = {INDEX: table.index, EPISODE_INDEX: table.episode_index, FRAME_INDEX: table.frame_index}
    return write_labels(
        path,
        keys,
        table.targets,
        table.hybrid_mask,
        threshold=threshold,
        metadata=meta,
        overwrite=overwrite,
    )


def _list_to_2d(col: pa.ChunkedArray, n: int, *, path: Path, name: str) -> np.ndarray:
    arr = col.combine_chunks()
    if not (pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type)):
        return arr.to_numpy(zero_copy_only=False)
    flat = arr.flatten().to_numpy(zero_copy_only=False)
    if n and flat.size % n:
        raise DatasetError("rows of unequal length", file=path, field=name)
    return flat.reshape(n, -1) if n else flat.reshape(0, 0)


def read_labels(path: str | Path) -> LabelTable:
    """Read ``labels.parquet``; :class:`DatasetError` naming the file and missing column."""
    path = Path(path)
    table = _open(path, "labels")
    _require(table.column_names, (*KEY_COLUMNS, HYBRID_MASK), path)
    meta = _read_meta(table.schema, path)
    if "threshold" not in meta:
        raise DatasetError("metadata csdw.threshold is missing", file=path, field="csdw.threshold")
    n = table.num_rows
    targets = {
        name: _list_to_2d(table.column(name), n, path=path, name=name).astype(np.float32)
        for name in table.column_names
        if name not in (*KEY_COLUMNS, HYBRID_MASK)
    }
    mask = _list_to_2d(table.column(HYBRID_MASK), n, path=path, name=HYBRID_MASK).astype(bool)
    return LabelTable(
        index=table.column(INDEX).to_numpy(),
        episode_index=table.column(EPISODE_INDEX).to_numpy(),
        frame_index=table.column(FRAME_INDEX).to_numpy(),
        targets=targets,
        hybrid_mask=mask,
        metadata=meta,
    )
