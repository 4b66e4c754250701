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
from csdw_core.ingest.align import NS, POSE_NAMES, ImageSeries, McapRecording, TopicSeries
from csdw_core.ingest.errors import McapIngestError
from csdw_core.ingest.fields import STAMP_PAIRS as _STAMP_PAIRS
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


def split_path(path: str) -> tuple[str | int, ...]:
    """``"points[0].positions"`` -> ``("points", 0, "positions")``."""
    parts: list[str | int] = []
    for seg in path.split("."):
        name, _, rest = seg.partition("[")
        parts.append(name)
        while rest:
            idx, _, rest = rest.partition("]")
            parts.append(int(idx))
            rest = rest[1:] if rest.startswith("[") else rest
    return tuple(parts)


def get_field(msg: Any, parts: tuple[str | int, ...]) -> Any:
    """Follow a dotted path (split into ``parts``, ints index sequences) into a decoded message."""
    for p in parts:
        if isinstance(p, int):
            msg = msg[p]
        else:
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


STAMP_MIN_NS = 946_684_800 * NS
"""2000-01-01T00:00:00Z: an earlier header stamp is a clock that was never set."""
STAMP_MAX_NS = 4_102_444_800 * NS
"""2100-01-01T00:00:00Z: a later header stamp is a unit error (e.g. microseconds read as ns)."""


def _stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a stamp.

    Accepted: ROS 2 ``builtin_interfaces/Time`` ``{sec, nanosec}``, Foxglove
    ``{sec, nsec}``, protobuf ``Timestamp`` ``{seconds, nanos}``, float seconds,
    integer nanoseconds.
    """
    if isinstance(stamp, bool):
        raise TypeError("a bool is not a time")
    if isinstance(stamp, (int, np.integer)):
        return int(stamp)
    if isinstance(stamp, (float, np.floating)):
        if not np.isfinite(stamp):
            raise ValueError(f"stamp {stamp} is not finite")
        return round(float(stamp) * 1e9)
    for sec, frac in _STAMP_PAIRS:
        if _has(stamp, sec) and _has(stamp, frac):
            ns = _g(stamp, frac)
            if not 0 <= int(ns) < NS:
                raise ValueError(f"{frac}={ns} is outside [0, 1e9)")
            return int(_g(stamp, sec)) * NS + int(ns)
    raise TypeError(
        f"cannot read a time from a {type(stamp).__name__} (expected {{sec, nanosec}}, "
        "{sec, nsec}, {seconds, nanos}, float seconds or integer nanoseconds)"
    )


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


_NAME_FIELDS = ("name", "names", "joint_names")
"""Sibling fields that carry the joint names of a value array (JointState ``name``,
JointTrajectory ``joint_names``), used when the map gives no ``names_field``."""


class _Topic:
    """Per-map-entry collection state: field extraction, name matching, buffers.

    Several entries may read the same topic (command and state in one message);
    each gets its own ``_Topic`` and the message is decoded once for all of them.
    """

    def __init__(self, reader: _Reader, topic: str, role: str, spec: Any, where: str) -> None:
        self.r = reader
        self.topic = topic
        self.role = role  # command | state | environment_state | extra | image | marker
        self.spec = spec
        self.where = where  # the map entry, e.g. "command[0]" or "extras.gt_phase"
        self.decoder: Callable[[bytes], Any] | None = None
        self.unsupported: str | None = None
        self.schema_name = ""
        self.channel_seen = False
        self.count = 0
        self.times = _Grow(1, np.int64)
        self.values: _Grow | None = None
        self.names: list[str] | None = None
        self.image_shape: tuple[int, int, int] | None = None
        fld = getattr(spec, "field", None) if spec is not None else None
        self.field_parts = split_path(fld) if fld else ()
        nf = getattr(spec, "names_field", None) if spec is not None else None
        self.names_parts = split_path(nf) if nf else None
        self._auto_names = self.names_parts is None and role in ("command", "state")
        self.joints: list[str] | None = getattr(spec, "joints", None) if spec is not None else None
        self._first_names: list[str] | None = None
        self._last_msg_names: Any = None
        self._last_index: np.ndarray | None = None
        stamp = getattr(spec, "stamp_field", None) if spec is not None else None
        self.stamp_parts = split_path(stamp) if stamp else None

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

    def _check_fields(self, decoded: Any, t: int) -> None:
        """On the first message: every path the map entry names must exist in the message."""
        named = [("field", self.field_parts), ("names_field", self.names_parts)]
        named.append(("stamp_field", self.stamp_parts))
        for what, parts in named:
            if not parts:
                continue
            try:
                get_field(decoded, parts)
            except (AttributeError, KeyError, IndexError, TypeError):
                from csdw_core.ingest.fields import describe_fields

                path = ".".join(str(x) for x in parts)
                raise self.fail(
                    f"map entry {self.where}: {what} {path!r} is not in the messages "
                    f"({self.schema_name or 'schemaless'}); the messages have: "
                    f"{describe_fields(decoded) or 'no numeric fields'}",
                    E.BAD_FIELD,
                    t,
                ) from None
        if self._auto_names:
            self.names_parts = self._find_names(decoded)

    def _find_names(self, decoded: Any) -> tuple[str | int, ...] | None:
        parent = self.field_parts[:-1]
        for base in dict.fromkeys([parent, ()]):
            for name in _NAME_FIELDS:
                try:
                    v = get_field(decoded, (*base, name))
                except (AttributeError, KeyError, IndexError, TypeError):
                    continue
                if isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v):
                    return (*base, name)
        return None

    # -- time ---------------------------------------------------------------
    def time_of(self, message: Message, decoded: Any) -> int:
        if self.r.time_source == "log_time":
            return message.log_time
        try:
            if self.stamp_parts is not None:
                t = _stamp_ns(get_field(decoded, self.stamp_parts))
            elif _has(decoded, "header"):
                t = _stamp_ns(_g(_g(decoded, "header"), "stamp"))
            elif _has(decoded, "timestamp"):
                t = _stamp_ns(_g(decoded, "timestamp"))
            else:
                return message.log_time  # messages without a stamp (std_msgs/Int32) keep log time
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise self.fail(
                f"message {self.count}: no usable header stamp ({exc}); set stamp_field or "
                "use time_source: log_time",
                E.BAD_FIELD,
                message.log_time,
            ) from None
        if not STAMP_MIN_NS <= t < STAMP_MAX_NS:
            what = "zero" if t == 0 else ("before 2000" if t < STAMP_MIN_NS else "after 2100")
            raise self.fail(
                f"message {self.count}: header stamp {t} ns is {what} (an unset clock or a unit "
                "error; stamps are read as {sec, nanosec}, {sec, nsec}, float seconds or "
                "integer nanoseconds)",
                E.BAD_STAMP,
                message.log_time,
            )
        return t

    # -- values -------------------------------------------------------------
    def _select(self, vec: np.ndarray, decoded: Any, t: int) -> np.ndarray:
        """Pick and order the mapped joints: by name when the message carries names."""
        msg_names = None
        if self.names_parts is not None:
            try:
                msg_names = get_field(decoded, self.names_parts)
            except (AttributeError, KeyError, IndexError, TypeError):
                raise self.fail(
                    f"message {self.count} has no names field "
                    f"{'.'.join(str(x) for x in self.names_parts)!r}",
                    E.BAD_FIELD,
                    t,
                ) from None
            if msg_names is not None and len(msg_names) == 0:
                msg_names = None
        if msg_names is not None:
            if self._last_msg_names is not None and msg_names == self._last_msg_names:
                return vec[self._last_index]
            if len(msg_names) != vec.shape[0]:
                raise self.fail(
                    f"message {self.count} carries {len(msg_names)} names but "
                    f"{vec.shape[0]} values",
                    E.SHAPE_MISMATCH,
                    t,
                )
            msg_names = [str(n) for n in msg_names]
            dupes = sorted({n for n in msg_names if msg_names.count(n) > 1})
            if dupes:
                raise self.fail(
                    f"message {self.count} repeats joint names {dupes}", E.JOINT_NAMES, t
                )
            if self._first_names is not None and msg_names != self._first_names:
                raise self.fail(
                    f"the joint name order changes at message {self.count}: {msg_names} after "
                    f"{self._first_names} (a publisher that reorders its joints cannot be "
                    "aligned reliably)",
                    E.JOINT_NAMES,
                    t,
                )
            wanted = self.joints if self.joints is not None else (self.names or msg_names)
            lookup = {n: i for i, n in enumerate(msg_names)}
            missing = [j for j in wanted if j not in lookup]
            if missing:
                raise self.fail(
                    f"joint names do not match the topic map entry {self.where}: {missing} not "
                    f"among the message's names {msg_names}",
                    E.JOINT_NAMES,
                    t,
                )
            if self.names is None:
                self.names = list(wanted)
            self._first_names = msg_names
            self._last_msg_names = list(msg_names)
            self._last_index = np.array([lookup[j] for j in wanted], dtype=np.intp)
            return vec[self._last_index]
        if self._first_names is not None:
            raise self.fail(
                f"message {self.count} carries no names, earlier ones did", E.JOINT_NAMES, t
            )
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

    def decode(self, message: Message) -> Any:
        if self.unsupported is not None:
            raise self.fail(self.unsupported, E.UNSUPPORTED_ENCODING, message.log_time)
        assert self.decoder is not None
        try:
            return self.decoder(message.data)
        except Exception as exc:  # decoders raise many types on corrupt payloads
            raise self.fail(
                f"message {self.count} cannot be decoded ({exc})", E.CORRUPT_CHUNK, message.log_time
            ) from None

    def add(self, message: Message, decoded: Any) -> None:
        if self.count == 0:
            self._check_fields(decoded, message.log_time)
        t = self.time_of(message, decoded)
        if self.r.t0 is None:
            self.r.t0 = t
        if self.role == "marker":
            self.times.append(t)
            self.count += 1
            return
        if self.role == "image":
            if self.image_shape is None:
                self.image_shape = decode_image(decoded, self, t).shape  # type: ignore[assignment]
            self.times.append(t)
            self.count += 1
            return
        try:
            raw = get_field(decoded, self.field_parts)
        except (AttributeError, KeyError, IndexError, TypeError):
            raise self.fail(
                f"message {self.count} has no field {'.'.join(str(x) for x in self.field_parts)!r}",
                E.BAD_FIELD,
                t,
            ) from None
        try:
            vec = _to_vector(raw)
        except (TypeError, ValueError) as exc:
            raise self.fail(
                f"map entry {self.where}: field {'.'.join(str(x) for x in self.field_parts)!r} "
                f"is not numeric ({exc})",
                E.BAD_FIELD,
                t,
            ) from None
        if self.role in ("command", "state"):
            vec = self._select(vec, decoded, t)
        elif self.names is None:
            self.names = self._default_names(vec.shape[0])
        if self.values is None:
            self.values = _Grow(vec.shape[0])
        elif vec.shape[0] != self.values.data.shape[1]:
            raise self.fail(
                f"message {self.count} has {vec.shape[0]} values, earlier ones had "
                f"{self.values.data.shape[1]}",
                E.SHAPE_MISMATCH,
                t,
            )
        self.values.append(vec)
        self.times.append(t)
        self.count += 1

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
            raise self.fail(
                f"non-finite value (NaN/inf) in {cols} at message {i}", E.NON_FINITE, int(times[i])
            )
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
    """One pass over one file: one handler per map entry, handlers grouped by topic."""

    def __init__(self, path: Path, topic_map: TopicMap) -> None:
        self.path = path
        self.map = topic_map
        self.time_source = topic_map.time_source
        self.t0: int | None = None
        self.last_log_time: int | None = None
        self.by_topic: dict[str, list[_Topic]] = {}
        self.groups: dict[str, list[_Topic]] = {}
        for group in ("command", "state", "environment_state"):
            self.groups[group] = [
                self._add(spec.topic, group, spec, f"{group}[{i}]")
                for i, spec in enumerate(getattr(topic_map, group))
            ]
        self.extras = {
            n: self._add(spec.topic, "extra", spec, f"extras.{n}")
            for n, spec in topic_map.extras.items()
        }
        self.images = {
            n: self._add(spec.topic, "image", spec, f"images.{n}")
            for n, spec in topic_map.images.items()
        }
        self.marker: _Topic | None = None
        if topic_map.split is not None and topic_map.split.by_topic is not None:
            self.marker = self._add(topic_map.split.by_topic, "marker", None, "split.by_topic")

    def _add(self, topic: str, role: str, spec: Any, where: str) -> _Topic:
        handler = _Topic(self, topic, role, spec, where)
        self.by_topic.setdefault(topic, []).append(handler)
        return handler


def _open_channel(record: Channel, schema: Schema | None, handlers: list[_Topic]) -> None:
    """Give every handler of the channel's topic its decoder (or the reason there is none)."""
    decoder: Callable[[bytes], Any] | None = None
    unsupported: str | None = None
    try:
        decoder = _decoder_for(record, schema)
    except McapError as exc:
        unsupported = f"schema {record.schema_id} cannot be used ({exc})"
    else:
        if decoder is None:
            senc = schema.encoding if schema is not None else "none"
            unsupported = (
                f"unsupported encoding: message encoding {record.message_encoding!r} with "
                f"schema encoding {senc!r} (supported: cdr/ros2msg, json/jsonschema, "
                "protobuf/protobuf)"
            )
    for handler in handlers:
        handler.channel_seen = True
        handler.decoder = decoder
        handler.unsupported = unsupported
        handler.schema_name = schema.name if schema is not None else ""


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
    channels: dict[int, list[_Topic]] = {}
    file_topics: dict[str, str] = {}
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
                    handlers = channels.get(record.channel_id)
                    if handlers is not None:
                        decoded = handlers[0].decode(record)
                        for handler in handlers:
                            handler.add(record, decoded)
                        n_msgs += 1
                        r.last_log_time = record.log_time
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    schema = schemas.get(record.schema_id) if record.schema_id else None
                    file_topics[record.topic] = schema.name if schema is not None else ""
                    handlers = r.by_topic.get(record.topic)
                    if handlers is not None:
                        _open_channel(record, schema, handlers)
                        channels[record.id] = handlers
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

    def has_topics() -> str:
        listed = ", ".join(f"{t} ({n or 'schemaless'})" for t, n in sorted(file_topics.items()))
        return f"the file has: {listed or 'no topics'}"

    def missing(handler: _Topic) -> McapIngestError:
        if n_all == 0:
            return McapIngestError(
                "empty episode: the file holds no messages",
                kind=E.EMPTY_EPISODE,
                file=path,
                topic=handler.topic,
            )
        if not handler.channel_seen:
            return McapIngestError(
                f"map entry {handler.where}: topic {handler.topic} is missing from the file; "
                + has_topics(),
                kind=E.MISSING_TOPIC,
                file=path,
                topic=handler.topic,
            )
        kind = E.EMPTY_EPISODE if handler.role in ("command", "state") else E.MISSING_TOPIC
        return McapIngestError(
            f"{'empty episode: ' if kind == E.EMPTY_EPISODE else ''}map entry {handler.where}: "
            f"topic {handler.topic} has no messages",
            kind=kind,
            file=path,
            topic=handler.topic,
        )

    every = [
        *r.groups["command"],
        *r.groups["state"],
        *r.groups["environment_state"],
        *r.extras.values(),
        *r.images.values(),
    ]
    for handler in every:
        if handler.count == 0:
            raise missing(handler)
    if r.marker is not None and not r.marker.channel_seen:
        raise missing(r.marker)

    command = [h.series() for h in r.groups["command"]]
    state = [h.series() for h in r.groups["state"]]
    env = [h.series() for h in r.groups["environment_state"]]
    extras = {name: h.series() for name, h in r.extras.items()}
    images = {
        name: ImageSeries(h.topic, h.times.array()[:, 0], h.image_shape)  # type: ignore[arg-type]
        for name, h in r.images.items()
    }
    markers = r.marker.times.array()[:, 0] if r.marker is not None else None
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
                            dec(record.data), r.images[name], record.log_time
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
