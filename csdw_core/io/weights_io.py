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
``overwrite=True``. :class:`WeightsWriter` streams ``weights.parquet`` row group by
row group as episodes are scored (memory: one row group); reads raise :class:`~csdw_core.errors.DatasetError` naming
the file and the missing column.
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping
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


def read_weights_metadata(path: str | Path) -> dict[str, Any]:
    """The ``csdw.*`` metadata of ``weights.parquet`` (threshold, gamma, ...) without its rows."""
    path = Path(path)
    try:
        schema = pq.read_schema(path)
    except (OSError, pa.ArrowException) as exc:
        raise DatasetError(f"cannot read {path}: {exc}", file=path) from exc
    return _read_meta(schema, path)


def weights_summary(path: str | Path, high: float = 1.2) -> dict[str, Any]:
    """Frames, episodes, mean weight, share above ``high`` and Hybrid share of a weights
    file, read one row group at a time (memory independent of the file's size)."""
    path = Path(path)
    try:
        f = pq.ParquetFile(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DatasetError(f"cannot read weights: {exc}", file=path) from exc
    try:
        _require(f.schema_arrow.names, (EPISODE_INDEX, "weight", "hybrid"), path)
        frames, w_sum, w_high, hybrid = 0, 0.0, 0, 0
        episodes: set[int] = set()
        for batch in f.iter_batches(columns=[EPISODE_INDEX, "weight", "hybrid"]):
            w = batch.column("weight").to_numpy(zero_copy_only=False)
            frames += len(w)
            w_sum += float(w.sum())
            w_high += int((w > high).sum())
            hybrid += int(np.count_nonzero(batch.column("hybrid").to_numpy(zero_copy_only=False)))
            episodes.update(np.unique(batch.column(EPISODE_INDEX).to_numpy()).tolist())
    finally:
        f.close()
    return {
        "frames": frames,
        "episodes": len(episodes),
        "mean_weight": w_sum / frames if frames else float("nan"),
        "share_above_high": w_high / frames if frames else float("nan"),
        "hybrid_share": hybrid / frames if frames else float("nan"),
    }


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


# ---------------------------------------------------------------------------------------
# streaming: weights written row group by row group, Hybrid threshold exact in bounded memory


def _numpy_lerp(n: int, q: float) -> tuple[int, int, Callable[[float, float], float]]:
    """The two order statistics ``np.percentile(x, q)`` interpolates for ``n`` values, and how.

    Reproduces numpy's ``linear`` method (its virtual index, gamma and lerp), so the
    result is bit-identical to ``np.percentile`` on the whole array.
    """
    from numpy.lib import _function_base_impl as nfb

    method = nfb._QuantileMethods["linear"]
    quantile = np.asanyarray(np.true_divide(q, 100))
    virtual = np.asanyarray(method["get_virtual_index"](n, quantile))
    prev = np.floor(virtual)
    if virtual >= n - 1:
        i_prev = i_next = n - 1
    elif virtual < 0:
        i_prev = i_next = 0
    else:
        i_prev, i_next = int(prev), int(prev) + 1
    gamma = nfb._get_gamma(virtual, np.asanyarray(prev), method)

    def lerp(a: float, b: float) -> float:
        return float(nfb._lerp(np.float64(a), np.float64(b), gamma))

    return i_prev, i_next, lerp


def exact_percentile(
    chunks: Callable[[], Iterable[np.ndarray]],
    q: float,
    *,
    exact_capacity: int | None = None,
) -> float:
    """``np.percentile(np.concatenate(list(chunks())), q)``, bit-identical, in bounded memory.

    Two passes over ``chunks()`` (each call yields the ``(n_i,)`` float64 parts
    afresh). Pass 1 feeds a :class:`~csdw_core.calibration.QuantileSketch`; when it
    stayed exact, its values are the answer's input. Otherwise its guaranteed rank
    error ``E`` brackets the two order statistics needed between two held values
    ``a <= x_(k) <= x_(k+1) <= b``, and pass 2 counts the values below ``a``, at
    ``a`` and at ``b`` and keeps those strictly between (at most ``4 E + 2``).
    """
    from csdw_core.calibration import EXACT_CAPACITY, QuantileSketch

    sketch = QuantileSketch(np.float64, exact_capacity=exact_capacity or EXACT_CAPACITY)
    for part in chunks():
        sketch.add(part)
    if sketch.n == 0:
        raise DatasetError("no values to take a percentile of", field="score")
    values, weights = sketch.weighted()
    if weights is None:
        return float(np.percentile(values, q))
    n, err = sketch.n, sketch.rank_error
    i_prev, i_next, lerp = _numpy_lerp(n, q)
    order = np.argsort(values, kind="stable")
    held, cw = values[order], np.cumsum(weights[order])

    def at_sketch_rank(j: int) -> float:
        if j < 0:
            return -np.inf
        if j >= n:
            return np.inf
        return float(held[np.searchsorted(cw, j, side="right")])

    a, b = at_sketch_rank(i_prev - err - 1), at_sketch_rank(i_next + err)
    below = at_a = at_b = 0
    inside: list[np.ndarray] = []
    for part in chunks():
        x = np.asarray(part, dtype=np.float64)
        below += int((x < a).sum())
        at_a += int((x == a).sum())
        if b != a:
            at_b += int((x == b).sum())
        inside.append(x[(x > a) & (x < b)])
    mid = np.sort(np.concatenate(inside)) if inside else np.zeros(0)

    def order_stat(i: int) -> float:
        r = i - below
        if r < 0 or r >= at_a + mid.size + at_b:  # pragma: no cover - guaranteed by the bound
            raise RuntimeError(f"rank {i} outside the bracket [{a}, {b}]")
        if r < at_a:
            return a
        if r < at_a + mid.size:
            return float(mid[r - at_a])
        return b

    return lerp(order_stat(i_prev), order_stat(i_next))


class WeightsWriter:
    """Write ``weights.parquet`` as scoring goes, one row group at a time.

    Rows (without ``hybrid``) go to a staging file beside the output in row groups
    of ``row_group_rows``; on a clean exit the Hybrid threshold is computed exactly
    (:func:`exact_percentile` of the training episodes' scores, of all scores when
    none of them was written) and the rows are copied, row group by row group, into
    the atomic output with ``hybrid`` added. Memory: one row group, not the table.
    The result equals :func:`write_weights` of the whole table (rows sorted by
    ``index``; when the parts arrive out of order the copy sorts them in memory).

    Use::

        with WeightsWriter(path, gamma=..., percentile=..., config_hash=...,
                           train_episodes=calib.episodes) as out:
            for ep in episodes:
                out.write(index, episode_index, frame_index, columns)
        out.threshold

    Raises:
        OutputExistsError: ``path`` exists and ``overwrite`` is False (on entry).
        DatasetError: a column is missing or has the wrong length, a value is not
            finite, or ``index`` repeats; nothing is left at ``path``.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        gamma: float,
        percentile: float,
        config_hash: str,
        train_episodes: Iterable[int],
        positive_only: bool = True,
        overwrite: bool = False,
        row_group_rows: int = 1 << 17,
    ) -> None:
        self.path = Path(path)
        self.gamma = float(gamma)
        self.percentile = float(percentile)
        self.config_hash = str(config_hash)
        self.train = {int(e) for e in train_episodes}
        self.positive_only = bool(positive_only)
        self.overwrite = overwrite
        self.row_group_rows = max(1, int(row_group_rows))
        self.threshold: float | None = None
        """The Hybrid threshold, once the writer has closed cleanly."""
        self.num_rows = 0
        self._buffer: list[dict[str, np.ndarray]] = []
        self._buffered = 0
        self._groups: list[tuple[int, int]] = []  # (min index, max index) per row group
        self._stack: contextlib.ExitStack | None = None
        self._writer: pq.ParquetWriter | None = None
        self._staging: Path | None = None
        self._train_rows = 0

    _SCHEMA = pa.schema(
        [(k, pa.int64()) for k in KEY_COLUMNS] + [(c, pa.float64()) for c in WEIGHT_COLUMNS]
    )

    def __enter__(self) -> WeightsWriter:
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_path(self.path, overwrite=self.overwrite))
        self._final = tmp
        self._staging = tmp.with_name(tmp.name + ".rows")
        self._stack.callback(self._staging.unlink, missing_ok=True)
        try:
            self._writer = pq.ParquetWriter(self._staging, self._SCHEMA)
        except BaseException:  # e.g. a full disk before the first row: leave nothing behind
            self._stack.__exit__(*sys.exc_info())
            raise
        return self

    def write(
        self,
        index: np.ndarray,
        episode_index: np.ndarray | int,
        frame_index: np.ndarray,
        columns: Mapping[str, np.ndarray] | Any,
    ) -> None:
        """Append one episode's (or any part's) ``(T,)`` rows.

        ``columns`` maps each of :data:`~csdw_core.constants.WEIGHT_COLUMNS` to a
        ``(T,)`` array, or is an object with those attributes (a
        :class:`~csdw_core.scoring.FrameScores`).
        """
        if self._writer is None:
            raise RuntimeError("WeightsWriter.write outside its with-block")
        index = np.asarray(index, dtype=np.int64)
        t = index.shape[0]
        part = {
            INDEX: index,
            EPISODE_INDEX: np.broadcast_to(np.asarray(episode_index, dtype=np.int64), (t,)),
            FRAME_INDEX: np.asarray(frame_index, dtype=np.int64),
        }
        for col in WEIGHT_COLUMNS:
            value = columns[col] if isinstance(columns, Mapping) else getattr(columns, col, None)
            if value is None:
                raise DatasetError(f"column {col!r} is missing", file=self.path, field=col)
            part[col] = np.asarray(value, dtype=np.float64)
        for name, arr in part.items():
            if arr.shape != (t,):
                raise DatasetError(
                    f"column {name!r} has shape {arr.shape}, expected ({t},)",
                    file=self.path,
                    field=name,
                )
        for col in WEIGHT_COLUMNS:
            if not np.isfinite(part[col]).all():
                raise DatasetError(
                    f"non-finite {col} value (never written)",
                    file=self.path,
                    episode=int(part[EPISODE_INDEX][0]) if t else None,
                    field=col,
                )
        self._buffer.append(part)
        self._buffered += t
        if self._buffered >= self.row_group_rows:
            self._flush()

    def _flush(self) -> None:
        if not self._buffered:
            return
        cols = {k: np.concatenate([p[k] for p in self._buffer]) for k in self._SCHEMA.names}
        order = np.argsort(cols[INDEX], kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
        self._groups.append((int(cols[INDEX][0]), int(cols[INDEX][-1])))
        self._train_rows += int(np.isin(cols[EPISODE_INDEX], list(self.train)).sum())
        self._writer.write_table(pa.table(cols, schema=self._SCHEMA))
        self.num_rows += self._buffered
        self._buffer, self._buffered = [], 0

    def _scores(self, train_only: bool) -> Iterator[np.ndarray]:
        pf = pq.ParquetFile(self._staging)
        for g in range(pf.num_row_groups):
            t = pf.read_row_group(g, columns=["score", EPISODE_INDEX])
            score = t.column("score").to_numpy()
            if train_only:
                score = score[np.isin(t.column(EPISODE_INDEX).to_numpy(), list(self.train))]
            yield score

    def _finish(self) -> None:
        from csdw_core.labels import hybrid_mask

        self._flush()
        self._writer.close()
        self._writer = None
        if self.num_rows == 0:
            raise DatasetError("no rows were scored", file=self.path, field=INDEX)
        train_only = self._train_rows > 0
        self.threshold = exact_percentile(lambda: self._scores(train_only), self.percentile)
        meta = _meta_bytes(
            {
                "threshold": float(self.threshold),
                "gamma": self.gamma,
                "percentile": self.percentile,
                "config_hash": self.config_hash,
            }
        )
        schema = self._SCHEMA.append(pa.field("hybrid", pa.bool_())).with_metadata(meta)
        pf = pq.ParquetFile(self._staging)
        in_order = all(a[1] < b[0] for a, b in zip(self._groups, self._groups[1:], strict=False))
        groups = (
            (pf.read_row_group(g) for g in range(pf.num_row_groups))
            if in_order
            else iter([pf.read().sort_by(INDEX)])
        )
        with pq.ParquetWriter(self._final, schema) as out:
            last = None
            for table in groups:
                idx = table.column(INDEX).to_numpy()
                dup = np.flatnonzero(np.diff(idx) == 0)
                if dup.size or (last is not None and idx.size and idx[0] == last):
                    first = int(idx[dup[0]]) if dup.size else int(last)
                    raise DatasetError(
                        f"frame index {first} appears twice", file=self.path, field=INDEX
                    )
                if idx.size:
                    last = idx[-1]
                score = table.column("score").to_numpy()
                hybrid = hybrid_mask(score, self.threshold, positive_only=self.positive_only)
                out.write_table(
                    table.append_column("hybrid", pa.array(hybrid)).replace_schema_metadata(meta)
                )

    def _close_writer(self) -> None:
        """Close the row writer; on a failure path its own error (a full disk) must not hide
        the first one or skip the cleanup."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            with contextlib.suppress(OSError):
                writer.close()

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self._stack is not None
        try:
            if exc_type is None:
                self._finish()
        except BaseException:
            self._close_writer()
            self._stack.__exit__(*sys.exc_info())  # removes the staged rows and the temp file
            raise
        self._close_writer()
        return bool(self._stack.__exit__(exc_type, exc, tb))
