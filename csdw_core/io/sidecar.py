"""Sidecar MCAP files: CSDW weights on the source log's clock, for Foxglove.

``csdw score --sidecar-mcap DIR`` writes one ``<log stem>.csdw.mcap`` per source
log of a dataset ingested from MCAP (``csdw ingest mcap``). Opened in Foxglove
beside the original bag, the weights line up with its messages because every
sidecar message's ``log_time`` (and ``publish_time``) is the source-log time of
its frame::

    frame k of an episode  ->  t_start_ns + round(k * 1e9 / fps)

where ``t_start_ns`` is recorded per episode by the ingest in
``meta/csdw_ingest.json`` (``report.episodes[i].t_start_ns``, on the topic map's
``time_source`` clock). Topics, JSON-encoded with a ``jsonschema`` each:

* ``/csdw/weight``: ``episode_index, frame_index, weight, score``.
* ``/csdw/terms``: ``X, E, r, C_r, C_l, C_e`` and, when a calibration is given,
  ``channels``: a list of ``{name, X, E, r}`` per paired channel (plot one in
  Foxglove with ``/csdw/terms.channels[:]{name=="left_shoulder"}.E``).
* ``/csdw/hybrid``: ``hybrid`` (bool: Hybrid takes command targets), ``score``
  and the ``threshold`` it is compared with.

A metadata record ``csdw`` names the dataset, the weights file, the source log
(and its SHA-256), ``gamma``, ``threshold`` and ``config_hash``.

This module reads ``meta/csdw_ingest.json`` as JSON rather than through
``csdw_core.ingest`` (which imports ``csdw_core.io``: the packages may not import
each other both ways); the frame-grid formula is the one of
``csdw_core.ingest.align.frame_grid``, which the tests check.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from csdw_core.constants import EPISODE_INDEX, FRAME_INDEX, WEIGHT_COLUMNS
from csdw_core.errors import DatasetError
from csdw_core.io.atomic import atomic_path

INGEST_META = "meta/csdw_ingest.json"
"""Where ``csdw ingest`` records its sources and report (``csdw_core.ingest.writer.INGEST_META``)."""
NS = 1_000_000_000
SIDECAR_SUFFIX = ".csdw.mcap"
"""A source log ``ep0.mcap`` gets the sidecar ``ep0.csdw.mcap``."""
TOPIC_WEIGHT = "/csdw/weight"
TOPIC_TERMS = "/csdw/terms"
TOPIC_HYBRID = "/csdw/hybrid"
TERMS = ("X", "E", "r", "C_r", "C_l", "C_e")
"""Per-frame terms of ``/csdw/terms`` (columns of ``weights.parquet``)."""
CHANNEL_TERMS = ("X", "E", "r")
"""Per-channel values of ``/csdw/terms.channels``."""
_RANGE_TOL = 1e-9

_KEYS = {
    EPISODE_INDEX: {"type": "integer", "minimum": 0, "description": "Dataset episode index."},
    FRAME_INDEX: {"type": "integer", "minimum": 0, "description": "Frame within the episode."},
}


def _schema(title: str, description: str, props: dict[str, Any]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": {**_KEYS, **props},
        "required": [*_KEYS, *props],
    }


def _num(description: str) -> dict[str, str]:
    return {"type": "number", "description": description}


SCHEMAS: dict[str, dict[str, Any]] = {
    TOPIC_WEIGHT: _schema(
        "csdw.Weight",
        "CSDW frame weight w_t = 1 + gamma * score_t (paper eq. 5).",
        {"weight": _num("Frame weight w_t."), "score": _num("Frame score in [0, 1].")},
    ),
    TOPIC_TERMS: _schema(
        "csdw.Terms",
        "Pooled channel scores and cue profiles of one frame (paper eqs. 4-5).",
        {
            "X": _num("Unfulfilled effort, pooled over active channels."),
            "E": _num("Corrected effort, pooled."),
            "r": _num("Response cue (delayed progress), pooled."),
            "C_r": _num("Delayed-progress profile."),
            "C_l": _num("Sustained-effort profile."),
            "C_e": _num("Effort-changes profile."),
        },
    ),
    TOPIC_HYBRID: _schema(
        "csdw.Hybrid",
        "Whether the Hybrid setting takes the command as target at this frame (score > threshold).",
        {
            "hybrid": {"type": "boolean", "description": "Command target at this frame."},
            "score": _num("Frame score."),
            "threshold": _num("Hybrid threshold on the score."),
        },
    ),
}
SCHEMAS[TOPIC_TERMS]["properties"]["channels"] = {
    "type": "array",
    "description": "Per paired channel channel scores (when the calibration was given).",
    "items": {
        "type": "object",
        "properties": {
            "name": {"type": "string"},
            **{k: {"type": "number"} for k in CHANNEL_TERMS},
        },
    },
}


def frame_times_ns(t_start_ns: int, num_frames: int, fps: int) -> np.ndarray:
    """``(T,)`` int64 source-log times of an episode's frames (the ingest's frame grid)."""
    k = np.arange(num_frames, dtype=np.int64)
    return int(t_start_ns) + (k * NS + fps // 2) // fps


@dataclass(frozen=True)
class EpisodeClock:
    """Where one dataset episode sits in its source log.

    Attributes:
        episode_index: the dataset episode.
        source: the source log's file name.
        segment: index of the episode within its source log.
        t_start_ns: source-log time of frame 0 (None: not recorded by the ingest).
        num_frames: frames of the episode.
        fps: frame rate of the grid.
    """

    episode_index: int
    source: str
    segment: int
    t_start_ns: int | None
    num_frames: int
    fps: int

    def times_ns(self) -> np.ndarray:
        """``(T,)`` int64 source-log times of the frames."""
        assert self.t_start_ns is not None
        return frame_times_ns(self.t_start_ns, self.num_frames, self.fps)


@dataclass(frozen=True)
class IngestClocks:
    """The source logs of an MCAP-ingested dataset and each episode's clock.

    Attributes:
        root: the dataset root.
        fps: frame rate of the dataset.
        time_source: the topic map's clock (``log_time`` or ``header_stamp``).
        sources: source file name -> its SHA-256 (None when unknown).
        episodes: episode index -> :class:`EpisodeClock`.
    """

    root: Path
    fps: int
    time_source: str
    sources: dict[str, str | None]
    episodes: dict[int, EpisodeClock]

    @property
    def meta_file(self) -> Path:
        return self.root / INGEST_META

    def require(self, episodes: Sequence[int]) -> list[EpisodeClock]:
        """The clocks of ``episodes``; raise naming the first one the ingest did not time."""
        out = []
        for ep in episodes:
            clock = self.episodes.get(int(ep))
            if clock is None:
                raise DatasetError(
                    f"episode {ep} is not a kept episode of the ingest report",
                    file=self.meta_file,
                    episode=int(ep),
                    field="report.episodes",
                )
            if clock.t_start_ns is None:
                raise DatasetError(
                    "the ingest did not record the episode's start time in the source log "
                    "(dataset ingested by an older csdw); re-run `csdw ingest mcap` to write sidecars",
                    file=self.meta_file,
                    episode=int(ep),
                    field="report.episodes.t_start_ns",
                )
            out.append(clock)
        return out

    def sidecar_paths(self, out_dir: str | Path, episodes: Sequence[int]) -> dict[str, Path]:
        """Source log name -> its sidecar path in ``out_dir``, for the sources of ``episodes``."""
        names = dict.fromkeys(c.source for c in self.require(episodes))
        return {n: Path(out_dir) / (Path(n).stem + SIDECAR_SUFFIX) for n in names}


def _int(
    value: Any, *, file: Path, field: str, episode: int | None = None, minimum: int = 0
) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise DatasetError(
            f"{field} must be an integer >= {minimum}, got {value!r}",
            file=file,
            episode=episode,
            field=field,
        )
    return value


def _file_name(value: Any, *, file: Path, field: str, episode: int | None = None) -> str:
    if not isinstance(value, str) or not value or Path(value).name != value or value in ("..", "."):
        raise DatasetError(
            f"{field} must be a plain file name, got {value!r}",
            file=file,
            episode=episode,
            field=field,
        )
    return value


def read_ingest_clocks(dataset_root: str | Path) -> IngestClocks:
    """Read and validate the clocks of a dataset ingested from MCAP.

    Raises:
        DatasetError: no ``meta/csdw_ingest.json`` or a source other than MCAP
            (``field='source_kind'``), a malformed entry (``field`` names it), two
            source logs of the same name, or a frame rate other than the dataset's.
    """
    root = Path(dataset_root)
    meta = root / INGEST_META
    if not meta.is_file():
        raise DatasetError(
            f"{root} was not ingested from MCAP logs (no {INGEST_META}): a sidecar MCAP needs "
            "the source logs' times; ingest the logs with `csdw ingest mcap`",
            file=meta,
            field="source_kind",
        )
    try:
        body = json.loads(meta.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"cannot read the ingest metadata: {exc}", file=meta) from exc
    if not isinstance(body, dict):
        raise DatasetError("the ingest metadata is not a JSON object", file=meta)
    kind = body.get("source_kind")
    if kind != "mcap":
        raise DatasetError(
            f"the dataset was ingested from {kind!r}, not from MCAP logs: there is no source "
            "log to write a sidecar MCAP for (use `csdw view` for a Rerun recording)",
            file=meta,
            field="source_kind",
        )
    report = body.get("report")
    if not isinstance(report, dict) or not isinstance(report.get("episodes"), list):
        raise DatasetError("the ingest metadata has no report.episodes", file=meta, field="report")
    fps = _int(report.get("fps"), file=meta, field="report.fps", minimum=1)
    topic_map = body.get("topic_map") if isinstance(body.get("topic_map"), dict) else {}
    time_source = str(topic_map.get("time_source", "log_time"))
    sources: dict[str, str | None] = {}
    for i, src in enumerate(body.get("sources") or report.get("sources") or []):
        name = _file_name(
            src.get("name") if isinstance(src, dict) else None,
            file=meta,
            field=f"sources[{i}].name",
        )
        if name in sources:
            raise DatasetError(
                f"two source logs are named {name!r}: their episodes and sidecars cannot be "
                "told apart; ingest logs with distinct file names",
                file=meta,
                field=f"sources[{i}].name",
            )
        sha = src.get("sha256")
        sources[name] = sha if isinstance(sha, str) else None
    episodes: dict[int, EpisodeClock] = {}
    for i, entry in enumerate(report["episodes"]):
        where = f"report.episodes[{i}]"
        if not isinstance(entry, dict):
            raise DatasetError(f"{where} is not an object", file=meta, field=where)
        if entry.get("status") != "kept":
            continue
        ep = _int(entry.get("episode_index"), file=meta, field=f"{where}.episode_index")
        if ep in episodes:
            raise DatasetError(
                f"episode {ep} appears twice", file=meta, episode=ep, field=f"{where}.episode_index"
            )
        t0 = entry.get("t_start_ns")
        episodes[ep] = EpisodeClock(
            episode_index=ep,
            source=_file_name(entry.get("source"), file=meta, field=f"{where}.source", episode=ep),
            segment=_int(entry.get("segment", 0), file=meta, field=f"{where}.segment", episode=ep),
            t_start_ns=None
            if t0 is None
            else _int(t0, file=meta, field=f"{where}.t_start_ns", episode=ep),
            num_frames=_int(
                entry.get("num_frames"),
                file=meta,
                field=f"{where}.num_frames",
                episode=ep,
                minimum=1,
            ),
            fps=fps,
        )
    from csdw_core.io.lerobot_io import read_info

    info = read_info(root)
    if float(info.fps) != float(fps):
        raise DatasetError(
            f"the ingest report says {fps} fps, the dataset {info.fps}",
            file=meta,
            field="report.fps",
        )
    for ep, clock in episodes.items():
        if info.episode_lengths.get(ep) != clock.num_frames:
            raise DatasetError(
                f"the ingest report gives episode {ep} {clock.num_frames} frames, the dataset "
                f"{info.episode_lengths.get(ep)}",
                file=meta,
                episode=ep,
                field="num_frames",
            )
    return IngestClocks(
        root=root, fps=fps, time_source=time_source, sources=sources, episodes=episodes
    )


ChannelTerms = Callable[[Sequence[int]], Iterator[tuple[int, list[str], dict[str, np.ndarray]]]]
"""``episodes -> (episode_index, channel names, {X, E, r: (T, J)})`` per episode."""


def channel_terms_from_calibration(
    dataset_root: str | Path,
    calibration: str | Path,
    scoring: Any = None,
    channel_map: str | Path | None = None,
) -> ChannelTerms:
    """Per-channel ``X, E, r`` (``(T, J)`` each) of the scored episodes, recomputed from the calibration.

    ``scoring`` is the :class:`~csdw_core.config.CsdwConfig` that scored (default config if None).
    """
    from csdw_core.config import CsdwConfig
    from csdw_core.io.calibration_io import load_calibration
    from csdw_core.io.lerobot_io import paired_episodes
    from csdw_core.scoring import channel_scores

    cfg = scoring if scoring is not None else CsdwConfig()
    calib = load_calibration(calibration)

    def terms(episodes: Sequence[int]) -> Iterator[tuple[int, list[str], dict[str, np.ndarray]]]:
        channels, source = paired_episodes(dataset_root, channel_map, list(episodes))
        names = list(channels.names)
        for ep in source():
            cs = channel_scores(ep, calib, cfg)
            yield ep.episode_index, names, {k: getattr(cs, k) for k in CHANNEL_TERMS}

    return terms


def check_weight_values(table: pd.DataFrame, path: Path, gamma: float) -> None:
    """Raise unless every term, score and profile is finite in [0, 1] and ``weight`` in [1, 1 + gamma]."""
    for col in WEIGHT_COLUMNS:
        v = table[col].to_numpy(dtype=np.float64)
        hi = 1.0 + gamma if col == "weight" else 1.0
        lo = 1.0 if col == "weight" else 0.0
        bad = ~np.isfinite(v) | (v < lo - _RANGE_TOL) | (v > hi + _RANGE_TOL)
        if bad.any():
            i = int(np.argmax(bad))
            raise DatasetError(
                f"{col}={v[i]!r} at frame {int(table[FRAME_INDEX].iloc[i])} is not finite "
                f"or outside [{lo:g}, {hi:g}]",
                file=path,
                episode=int(table[EPISODE_INDEX].iloc[i]),
                field=col,
            )


def episode_weight_rows(
    table: pd.DataFrame, episode: int, num_frames: int, path: Path
) -> pd.DataFrame:
    """The rows of ``episode`` sorted by frame; raise unless they are frames ``0..num_frames-1``."""
    rows = table[table[EPISODE_INDEX] == episode].sort_values(FRAME_INDEX)
    if rows.empty:
        have = sorted(int(e) for e in pd.unique(table[EPISODE_INDEX]))
        shown = ", ".join(map(str, have[:10])) + (" ..." if len(have) > 10 else "")
        raise DatasetError(
            f"episode {episode} has no rows in the weights file (it scores episodes {shown})",
            file=path,
            episode=episode,
            field=EPISODE_INDEX,
        )
    frames = rows[FRAME_INDEX].to_numpy(dtype=np.int64)
    if len(rows) != num_frames or not np.array_equal(frames, np.arange(num_frames)):
        raise DatasetError(
            f"the weights file has {len(rows)} rows for episode {episode}, the dataset "
            f"{num_frames} frames (0..{num_frames - 1}): it was scored on another dataset",
            file=path,
            episode=episode,
            field=FRAME_INDEX,
        )
    return rows


def _write_one(
    tmp: Path,
    rows_by_clock: list[tuple[EpisodeClock, pd.DataFrame]],
    per_channel: dict[int, tuple[list[str], dict[str, np.ndarray]]],
    meta: dict[str, str],
    threshold: float,
) -> int:
    from mcap.writer import Writer

    n_msgs = 0
    with tmp.open("wb") as fh:
        writer = Writer(fh)
        writer.start(profile="", library="csdw")
        ids = {}
        for topic, schema in SCHEMAS.items():
            sid = writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            ids[topic] = writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        writer.add_metadata("csdw", meta)
        seq = 0
        for clock, rows in rows_by_clock:
            times = clock.times_ns()
            cols = {c: rows[c].to_numpy(dtype=np.float64) for c in WEIGHT_COLUMNS}
            hybrid = rows["hybrid"].to_numpy(dtype=bool)
            chan = per_channel.get(clock.episode_index)
            for k in range(clock.num_frames):
                t = int(times[k])
                keys = {EPISODE_INDEX: clock.episode_index, FRAME_INDEX: k}
                terms = {**keys, **{c: float(cols[c][k]) for c in TERMS}}
                if chan is not None:
                    names, values = chan
                    terms["channels"] = [
                        {"name": n, **{c: float(values[c][k, j]) for c in CHANNEL_TERMS}}
                        for j, n in enumerate(names)
                    ]
                msgs = (
                    (
                        TOPIC_WEIGHT,
                        {
                            **keys,
                            "weight": float(cols["weight"][k]),
                            "score": float(cols["score"][k]),
                        },
                    ),
                    (TOPIC_TERMS, terms),
                    (
                        TOPIC_HYBRID,
                        {
                            **keys,
                            "hybrid": bool(hybrid[k]),
                            "score": float(cols["score"][k]),
                            "threshold": threshold,
                        },
                    ),
                )
                for topic, body in msgs:
                    writer.add_message(
                        ids[topic],
                        log_time=t,
                        publish_time=t,
                        data=json.dumps(body, allow_nan=False).encode(),
                        sequence=seq,
                    )
                    seq += 1
                    n_msgs += 1
        writer.finish()
    return n_msgs


def write_sidecars(
    dataset_root: str | Path,
    weights: str | Path,
    out_dir: str | Path,
    *,
    channel_terms: ChannelTerms | None = None,
    overwrite: bool = False,
) -> dict[str, Path]:
    """Write one sidecar MCAP per source log of the scored episodes; return source name -> path.

    Args:
        dataset_root: a dataset written by ``csdw ingest mcap``.
        weights: ``weights.parquet`` of (some of) its episodes.
        out_dir: directory of the sidecars (created; may be the logs' own directory).
        channel_terms: per-channel values for ``/csdw/terms.channels``
            (:func:`channel_terms_from_calibration`); None leaves them out.
        overwrite: replace existing sidecars.

    Every check runs before any file is written, and the sidecars appear together
    at the end (each written to a temporary sibling first); an existing one is
    refused unless ``overwrite``.

    Raises:
        DatasetError: the dataset is not from MCAP, the ingest did not record an
            episode's start time, or the weights do not fit the dataset (each
            naming file, episode and field).
        OutputExistsError: a sidecar exists and ``overwrite`` is False.
    """
    from csdw_core.io.weights_io import read_weights

    weights = Path(weights)
    clocks = read_ingest_clocks(dataset_root)
    table, wmeta = read_weights(weights)
    episodes = sorted(int(e) for e in pd.unique(table[EPISODE_INDEX]))
    if not episodes:
        raise DatasetError("the weights file has no rows", file=weights, field=EPISODE_INDEX)
    for ep in episodes:
        if ep not in clocks.episodes:
            raise DatasetError(
                f"episode {ep} of the weights file is not in the dataset's ingest report: it was "
                "scored on another dataset",
                file=weights,
                episode=ep,
                field=EPISODE_INDEX,
            )
    gamma = float(wmeta["gamma"])
    threshold = float(wmeta["threshold"])
    if not (np.isfinite(gamma) and gamma >= 0 and np.isfinite(threshold)):
        raise DatasetError(
            f"gamma={gamma!r} / threshold={threshold!r} must be finite (gamma >= 0)",
            file=weights,
            field="csdw.gamma",
        )
    check_weight_values(table, weights, gamma)
    targets = clocks.sidecar_paths(out_dir, episodes)
    by_source: dict[str, list[tuple[EpisodeClock, pd.DataFrame]]] = {n: [] for n in targets}
    for clock in clocks.require(episodes):
        rows = episode_weight_rows(table, clock.episode_index, clock.num_frames, weights)
        by_source[clock.source].append((clock, rows))
    per_channel: dict[int, tuple[list[str], dict[str, np.ndarray]]] = {}
    if channel_terms is not None:
        for ep, names, values in channel_terms(episodes):
            n = clocks.episodes[ep].num_frames
            for key, v in values.items():
                if v.shape != (n, len(names)) or not np.isfinite(v).all():
                    raise DatasetError(
                        f"per-channel {key} has shape {v.shape} (want {(n, len(names))}) or "
                        "non-finite values",
                        file=clocks.root,
                        episode=ep,
                        field=key,
                    )
            per_channel[ep] = (names, values)
    base = {
        "dataset": str(Path(dataset_root).resolve()),
        "weights": str(weights.resolve()),
        "gamma": repr(gamma),
        "threshold": repr(threshold),
        "percentile": repr(float(wmeta["percentile"])),
        "config_hash": str(wmeta["config_hash"]),
        "time_source": clocks.time_source,
        "fps": str(clocks.fps),
    }
    with contextlib.ExitStack() as stack:
        # enter every target first: each refuses an existing file before anything is written
        tmps = {
            n: stack.enter_context(atomic_path(p, overwrite=overwrite)) for n, p in targets.items()
        }
        for name, tmp in tmps.items():
            eps = by_source[name]
            meta = {
                **base,
                "source": name,
                "source_sha256": clocks.sources.get(name) or "",
                "episodes": json.dumps(
                    [
                        {
                            "episode_index": c.episode_index,
                            "segment": c.segment,
                            "t_start_ns": c.t_start_ns,
                            "num_frames": c.num_frames,
                        }
                        for c, _ in eps
                    ]
                ),
            }
            _write_one(tmp, eps, per_channel, meta, threshold)
    return targets


__all__ = [
    "CHANNEL_TERMS",
    "SCHEMAS",
    "SIDECAR_SUFFIX",
    "TERMS",
    "TOPIC_HYBRID",
    "TOPIC_TERMS",
    "TOPIC_WEIGHT",
    "EpisodeClock",
    "IngestClocks",
    "channel_terms_from_calibration",
    "check_weight_values",
    "episode_weight_rows",
    "frame_times_ns",
    "read_ingest_clocks",
    "write_sidecars",
]
