"""Read LeRobot datasets from a local root (codebase v3.0 and v2.1).

* **v3.0**: metadata straight from ``meta/info.json``, ``meta/episodes/*.parquet``
  and ``meta/tasks.parquet`` (json and pyarrow: importing ``lerobot.datasets``
  costs ~11 s of CPU and 1 GB, and readers only need these columns); frames
  straight from the data parquet files with pyarrow, one read per file, split by
  episode (``LeRobotDataset.__getitem__`` decodes one frame at a time and is
  ~1000x slower for whole columns).
* **v2.1**: lerobot 0.6 refuses to open it (``BackwardCompatibilityError``) and
  ships an in-place converter (``lerobot.scripts.convert_dataset_v21_to_v30``)
  that rewrites the dataset, moves the original aside and concatenates videos.
  A reader must not modify its input, and copying a dataset with videos to
  convert it only to read two float columns is wasteful, so v2.1 is read from
  its documented layout directly: ``meta/info.json``, ``meta/episodes.jsonl``,
  ``meta/tasks.jsonl`` and one parquet file per episode at ``info.data_path``.
  The tests check this reader against lerobot's converter on the same data.

Every value read from the metadata is checked (``fps`` a positive number,
``features`` an object, ``chunks_size`` a positive integer, ``data_path`` a
template with known placeholders only, lengths and indices non-negative
integers) and every data path resolves inside the dataset root. Every problem is
a :class:`~csdw_core.errors.DatasetError` naming the file, the episode and the
field.
"""

from __future__ import annotations

import json
import math
import os
import re
import string
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pydantic

from csdw_core.channels import ChannelMap, PairedChannels, pair_channels
from csdw_core.constants import ACTION, EPISODE_INDEX, FRAME_INDEX, INDEX, OBS_STATE, TIMESTAMP
from csdw_core.episodes import Episode
from csdw_core.errors import ChannelMapError, ConfigError, DatasetError
from csdw_core.io.configs import load_channel_map

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # never reach the Hub from a reader

INFO_FILE = "meta/info.json"
SUPPORTED_VERSIONS = ("v3.0", "v2.1")
_KEY_COLUMNS = (INDEX, FRAME_INDEX, TIMESTAMP)


def feature_names(feature: dict[str, Any], key: str | None = None) -> list[str]:
    """The coordinate names of a LeRobot feature, as a flat list.

    ``names`` may be a flat list (``["x", "y"]``), a nested list
    (``[["x", "y"]]``), or a dict of lists (``{"motors": ["x", "y"]}``, several
    entries are concatenated in order). Missing names become ``"0".."D-1"``.
    Raises :class:`DatasetError` (``field=key``) when the count does not match
    the feature's shape.
    """
    shape = tuple(feature.get("shape") or ())
    size = int(np.prod(shape)) if shape else 1
    raw = feature.get("names")

    def flatten(obj: Any) -> list[str]:
        if obj is None:
            return []
        if isinstance(obj, str):
            return [obj]
        if isinstance(obj, dict):
            return [n for v in obj.values() for n in flatten(v)]
        if isinstance(obj, list | tuple):
            return [n for v in obj for n in flatten(v)]
        return [str(obj)]

    names = flatten(raw)
    if not names:
        return [str(i) for i in range(size)]
    if len(names) != size:
        raise DatasetError(
            f"feature {key!r} has shape {list(shape)} but {len(names)} names {names}",
            field=key,
        )
    return names


def read_parquet(path: Path, columns: Sequence[str] | None = None) -> pa.Table:
    """The ``columns`` (all if None) of the parquet file ``path``, in that order.

    ``pq.ParquetFile`` rather than ``pq.read_table``: the latter builds a
    ``pyarrow.dataset`` per read, at a cost that grew with the number of files beside
    ``path`` (v2.1 keeps one file per episode; calibration's net CPU per frame went
    from 12.4 us at 100 episodes to 15.7 at 1,000, BENCHMARKS.md). Unlike
    ``ParquetFile.read``, which silently drops a column it does not find (and selects
    by dotted prefix), a missing column raises ``KeyError`` naming it.
    """
    f = pq.ParquetFile(path)
    try:
        if columns is None:
            return f.read()
        names = f.schema_arrow.names
        missing = [c for c in columns if c not in names]
        if missing:
            raise KeyError(f"no column {missing} in the file (it has {names})")
        return f.read(columns=list(columns)).select(list(columns))
    finally:
        f.close()


def split_episodes(table: pa.Table, episodes: Sequence[int]) -> Iterator[tuple[int, pa.Table]]:
    """``(episode, its rows of table in file order)`` for each of ``episodes``.

    One stable sort of the ``episode_index`` column for the whole file, so a v3.0 file of
    many episodes costs O(N log N), not a scan per episode; the whole table, uncopied,
    when every row is that episode (v2.1: one file per episode).
    """
    values = table.column(EPISODE_INDEX).to_numpy()
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    for ep in episodes:
        lo, hi = np.searchsorted(ordered, ep, "left"), np.searchsorted(ordered, ep, "right")
        rows = order[lo:hi]
        yield ep, table if rows.size == table.num_rows else table.take(rows)


def episode_rows(table: pa.Table, episode: int) -> pa.Table:
    """The rows of ``table`` whose ``episode_index`` is ``episode``, in file order."""
    return next(split_episodes(table, [episode]))[1]


@dataclass
class DatasetInfo:
    """What a LeRobot dataset holds (from ``meta/``).

    Attributes:
        root: the dataset root.
        codebase_version: ``"v3.0"`` or ``"v2.1"``.
        fps: frames per second.
        features: the raw ``features`` dict of ``info.json``.
        num_episodes: number of episodes.
        num_frames: total frames.
        episode_lengths: episode index -> number of frames.
        names: feature key -> flat coordinate names (for every non-image feature).
        tasks: task index -> task text.
        episode_files: episode index -> its data parquet file (absolute path).
    """

    root: Path
    codebase_version: str
    fps: float
    features: dict[str, dict]
    num_episodes: int
    num_frames: int
    episode_lengths: dict[int, int]
    names: dict[str, list[str]]
    tasks: dict[int, str]
    episode_files: dict[int, Path] = field(default_factory=dict)

    @property
    def info_file(self) -> Path:
        return self.root / INFO_FILE

    @property
    def episode_indices(self) -> list[int]:
        return sorted(self.episode_lengths)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"cannot read {path.name}: {exc}", file=path) from exc


def _read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        raise DatasetError(f"missing {path.name} (v2.1 layout)", file=path)
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise DatasetError(f"line {lineno} is not JSON: {exc}", file=path) from exc
        if not isinstance(row, dict):
            raise DatasetError(f"line {lineno} is not a JSON object", file=path)
        rows.append(row)
    return rows


def _names_of(features: dict[str, dict], info_file: Path) -> dict[str, list[str]]:
    out = {}
    for key, ft in features.items():
        if ft.get("dtype") in ("image", "video"):
            continue
        try:
            out[key] = feature_names(ft, key)
        except DatasetError as exc:
            raise DatasetError(exc.message, file=info_file, field=key) from exc
    return out


def _fps(raw: dict, info_file: Path) -> float:
    value = raw.get("fps")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise DatasetError(f"fps must be a number, got {value!r}", file=info_file, field="fps")
    if value <= 0 or value > 10_000:
        raise DatasetError(
            f"fps must be in (0, 10000] frames/s, got {value!r}", file=info_file, field="fps"
        )
    return float(value)


def _features(raw: dict, info_file: Path) -> dict[str, dict]:
    feats = raw.get("features")
    if not isinstance(feats, dict) or not all(isinstance(v, dict) for v in feats.values()):
        raise DatasetError(
            f"features must map each feature key to an object, got {type(feats).__name__}",
            file=info_file,
            field="features",
        )
    return {str(k): dict(v) for k, v in feats.items()}


def _non_negative_int(value: Any, *, file: Path, field: str, episode: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < 0:
        raise DatasetError(
            f"{field} must be a non-negative integer, got {value!r}",
            file=file,
            episode=episode,
            field=field,
        )
    return int(value)


def _path_template(raw: dict, info_file: Path, placeholders: tuple[str, ...]) -> str:
    """``data_path`` of info.json, checked: a relative template using only ``placeholders``."""
    template = raw.get("data_path")
    if not isinstance(template, str) or not template:
        raise DatasetError(
            f"data_path must be a path template, got {template!r}",
            file=info_file,
            field="data_path",
        )
    try:
        used = {f for _, f, _, _ in string.Formatter().parse(template) if f is not None}
    except ValueError as exc:
        raise DatasetError(
            f"data_path {template!r} is not a valid template: {exc}",
            file=info_file,
            field="data_path",
        ) from exc
    unknown = sorted(used - set(placeholders))
    if unknown:
        raise DatasetError(
            f"data_path {template!r} uses unknown placeholders {unknown}; allowed: "
            f"{list(placeholders)}",
            file=info_file,
            field="data_path",
        )
    return template


def inside_root(
    root: Path, rel: str, *, file: Path, field: str, episode: int | None = None
) -> Path:
    """``root / rel``, refused unless it resolves inside ``root`` (no ``..``, no absolute path, no
    symlink out)."""
    base = root.resolve()
    target = (root / rel).resolve()
    if Path(rel).is_absolute() or not target.is_relative_to(base):
        raise DatasetError(
            f"{field} {rel!r} resolves to {target}, outside the dataset root {base}",
            file=file,
            episode=episode,
            field=field,
        )
    return target


def _format_path(template: str, info_file: Path, episode: int, **values: int) -> str:
    try:
        return template.format(**values)
    except (KeyError, IndexError, ValueError) as exc:
        raise DatasetError(
            f"data_path {template!r} cannot be filled in: {exc}",
            file=info_file,
            episode=episode,
            field="data_path",
        ) from exc


_V30_EPISODE_COLUMNS = ("episode_index", "length", "data/chunk_index", "data/file_index")


def _chunks_size(raw: dict, info_file: Path) -> int:
    """``chunks_size`` of ``info.json``: a positive integer (1000 when absent)."""
    chunks_size = raw.get("chunks_size", 1000)
    if isinstance(chunks_size, bool) or not isinstance(chunks_size, int) or chunks_size <= 0:
        raise DatasetError(
            f"chunks_size must be a positive integer, got {chunks_size!r}",
            file=info_file,
            field="chunks_size",
        )
    return chunks_size


def _read_v30(root: Path, raw: dict) -> DatasetInfo:
    """v3.0 metadata straight from ``meta/`` (pyarrow and json; lerobot is not imported)."""
    info_file = root / INFO_FILE
    fps = _fps(raw, info_file)
    features = _features(raw, info_file)
    for ft in features.values():  # as lerobot's metadata holds them
        if isinstance(ft.get("shape"), list):
            ft["shape"] = tuple(ft["shape"])
    template = _path_template(raw, info_file, ("chunk_index", "file_index"))
    _chunks_size(raw, info_file)  # unused by reading, but writers append by it: refuse a bad one
    ep_dir = root / "meta" / "episodes"
    files_meta = sorted(ep_dir.glob("**/*.parquet")) if ep_dir.is_dir() else []
    if not ep_dir.is_dir():
        raise DatasetError(
            "missing meta/episodes/ (a v3.0 dataset needs its episode index)", file=ep_dir
        )
    if not files_meta:
        raise DatasetError("the dataset has no episodes", file=ep_dir)
    lengths: dict[int, int] = {}
    files: dict[int, Path] = {}
    for mf in files_meta:
        inside_root(root, str(mf.relative_to(root)), file=mf, field="meta/episodes")
        try:
            table = read_parquet(mf, list(_V30_EPISODE_COLUMNS))
        except (pa.ArrowInvalid, OSError, KeyError) as exc:
            raise DatasetError(f"cannot read episode metadata: {exc}", file=mf) from exc
        cols = {c: table.column(c).to_pylist() for c in _V30_EPISODE_COLUMNS}
        for i in range(table.num_rows):
            ep = _non_negative_int(cols["episode_index"][i], file=mf, field="episode_index")
            lengths[ep] = _non_negative_int(cols["length"][i], file=mf, field="length", episode=ep)
            chunk = _non_negative_int(
                cols["data/chunk_index"][i], file=mf, field="data/chunk_index", episode=ep
            )
            fidx = _non_negative_int(
                cols["data/file_index"][i], file=mf, field="data/file_index", episode=ep
            )
            rel = _format_path(template, info_file, ep, chunk_index=chunk, file_index=fidx)
            files[ep] = inside_root(root, rel, file=info_file, field="data_path", episode=ep)
    if not lengths:
        raise DatasetError("the dataset has no episodes", file=ep_dir)
    tasks: dict[int, str] = {}
    tasks_file = root / "meta" / "tasks.parquet"
    if tasks_file.is_file():
        try:
            t = read_parquet(tasks_file)
        except (pa.ArrowInvalid, OSError) as exc:
            raise DatasetError(f"cannot read tasks: {exc}", file=tasks_file) from exc
        if "task_index" in t.column_names and "task" in t.column_names:
            for ti, text in zip(
                t.column("task_index").to_pylist(), t.column("task").to_pylist(), strict=True
            ):
                tasks[_non_negative_int(ti, file=tasks_file, field="task_index")] = str(text)
    return DatasetInfo(
        root=root,
        codebase_version="v3.0",
        fps=fps,
        features=features,
        num_episodes=len(lengths),
        num_frames=sum(lengths.values()),
        episode_lengths=lengths,
        names=_names_of(features, info_file),
        tasks=tasks,
        episode_files=files,
    )


def _read_v21(root: Path, raw: dict) -> DatasetInfo:
    info_file = root / INFO_FILE
    for key in ("fps", "features", "data_path"):
        if key not in raw:
            raise DatasetError(f"info.json lacks {key!r}", file=info_file, field=key)
    fps = _fps(raw, info_file)
    features = _features(raw, info_file)
    template = _path_template(raw, info_file, ("episode_chunk", "episode_index"))
    chunks_size = _chunks_size(raw, info_file)
    episodes_file = root / "meta" / "episodes.jsonl"
    episodes = _read_jsonl(episodes_file)
    if not episodes:
        raise DatasetError("the dataset has no episodes", file=episodes_file)
    lengths, files = {}, {}
    for row in episodes:
        for key in ("episode_index", "length"):
            if key not in row:
                raise DatasetError(
                    f"episode record {row} lacks {key}", file=episodes_file, field=key
                )
        ep = _non_negative_int(row["episode_index"], file=episodes_file, field="episode_index")
        lengths[ep] = _non_negative_int(
            row["length"], file=episodes_file, field="length", episode=ep
        )
        rel = _format_path(
            template, info_file, ep, episode_chunk=ep // chunks_size, episode_index=ep
        )
        files[ep] = inside_root(root, rel, file=info_file, field="data_path", episode=ep)
    tasks_path = root / "meta" / "tasks.jsonl"
    tasks = {}
    if tasks_path.exists():
        for r in _read_jsonl(tasks_path):
            if "task_index" not in r or "task" not in r:
                raise DatasetError(f"task record {r} lacks task_index/task", file=tasks_path)
            ti = _non_negative_int(r["task_index"], file=tasks_path, field="task_index")
            tasks[ti] = str(r["task"])
    return DatasetInfo(
        root=root,
        codebase_version="v2.1",
        fps=fps,
        features=features,
        num_episodes=len(lengths),
        num_frames=sum(lengths.values()),
        episode_lengths=lengths,
        names=_names_of(features, info_file),
        tasks=tasks,
        episode_files=files,
    )


def read_info(root: str | Path) -> DatasetInfo:
    """Read a LeRobot dataset's metadata (v3.0 and v2.1 from their documented layouts).

    Raises:
        DatasetError: the root or ``meta/info.json`` is missing or malformed, the
            codebase version is neither v3.0 nor v2.1, or there are no episodes.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset root {root} does not exist", file=root)
    info_file = root / INFO_FILE
    if not info_file.is_file():
        raise DatasetError(
            f"{root} is not a LeRobot dataset: {INFO_FILE} is missing", file=info_file
        )
    raw = _read_json(info_file)
    if not isinstance(raw, dict):
        raise DatasetError("info.json must hold an object", file=info_file)
    version = raw.get("codebase_version")
    if version == "v3.0":
        return _read_v30(root, raw)
    if version == "v2.1":
        return _read_v21(root, raw)
    raise DatasetError(
        f"unsupported codebase_version {version!r}; supported: {list(SUPPORTED_VERSIONS)}",
        file=info_file,
        field="codebase_version",
    )


def _column_array(col: pa.ChunkedArray, n: int) -> np.ndarray:
    """A parquet column -> ``(n, D)`` array (list columns) or ``(n,)`` (scalar columns)."""
    col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
        values = col.flatten()
        if len(values) % max(n, 1):
            raise ValueError("rows of unequal length")
        return values.to_numpy(zero_copy_only=False).reshape(n, -1) if n else np.zeros((0, 0))
    return col.to_numpy(zero_copy_only=False)


def _check_finite(arr: np.ndarray, *, file: Path, episode: int, key: str, names: list[str]) -> None:
    if not np.issubdtype(arr.dtype, np.floating):
        return
    bad = ~np.isfinite(arr)
    if bad.any():
        frame, coord = (int(i) for i in np.argwhere(bad)[0])
        name = names[coord] if coord < len(names) else str(coord)
        raise DatasetError(
            f"{key} coordinate {name!r} is {arr[frame, coord]} at frame {frame} "
            f"({int(bad.sum())} non-finite values in this episode)",
            file=file,
            episode=episode,
            field=key,
        )


def _check_keys(info: DatasetInfo, keys: Sequence[str]) -> None:
    for key in keys:
        if key not in info.features:
            known = [k for k in info.features if k not in (*_KEY_COLUMNS, EPISODE_INDEX)]
            raise DatasetError(
                f"the dataset has no feature {key!r}; features: {known}",
                file=info.info_file,
                field=key,
            )
        if info.features[key].get("dtype") in ("image", "video"):
            raise DatasetError(
                f"feature {key!r} is an {info.features[key]['dtype']}; only numeric features "
                "can be read as arrays",
                file=info.info_file,
                field=key,
            )


def _select_episodes(info: DatasetInfo, episodes: Sequence[int] | None) -> list[int]:
    if episodes is None:
        return info.episode_indices
    out = []
    for ep in episodes:
        if int(ep) not in info.episode_lengths:
            raise DatasetError(
                f"episode {ep} is not in the dataset (episodes 0..{info.num_episodes - 1})",
                file=info.root / "meta",
                episode=int(ep),
                field=EPISODE_INDEX,
            )
        out.append(int(ep))
    return sorted(set(out))


def iter_episode_frames(
    root: str | Path | DatasetInfo,
    keys: Sequence[str],
    episodes: Sequence[int] | None = None,
) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Stream whole episodes' columns, reading each parquet file once.

    Args:
        root: the dataset root (or a :class:`DatasetInfo` already read).
        keys: numeric feature keys to read (``action``, ``observation.state``...).
        episodes: episode indices (default: all), yielded in ascending order.

    Yields:
        ``(episode_index, arrays)`` with ``arrays[key]`` ``(T, D)`` for each of
        ``keys`` plus ``index``, ``frame_index`` (int64) and ``timestamp``
        (float) as ``(T,)``, rows sorted by ``frame_index``.

    Raises:
        DatasetError: unknown key (``field``), missing or unreadable data file
            (``file``), a NaN/inf value (``episode``, ``field``), or an episode
            whose row count disagrees with the metadata.
    """
    info = root if isinstance(root, DatasetInfo) else read_info(root)
    keys = list(dict.fromkeys(keys))
    _check_keys(info, keys)
    wanted = _select_episodes(info, episodes)
    by_file: dict[Path, list[int]] = {}
    for ep in wanted:
        by_file.setdefault(info.episode_files[ep], []).append(ep)
    columns = list(dict.fromkeys([*keys, *_KEY_COLUMNS, EPISODE_INDEX]))
    for path, eps in by_file.items():
        if not path.is_file():
            raise DatasetError("data file is missing", file=path, episode=eps[0])
        try:
            table = read_parquet(path, columns)
        except (pa.ArrowInvalid, OSError, KeyError) as exc:
            raise DatasetError(f"cannot read data file: {exc}", file=path, episode=eps[0]) from exc
        for ep, sub in split_episodes(table, eps):
            n = sub.num_rows
            if n != info.episode_lengths[ep]:
                raise DatasetError(
                    f"episode has {n} rows in the data file but length "
                    f"{info.episode_lengths[ep]} in the metadata",
                    file=path,
                    episode=ep,
                    field="length",
                )
            order = np.argsort(sub.column(FRAME_INDEX).to_numpy(), kind="stable")
            arrays: dict[str, np.ndarray] = {}
            for key in columns:
                if key == EPISODE_INDEX:
                    continue
                try:
                    arr = _column_array(sub.column(key), n)
                except (ValueError, pa.ArrowInvalid) as exc:
                    raise DatasetError(
                        f"column cannot be read as an array: {exc}",
                        file=path,
                        episode=ep,
                        field=key,
                    ) from exc
                arr = arr[order]
                if key in keys:
                    if arr.ndim == 1:
                        arr = arr[:, None]
                    _check_finite(
                        arr, file=path, episode=ep, key=key, names=info.names.get(key, [])
                    )
                arrays[key] = arr
            arrays[INDEX] = arrays[INDEX].astype(np.int64)
            arrays[FRAME_INDEX] = arrays[FRAME_INDEX].astype(np.int64)
            yield ep, arrays


def _load_channel_map(channel_map: ChannelMap | str | Path | None) -> ChannelMap | None:
    if channel_map is None or isinstance(channel_map, ChannelMap):
        return channel_map
    return load_channel_map(channel_map)


INGEST_META_FILE = "meta/csdw_ingest.json"
"""Where ``csdw ingest`` records its sources and the channel map it was given."""


def saved_channel_map(root: str | Path) -> ChannelMap | None:
    """The channel map ``csdw ingest lerobot --channel-map`` saved in ``meta/csdw_ingest.json``.

    Returns None when the dataset has no ingest metadata or none was given.

    Raises:
        ChannelMapError: the saved map is malformed (names the file and field).
    """
    path = Path(root) / INGEST_META_FILE
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ChannelMapError(f"cannot read {path.name}: {exc}", file=path) from exc
    raw = meta.get("channel_map") if isinstance(meta, dict) else None
    if raw is None:
        return None
    try:
        return ChannelMap.model_validate(raw)
    except pydantic.ValidationError as exc:
        from csdw_core.io.configs import validation_error

        err = validation_error(exc, file=path)
        raise ChannelMapError(
            f"invalid saved channel map: {err.message}", file=path, field=f"channel_map.{err.field}"
        ) from exc


def _check_no_conflict(
    explicit: PairedChannels, saved: PairedChannels, *, file: str | Path | None, saved_file: Path
) -> None:
    """Refuse an explicit map that pairs a coordinate differently from the saved one."""
    by_cmd = dict(zip(saved.command_index.tolist(), saved.state_index.tolist(), strict=True))
    by_state = {v: k for k, v in by_cmd.items()}
    for name, c, st in zip(
        explicit.names, explicit.command_index.tolist(), explicit.state_index.tolist(), strict=True
    ):
        if c in by_cmd and by_cmd[c] != st:
            theirs = (
                f"command {explicit.command_names[c]!r} with state {saved.state_names[by_cmd[c]]!r}"
            )
        elif st in by_state and by_state[st] != c:
            theirs = f"state {explicit.state_names[st]!r} with command {saved.command_names[by_state[st]]!r}"
        else:
            continue
        raise ChannelMapError(
            f"channel {name!r} pairs command {explicit.command_names[c]!r} with state "
            f"{explicit.state_names[st]!r}, but the map saved at ingest ({saved_file}) pairs "
            f"{theirs}; drop --channel-map to use the saved map, or re-ingest with the new one",
            file=file,
            field="channel_map",
        )


def paired_episodes(
    root: str | Path,
    channel_map: ChannelMap | str | Path | None = None,
    episodes: Sequence[int] | None = None,
    *,
    command_key: str = ACTION,
    state_key: str = OBS_STATE,
    min_frames: int = 2,
) -> tuple[PairedChannels, Callable[[], Iterator[Episode]]]:
    """Pair a dataset's command and state channels and stream its episodes.

    Without ``channel_map``, the map saved by ``csdw ingest lerobot --channel-map``
    in ``meta/csdw_ingest.json`` is used (else identical names pair). An explicit
    map wins over the saved one unless it pairs a coordinate differently
    (``ChannelMapError``).

    Returns:
        ``(channels, source)``: the pairing and a zero-argument callable that
        streams :class:`~csdw_core.episodes.Episode` objects (``(T, J)``
        command/state, ``index``, ``frame_index``), so calibration can make two
        passes with bounded memory.

    Raises:
        DatasetError: missing dataset or key, an episode shorter than
            ``min_frames`` (checked on the metadata before any frame is read),
            NaN/inf in a frame (when streamed).
        ChannelMapError: the channels cannot be paired (see
            :func:`csdw_core.channels.pair_channels`).
    """
    info = read_info(root)
    _check_keys(info, [command_key, state_key])
    cmap = _load_channel_map(channel_map)
    map_file = channel_map if isinstance(channel_map, str | Path) else None
    saved = saved_channel_map(info.root)
    saved_file = info.root / INGEST_META_FILE
    names = (info.names[command_key], info.names[state_key])
    try:
        if cmap is None and saved is not None:
            channels = pair_channels(*names, saved, file=saved_file)
        else:
            channels = pair_channels(*names, cmap, file=map_file or info.info_file)
            if cmap is not None and saved is not None:
                _check_no_conflict(
                    channels,
                    pair_channels(*names, saved, file=saved_file),
                    file=map_file,
                    saved_file=saved_file,
                )
    except ChannelMapError as exc:
        if exc.field == "names":
            exc.field = f"{command_key}/{state_key} names"
        raise
    wanted = _select_episodes(info, episodes)
    if not wanted:
        raise DatasetError("no episodes selected", file=info.root / "meta", field=EPISODE_INDEX)
    for ep in wanted:
        if info.episode_lengths[ep] < min_frames:
            raise DatasetError(
                f"episode has {info.episode_lengths[ep]} frame(s); CSDW needs at least "
                f"{min_frames} (drop it with --episodes)",
                file=info.episode_files[ep],
                episode=ep,
                field="length",
            )

    def source() -> Iterator[Episode]:
        for ep, arrays in iter_episode_frames(info, [command_key, state_key], wanted):
            command, state = channels.select(arrays[command_key], arrays[state_key])
            yield Episode(
                episode_index=ep,
                command=command,
                state=state,
                index=arrays[INDEX],
                frame_index=arrays[FRAME_INDEX],
            )

    return channels, source


_RANGE = re.compile(r"^(\d+)?\s*-\s*(\d+)?$")


def parse_episode_spec(spec: str | None, available: Sequence[int]) -> list[int]:
    """Parse ``--episodes``: ``"0-9,12,20-"`` (ranges inclusive, open ends allowed).

    ``None``, ``""`` and ``"all"`` select every available episode. Named splits
    (``"train"``) are not supported. Raises :class:`ConfigError`
    (``field="--episodes"``) for a malformed spec or episodes not in ``available``.
    """
    avail = sorted(int(a) for a in available)
    if spec is None or spec.strip().lower() in ("", "all"):
        return avail
    if not avail:
        raise ConfigError("the dataset has no episodes to select", field="--episodes")
    chosen: set[int] = set()
    for token in spec.split(","):
        token = token.strip()
        if not token:
            continue
        if token.isdigit():
            lo = hi = int(token)
        else:
            m = _RANGE.match(token)
            if m is None or (m.group(1) is None and m.group(2) is None):
                raise ConfigError(
                    f"cannot parse episode spec {spec!r} at {token!r}: use indices and inclusive "
                    "ranges like '0-9,12,20-' (named splits such as 'train' are not supported)",
                    field="--episodes",
                )
            lo = int(m.group(1)) if m.group(1) is not None else avail[0]
            hi = int(m.group(2)) if m.group(2) is not None else avail[-1]
            if hi < lo:
                raise ConfigError(f"empty range {token!r} in {spec!r}", field="--episodes")
        selected = [a for a in avail if lo <= a <= hi]
        if token.isdigit() and not selected:
            raise ConfigError(
                f"episode {lo} is not in the dataset (episodes {avail[0]}..{avail[-1]})",
                field="--episodes",
            )
        chosen.update(selected)
    if not chosen:
        raise ConfigError(f"episode spec {spec!r} selects no episode", field="--episodes")
    return sorted(chosen)
