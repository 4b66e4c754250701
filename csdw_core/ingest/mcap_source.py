"""Stream an MCAP recording into per-topic time series (no ROS install needed).

Decoding: ROS 2 CDR channels through ``mcap_ros2.decoder`` with the ``ros2msg``
schemas stored in the file, JSON channels (``jsonschema`` or schemaless) with
``json``, protobuf channels through ``mcap_protobuf.decoder`` with the
``FileDescriptorSet`` stored in the file. Anything else is an
``unsupported_encoding`` error.

Reading order: the file is read front to back with mcap's ``StreamReader`` (one
chunk decompressed at a time, chunk CRCs and the data-section CRC checked), so
memory holds one chunk plus the numeric series of the mapped topics (8 bytes per
value), never the file, and image payloads are not kept (a second pass,
:func:`iter_frame_images`, decodes only the images the frame grid picks). Each
topic's messages are checked in the order the recorder wrote them: a log-time
sort would hide a topic whose timestamps run backwards. The same pass hashes the
file (SHA-256) and reads the MCAP metadata records (``episode``: task, seed).

Every problem raises :class:`~csdw_core.ingest.errors.McapIngestError` naming
the file, the topic and the time.
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from csdw_core.ingest import errors as E
from csdw_core.ingest.align import POSE_NAMES, ImageSeries, McapRecording, TopicSeries
from csdw_core.ingest.errors import McapIngestError
from csdw_core.ingest.topic_map import TopicMap


class _HashingReader:
    """A read-only file wrapper that hashes what is read and notices the end of the file."""

    def __init__(self, f: io.BufferedReader, on_bytes: Callable[[int], None] | None) -> None:
        self._f = f
        self.sha = hashlib.sha256()
        self.count = 0
        self.hit_eof = False
        self._on_bytes = on_bytes
        self._unreported = 0

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        if n is None or n < 0 or len(data) < n:
            self.hit_eof = True
        self.sha.update(data)
        self.count += len(data)
        if self._on_bytes is not None:
            self._unreported += len(data)
            if self._unreported >= 1 << 20:
                self._on_bytes(self._unreported)
                self._unreported = 0
        return data

    def drain(self) -> None:
        while True:
            block = self.read(1 << 20)
            if not block:
                break
        if self._on_bytes is not None and self._unreported:
            self._on_bytes(self._unreported)
            self._unreported = 0


def _json_decoder(data: bytes) -> Any:
    return json.loads(data)


def _decoder_for(channel: Channel, schema: Schema | None) -> Callable[[bytes], Any] | None:
    """A decoder for the channel's encoding with its schema, or None when unsupported."""
    enc = channel.message_encoding
    if enc == "json":
        if schema is None or schema.encoding in ("jsonschema", ""):
            return _json_decoder
        return None
    if enc == "cdr":
        return Ros2DecoderFactory().decoder_for(enc, schema)
    if enc == "protobuf":
        return ProtobufDecoderFactory().decoder_for(enc, schema)
    return None


def get_field(msg: Any, parts: tuple[str, ...]) -> Any:
    """Follow a dotted path (split into ``parts``) into a decoded message (object or dict)."""
    for p in parts:
        msg = msg[p] if isinstance(msg, dict) else getattr(msg, p)
    return msg


def _has(obj: Any, name: str) -> bool:
    return (name in obj) if isinstance(obj, dict) else hasattr(obj, name)


def _g(obj: Any, name: str) -> Any:
    return obj[name] if isinstance(obj, dict) else getattr(obj, name)


def _is_pose(obj: Any) -> bool:
    return (
        not isinstance(obj, (int, float, str, bytes))
        and _has(obj, "position")
        and _has(obj, "orientation")
    )


def _pose7(p: Any) -> list[float]:
    pos, q = _g(p, "position"), _g(p, "orientation")
    return [
        float(_g(pos, "x")),
        float(_g(pos, "y")),
        float(_g(pos, "z")),
        float(_g(q, "w")),
        float(_g(q, "x")),
        float(_g(q, "y")),
        float(_g(q, "z")),
    ]


def _to_vector(value: Any) -> np.ndarray:
    """A numeric array from a decoded field: numbers, a sequence of numbers, a pose or a pose list."""
    if isinstance(value, (bool, int, float, np.number)):
        return np.array([value], dtype=np.float64)
    if isinstance(value, (list, tuple, np.ndarray)) or (
        hasattr(value, "__len__")
        and hasattr(value, "__getitem__")
        and not isinstance(value, (str, bytes, dict))
    ):
        seq = list(value)
        if seq and _is_pose(seq[0]):
            return np.array([v for p in seq for v in _pose7(p)], dtype=np.float64)
        return np.asarray(seq, dtype=np.float64).reshape(-1)
    if _is_pose(value):
        return np.array(_pose7(value), dtype=np.float64)
    if _has(value, "x") and _has(value, "y") and _has(value, "z"):
        keys = ["x", "y", "z"] + (["w"] if _has(value, "w") else [])
        return np.array([float(_g(value, k)) for k in keys], dtype=np.float64)
    raise TypeError(f"cannot read numbers from a {type(value).__name__}")


def _stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a ROS ``Time`` (sec, nanosec), protobuf ``Timestamp`` (seconds, nanos) or a number."""
    if isinstance(stamp, (int, np.integer)):
        return int(stamp)
    if isinstance(stamp, float):
        return round(stamp * 1e9)
    if _has(stamp, "sec"):
        return int(_g(stamp, "sec")) * 1_000_000_000 + int(_g(stamp, "nanosec"))
    if _has(stamp, "seconds"):
        return int(_g(stamp, "seconds")) * 1_000_000_000 + int(_g(stamp, "nanos"))
    raise TypeError(f"cannot read a time from a {type(stamp).__name__}")


class _Grow:
    """Amortised O(1) append of rows into a preallocated array."""

    def __init__(self, dim: int, dtype: Any = np.float64) -> None:
        self.data = np.empty((256, dim), dtype=dtype)
        self.n = 0

    def append(self, row: Any) -> None:
        if self.n == self.data.shape[0]:
            self.data = np.concatenate([self.data, np.empty_like(self.data)])
        self.data[self.n] = row
        self.n += 1

    def array(self) -> np.ndarray:
        return self.data[: self.n].copy()


class _Topic:
    """Per-topic collection state: decoding, field extraction, name matching, buffers."""

    def __init__(self, reader: _Reader, topic: str, role: str, spec: Any) -> None:
        self.r = reader
        self.topic = topic
        self.role = role  # command | state | environment_state | extra | image | marker
        self.spec = spec
        self.decoder: Callable[[bytes], Any] | None = None
        self.unsupported: str | None = None
        self.channel_seen = False
        self.times = _Grow(1, np.int64)
        self.values: _Grow | None = None
        self.names: list[str] | None = None
        self.image_shape: tuple[int, int, int] | None = None
        fld = getattr(spec, "field", None) if spec is not None else None
        self.field_parts = tuple(fld.split(".")) if fld else ()
        nf = getattr(spec, "names_field", None) if spec is not None else None
        self.names_parts = tuple(nf.split(".")) if nf else None
        self.joints: list[str] | None = getattr(spec, "joints", None) if spec is not None else None
        self._last_msg_names: list[str] | None = None
        self._last_index: np.ndarray | None = None
        stamp = getattr(spec, "stamp_field", None) if spec is not None else None
        self.stamp_parts = tuple(stamp.split(".")) if stamp else None

    # -- errors -------------------------------------------------------------
    def fail(self, msg: str, kind: str, t: int | None) -> McapIngestError:
        return McapIngestError(
            f"{msg} on topic {self.topic}",
            kind=kind,
            file=self.r.path,
            topic=self.topic,
            time_ns=t,
            t0_ns=self.r.t0,
        )

    # -- time ---------------------------------------------------------------
    def time_of(self, message: Message, decoded: Any) -> int:
        if self.r.time_source == "log_time":
            return message.log_time
        try:
            if self.stamp_parts is not None:
                return _stamp_ns(get_field(decoded, self.stamp_parts))
            if _has(decoded, "header"):
                return _stamp_ns(_g(_g(decoded, "header"), "stamp"))
            if _has(decoded, "timestamp"):
                return _stamp_ns(_g(decoded, "timestamp"))
            return message.log_time  # messages without a stamp (std_msgs/Int32) keep log time
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise self.fail(
                f"no header stamp ({exc}); set stamp_field or use time_source: log_time",
                E.BAD_FIELD,
                message.log_time,
            ) from None

    # -- values -------------------------------------------------------------
    def _select(self, vec: np.ndarray, decoded: Any, t: int) -> np.ndarray:
        """Pick and order the mapped joints: by name when the message carries names."""
        msg_names = None
        if self.names_parts is not None:
            try:
                msg_names = get_field(decoded, self.names_parts)
            except (AttributeError, KeyError):
                raise self.fail(
                    f"message has no names field {'.'.join(self.names_parts)!r}", E.BAD_FIELD, t
                ) from None
            if msg_names is not None and len(msg_names) == 0:
                msg_names = None
        if msg_names is not None:
            if len(msg_names) != vec.shape[0]:
                raise self.fail(
                    f"message carries {len(msg_names)} names but {vec.shape[0]} values",
                    E.SHAPE_MISMATCH,
                    t,
                )
            if self._last_msg_names is not None and msg_names == self._last_msg_names:
                return vec[self._last_index]
            msg_names = [str(n) for n in msg_names]
            wanted = self.joints if self.joints is not None else (self.names or msg_names)
            lookup = {n: i for i, n in enumerate(msg_names)}
            missing = [j for j in wanted if j not in lookup]
            if missing:
                raise self.fail(
                    f"joint names do not match the topic map: {missing} not among the "
                    f"message's names {msg_names}",
                    E.JOINT_NAMES,
                    t,
                )
            if self.names is None:
                self.names = list(wanted)
            self._last_msg_names = list(msg_names)
            self._last_index = np.array([lookup[j] for j in wanted], dtype=np.intp)
            return vec[self._last_index]
        # by index
        if self.joints is not None and vec.shape[0] != len(self.joints):
            raise self.fail(
                f"message has {vec.shape[0]} values and no names; the topic map lists "
                f"{len(self.joints)} joints {self.joints}",
                E.JOINT_NAMES,
                t,
            )
        if self.names is None:
            self.names = list(self.joints or self._default_names(vec.shape[0]))
        return vec

    def _default_names(self, d: int) -> list[str]:
        names = getattr(self.spec, "names", None)
        if names is not None:
            return list(names)
        if self.role == "environment_state" and d % 7 == 0:
            return [f"{self.topic}/{i}.{c}" for i in range(d // 7) for c in POSE_NAMES]
        return [f"{self.topic}/{i}" for i in range(d)]

    def add(self, message: Message) -> None:
        t_log = message.log_time
        if self.unsupported is not None:
            raise self.fail(self.unsupported, E.UNSUPPORTED_ENCODING, t_log)
        assert self.decoder is not None
        try:
            decoded = self.decoder(message.data)
        except Exception as exc:  # decoders raise many types on corrupt payloads
            raise self.fail(f"message cannot be decoded ({exc})", E.CORRUPT_CHUNK, t_log) from None
        t = self.time_of(message, decoded)
        if self.r.t0 is None:
            self.r.t0 = t
        if self.role == "marker":
            self.times.append(t)
            return
        if self.role == "image":
            if self.image_shape is None:
                self.image_shape = decode_image(decoded, self, t).shape  # type: ignore[assignment]
            self.times.append(t)
            return
        try:
            raw = get_field(decoded, self.field_parts)
        except (AttributeError, KeyError):
            raise self.fail(
                f"message has no field {'.'.join(self.field_parts)!r}", E.BAD_FIELD, t
            ) from None
        try:
            vec = _to_vector(raw)
        except (TypeError, ValueError) as exc:
            raise self.fail(
                f"field {'.'.join(self.field_parts)!r} is not numeric ({exc})", E.BAD_FIELD, t
            ) from None
        if self.role in ("command", "state"):
            vec = self._select(vec, decoded, t)
        elif self.names is None:
            self.names = self._default_names(vec.shape[0])
        if self.values is None:
            self.values = _Grow(vec.shape[0])
        elif vec.shape[0] != self.values.data.shape[1]:
            raise self.fail(
                f"message has {vec.shape[0]} values, earlier ones had {self.values.data.shape[1]}",
                E.SHAPE_MISMATCH,
                t,
            )
        self.values.append(vec)
        self.times.append(t)

    def series(self) -> TopicSeries:
        times = self.times.array()[:, 0]
        d = self.values.data.shape[1] if self.values is not None else len(self.joints or [])
        values = self.values.array() if self.values is not None else np.empty((0, d))
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            cols = (
                [self.names[c] for c in np.flatnonzero(~np.isfinite(values[i]))]
                if self.names
                else []
            )
            raise self.fail(f"non-finite value (NaN/inf) in {cols}", E.NON_FINITE, int(times[i]))
        return TopicSeries(self.topic, times, values, list(self.names or []))


def decode_image(decoded: Any, topic: _Topic | None = None, t: int | None = None) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB from a CompressedImage (``format``, ``data``) or Image (rgb8/bgr8/mono8)."""
    try:
        data = _g(decoded, "data")
        if isinstance(data, str):  # JSON carries bytes as base64
            import base64

            data = base64.b64decode(data)
        data = bytes(data)
        if _has(decoded, "format") and not _has(decoded, "encoding"):
            from PIL import Image

            with Image.open(io.BytesIO(data)) as im:
                return np.asarray(im.convert("RGB"), dtype=np.uint8)
        h, w = int(_g(decoded, "height")), int(_g(decoded, "width"))
        enc = str(_g(decoded, "encoding")).lower()
        arr = np.frombuffer(data, dtype=np.uint8)
        step = int(_g(decoded, "step")) if _has(decoded, "step") else None
        if enc in ("rgb8", "bgr8"):
            step = step or 3 * w
            img = arr[: h * step].reshape(h, step)[:, : 3 * w].reshape(h, w, 3)
            return img[..., ::-1].copy() if enc == "bgr8" else img.copy()
        if enc == "mono8":
            step = step or w
            img = arr[: h * step].reshape(h, step)[:, :w]
            return np.repeat(img[..., None], 3, axis=2)
        raise ValueError(f"image encoding {enc!r} (supported: rgb8, bgr8, mono8, compressed)")
    except Exception as exc:
        if topic is None:
            raise
        raise topic.fail(f"image cannot be decoded ({exc})", E.BAD_FIELD, t) from None


class _Reader:
    """One pass over one file."""

    def __init__(self, path: Path, topic_map: TopicMap) -> None:
        self.path = path
        self.map = topic_map
        self.time_source = topic_map.time_source
        self.t0: int | None = None
        self.last_log_time: int | None = None
        self.by_topic: dict[str, _Topic] = {}
        for group in ("command", "state", "environment_state"):
            for spec in getattr(topic_map, group):
                self.by_topic[spec.topic] = _Topic(self, spec.topic, group, spec)
        for spec in topic_map.extras.values():
            self.by_topic.setdefault(spec.topic, _Topic(self, spec.topic, "extra", spec))
        for spec in topic_map.images.values():
            self.by_topic.setdefault(spec.topic, _Topic(self, spec.topic, "image", spec))
        if topic_map.split is not None and topic_map.split.by_topic is not None:
            t = topic_map.split.by_topic
            self.by_topic.setdefault(t, _Topic(self, t, "marker", None))


def _stream_error(
    path: Path, exc: Exception, hashing: _HashingReader, r: _Reader
) -> McapIngestError:
    if isinstance(exc, (EndOfFile, struct.error)) or hashing.hit_eof:
        return McapIngestError(
            f"file is truncated: it ends after {hashing.count} bytes without the MCAP footer "
            f"({type(exc).__name__}: {exc}); last complete message before it",
            kind=E.TRUNCATED,
            file=path,
            time_ns=r.last_log_time,
            t0_ns=r.t0,
        )
    return McapIngestError(
        f"corrupt data near byte {hashing.count} ({type(exc).__name__}: {exc}); last good message before it",
        kind=E.CORRUPT_CHUNK,
        file=path,
        time_ns=r.last_log_time,
        t0_ns=r.t0,
    )


def read_recording(
    path: str | Path,
    topic_map: TopicMap,
    *,
    on_bytes: Callable[[int], None] | None = None,
) -> McapRecording:
    """Read the mapped topics of one MCAP file into time series (one streaming pass).

    Args:
        path: the MCAP file.
        topic_map: which topics and fields to read.
        on_bytes: called with the number of bytes read since the last call (progress).

    Raises:
        McapIngestError: truncated file, corrupt chunk, undecodable message,
            unsupported encoding, missing field, joint names not matching the
            map, NaN/inf, missing command/state topic, empty recording.
    """
    path = Path(path)
    if not path.is_file():
        raise McapIngestError(f"{path} is not a file", kind=E.NO_INPUT, file=path)
    size = path.stat().st_size
    r = _Reader(path, topic_map)
    schemas: dict[int, Schema] = {}
    channels: dict[int, _Topic] = {}
    metadata: dict[str, dict[str, str]] = {}
    n_msgs = 0
    n_all = 0
    with open(path, "rb") as f:
        hashing = _HashingReader(f, on_bytes)
        stream = StreamReader(hashing, validate_crcs=True, record_size_limit=max(size, 1024))
        footer = False
        try:
            for record in stream.records:
                if isinstance(record, Message):
                    n_all += 1
                    topic = channels.get(record.channel_id)
                    if topic is not None:
                        topic.add(record)
                        n_msgs += 1
                        r.last_log_time = record.log_time
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    topic = r.by_topic.get(record.topic)
                    if topic is not None:
                        schema = schemas.get(record.schema_id) if record.schema_id else None
                        topic.channel_seen = True
                        try:
                            topic.decoder = _decoder_for(record, schema)
                        except McapError as exc:
                            topic.unsupported = f"schema {record.schema_id} cannot be used ({exc})"
                        else:
                            if topic.decoder is None:
                                senc = schema.encoding if schema is not None else "none"
                                topic.unsupported = (
                                    f"unsupported encoding: message encoding "
                                    f"{record.message_encoding!r} with schema encoding {senc!r} "
                                    "(supported: cdr/ros2msg, json/jsonschema, protobuf/protobuf)"
                                )
                        channels[record.id] = topic
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    footer = True
        except McapIngestError:
            raise
        except Exception as exc:  # the mcap stream raises many types on damaged bytes
            raise _stream_error(path, exc, hashing, r) from None
        if not footer:
            raise _stream_error(path, EndOfFile(), hashing, r)
        hashing.drain()
    for group in ("command", "state"):
        for spec in getattr(topic_map, group):
            topic = r.by_topic[spec.topic]
            if not topic.channel_seen:
                if n_all == 0:
                    raise McapIngestError(
                        "empty episode: the file holds no messages",
                        kind=E.EMPTY_EPISODE,
                        file=path,
                        topic=spec.topic,
                    )
                raise McapIngestError(
                    f"{group} topic {spec.topic} is missing from the file",
                    kind=E.MISSING_TOPIC,
                    file=path,
                    topic=spec.topic,
                )
            if topic.times.n == 0:
                raise McapIngestError(
                    f"empty episode: {group} topic {spec.topic} has no messages",
                    kind=E.EMPTY_EPISODE,
                    file=path,
                    topic=spec.topic,
                )

    def group_series(group: str) -> list[TopicSeries]:
        return [r.by_topic[s.topic].series() for s in getattr(topic_map, group)]

    command = group_series("command")
    state = group_series("state")
    env = []
    for spec in topic_map.environment_state:
        topic = r.by_topic[spec.topic]
        if topic.times.n == 0:
            raise McapIngestError(
                f"environment_state topic {spec.topic} has no messages",
                kind=E.MISSING_TOPIC,
                file=path,
                topic=spec.topic,
            )
        env.append(topic.series())
    extras = {}
    for name, spec in topic_map.extras.items():
        topic = r.by_topic[spec.topic]
        if topic.times.n == 0:
            raise McapIngestError(
                f"extra {name!r}: topic {spec.topic} has no messages",
                kind=E.MISSING_TOPIC,
                file=path,
                topic=spec.topic,
            )
        extras[name] = topic.series()
    images = {}
    for name, spec in topic_map.images.items():
        topic = r.by_topic[spec.topic]
        if topic.times.n == 0 or topic.image_shape is None:
            raise McapIngestError(
                f"camera {name!r}: topic {spec.topic} has no messages",
                kind=E.MISSING_TOPIC,
                file=path,
                topic=spec.topic,
            )
        images[name] = ImageSeries(spec.topic, topic.times.array()[:, 0], topic.image_shape)
    markers = None
    if topic_map.split is not None and topic_map.split.by_topic is not None:
        markers = r.by_topic[topic_map.split.by_topic].times.array()[:, 0]
    return McapRecording(
        path=path,
        sha256=hashing.sha.hexdigest(),
        size_bytes=size,
        t0_ns=r.t0,
        command=command,
        state=state,
        environment_state=env,
        extras=extras,
        images=images,
        markers_ns=markers,
        metadata=metadata,
        num_messages=n_msgs,
    )


def iter_frame_images(
    path: str | Path, topic_map: TopicMap, picks: dict[str, np.ndarray]
) -> Iterator[dict[str, np.ndarray]]:
    """Yield, frame by frame, each camera's picked image (second streaming pass).

    Args:
        path: the MCAP file read before by :func:`read_recording`.
        topic_map: the same map.
        picks: camera name -> ``(T,)`` non-decreasing indices into that camera's
            messages (in recorded order), one per output frame.

    Yields:
        ``{camera: (H, W, 3) uint8}`` for frames ``0..T-1`` in order. Only images
        still needed are held, so memory stays bounded.
    """
    path = Path(path)
    if not picks:
        return
    r = _Reader(path, topic_map)
    names_by_topic: dict[str, list[str]] = {}
    for name in picks:
        names_by_topic.setdefault(topic_map.images[name].topic, []).append(name)
    n_frames = len(next(iter(picks.values())))
    needed = {name: set(np.unique(idx).tolist()) for name, idx in picks.items()}
    held: dict[str, dict[int, np.ndarray]] = {name: {} for name in picks}
    counts: dict[str, int] = {}
    schemas: dict[int, Schema] = {}
    decoders: dict[int, tuple[str, Callable[[bytes], Any]]] = {}
    frame = 0

    def ready(k: int) -> bool:
        return all(int(picks[n][k]) in held[n] for n in picks)

    with open(path, "rb") as f:
        stream = StreamReader(f, validate_crcs=False)
        for record in stream.records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel) and record.topic in names_by_topic:
                schema = schemas.get(record.schema_id) if record.schema_id else None
                dec = _decoder_for(record, schema)
                if dec is not None:
                    decoders[record.id] = (record.topic, dec)
            elif isinstance(record, Message) and record.channel_id in decoders:
                topic, dec = decoders[record.channel_id]
                i = counts.get(topic, 0)
                counts[topic] = i + 1
                for name in names_by_topic[topic]:
                    if i in needed[name]:
                        held[name][i] = decode_image(
                            dec(record.data), r.by_topic[topic], record.log_time
                        )
                while frame < n_frames and ready(frame):
                    yield {n: held[n][int(picks[n][frame])] for n in picks}
                    frame += 1
                    if frame < n_frames:
                        for n in picks:
                            keep = int(picks[n][frame])
                            for k in [k for k in held[n] if k < keep]:
                                del held[n][k]
            if frame >= n_frames:
                return
