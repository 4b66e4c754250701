"""What an MCAP log holds (``csdw inspect``) and a drafted topic map (``--suggest-map``).

:func:`summarize_mcap` streams a file once (no message kept, only the first
message of each channel decoded) and lists every topic with its schema,
encoding, message count, rate, time span and numeric field paths.
:func:`suggest_topic_map` turns the summaries into a topic map by convention:
``sensor_msgs/JointState`` is the measured state (``position`` by ``name``),
``trajectory_msgs/JointTrajectory`` (``points[0].positions`` by ``joint_names``)
and ``std_msgs/Float64MultiArray`` (``data``, ros2_control forward controllers)
are commands, ``control_msgs`` controller states give ``reference`` / ``feedback``,
and other topics or fields are classified by words in their names. Every guess
is written as a comment for the user to confirm.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from csdw_core.ingest import errors as E
from csdw_core.ingest.errors import McapIngestError
from csdw_core.ingest.fields import field_paths
from csdw_core.ingest.mcap_source import _decoder_for, get_field, split_path

NS = 1_000_000_000


@dataclass
class TopicSummary:
    """One topic of an MCAP file.

    Attributes:
        topic: the topic.
        schema: schema name (``""`` when schemaless).
        encoding: message encoding (``cdr``, ``json``, ``protobuf``...).
        count: number of messages.
        first_ns, last_ns: first and last log time, ns.
        fields: ``[(path, kind), ...]`` of the first message (see :func:`field_paths`);
            empty when it could not be decoded.
        sample: the first decoded message (None when undecodable).
        decode_error: why the first message could not be decoded.
    """

    topic: str
    schema: str
    encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    fields: list[tuple[str, str]] = field(default_factory=list)
    sample: Any = None
    decode_error: str | None = None

    @property
    def rate_hz(self) -> float | None:
        if self.count < 2 or self.first_ns is None or self.last_ns is None:
            return None
        span = (self.last_ns - self.first_ns) / NS
        return (self.count - 1) / span if span > 0 else None

    def line(self) -> str:
        """``/joint_states  sensor_msgs/msg/JointState  cdr  1500 msgs  100.0 Hz  name[6] ... header.stamp``."""
        rate = f"{self.rate_hz:.1f} Hz" if self.rate_hz is not None else "- Hz"
        values = " ".join(f"{p}{k}" for p, k in self.fields if k != "stamp")
        stamps = " ".join(p for p, k in self.fields if k == "stamp")
        body = values if self.decode_error is None else f"(undecodable: {self.decode_error})"
        parts = [self.topic, self.schema or "schemaless", self.encoding, f"{self.count} msgs", rate]
        return "  ".join([*parts, body, *([stamps] if stamps else [])])


@dataclass
class McapSummary:
    """Every topic of one MCAP file, and its time span."""

    path: Path
    topics: dict[str, TopicSummary]
    first_ns: int | None
    last_ns: int | None

    def lines(self) -> list[str]:
        span = (
            f"{(self.last_ns - self.first_ns) / NS:.3f} s"
            if self.first_ns is not None and self.last_ns is not None
            else "empty"
        )
        n = sum(t.count for t in self.topics.values())
        head = f"{self.path}  {len(self.topics)} topics  {n} messages  span {span}"
        return [
            head,
            *("  " + t.line() for t in sorted(self.topics.values(), key=lambda t: t.topic)),
        ]


def summarize_mcap(path: str | Path) -> McapSummary:
    """Stream one MCAP file and summarize its topics (see :class:`TopicSummary`).

    Raises:
        McapIngestError: the file is missing, truncated or corrupt.
    """
    path = Path(path)
    if not path.is_file():
        raise McapIngestError(f"{path} is not a file", kind=E.NO_INPUT, file=path)
    schemas: dict[int, Schema] = {}
    by_id: dict[int, tuple[TopicSummary, Any]] = {}
    topics: dict[str, TopicSummary] = {}
    first = last = None
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    schema = schemas.get(record.schema_id) if record.schema_id else None
                    ts = topics.setdefault(
                        record.topic,
                        TopicSummary(
                            record.topic, schema.name if schema else "", record.message_encoding
                        ),
                    )
                    try:
                        dec = _decoder_for(record, schema)
                    except Exception as exc:  # mcap raises several types on bad schemas
                        dec, ts.decode_error = None, str(exc)
                    if dec is None and ts.decode_error is None:
                        ts.decode_error = f"unsupported encoding {record.message_encoding!r}"
                    by_id[record.id] = (ts, dec)
                elif isinstance(record, Message) and record.channel_id in by_id:
                    ts, dec = by_id[record.channel_id]
                    t = record.log_time
                    if ts.count == 0 and dec is not None:
                        try:
                            ts.sample = dec(record.data)
                            ts.fields = field_paths(ts.sample)
                        except Exception as exc:  # decoders raise many types
                            ts.decode_error = str(exc)
                    ts.count += 1
                    ts.first_ns = t if ts.first_ns is None else min(ts.first_ns, t)
                    ts.last_ns = t if ts.last_ns is None else max(ts.last_ns, t)
                    first = t if first is None else min(first, t)
                    last = t if last is None else max(last, t)
        except (struct.error, ValueError, EOFError, Exception) as exc:
            if isinstance(exc, McapIngestError):
                raise
            raise McapIngestError(
                f"cannot read the file ({type(exc).__name__}: {exc})",
                kind=E.CORRUPT_CHUNK,
                file=path,
            ) from None
    return McapSummary(path, topics, first, last)


# -- suggesting a topic map ---------------------------------------------------

_COMMAND_WORDS = ("command", "cmd", "action", "leader", "target", "desired", "reference", "goal")
_COMMAND_WORDS += ("setpoint", "trajectory", "controller")
_STATE_WORDS = (
    "state",
    "measured",
    "follower",
    "feedback",
    "actual",
    "observation",
    "joint_states",
)


def _score(text: str) -> int:
    """> 0: looks like a command, < 0: like a measured state, 0: no clue."""
    words = text.lower()
    return sum(w in words for w in _COMMAND_WORDS) - sum(w in words for w in _STATE_WORDS)


@dataclass
class _Candidate:
    topic: str
    field: str
    names_field: str | None
    names: list[str] | None
    length: int
    side: str  # command | state
    why: str
    stamped: bool


def _names(sample: Any, path: str | None) -> list[str] | None:
    if path is None or sample is None:
        return None
    try:
        v = get_field(sample, split_path(path))
    except (AttributeError, KeyError, IndexError, TypeError):
        return None
    return [str(x) for x in v] if v else None


def _length(sample: Any, path: str) -> int:
    try:
        return len(get_field(sample, split_path(path)))
    except (AttributeError, KeyError, IndexError, TypeError):
        return 0


def _candidates(ts: TopicSummary) -> list[_Candidate]:
    """The command/state arrays a topic offers, by message convention, then by name."""
    s, sample = ts.schema, ts.sample
    if sample is None:
        return []
    stamped = any(k == "stamp" for _, k in ts.fields)
    paths = {p: k for p, k in ts.fields}

    def cand(fld: str, nf: str | None, side: str, why: str) -> _Candidate:
        return _Candidate(
            ts.topic, fld, nf, _names(sample, nf), _length(sample, fld), side, why, stamped
        )

    if s.endswith("JointTrajectoryControllerState") or (
        "reference.positions" in paths and "feedback.positions" in paths
    ):
        ref = "reference.positions" if "reference.positions" in paths else "desired.positions"
        fb = "feedback.positions" if "feedback.positions" in paths else "actual.positions"
        nf = "joint_names" if "joint_names" in paths else None
        why = f"{s or 'controller state'}: {ref} is the command, {fb} the measured state"
        return [cand(ref, nf, "command", why), cand(fb, nf, "state", why)]
    if s.endswith("JointState") and "position" in paths:
        side = "command" if _score(ts.topic) > 0 else "state"
        why = f"sensor_msgs/JointState on {ts.topic}: " + (
            "a command by its topic name" if side == "command" else "the measured state"
        )
        return [cand("position", "name" if "name" in paths else None, side, why)]
    if s.endswith("JointTrajectory") and "points" in paths:
        nf = "joint_names" if "joint_names" in paths else None
        return [
            cand("points[0].positions", nf, "command", "trajectory_msgs/JointTrajectory: a command")
        ]
    if s.endswith("Float64MultiArray") or (set(paths) >= {"data", "layout.data_offset"}):
        side = "state" if _score(ts.topic) < 0 else "command"
        why = f"Float64MultiArray on {ts.topic}: " + (
            "a ros2_control forward-controller command" if side == "command" else "a state by name"
        )
        return [cand("data", None, side, why)]
    # generic: array fields classified by their own names, then by the topic name
    name_field = next((p for p in ("name", "names", "joint_names") if p in paths), None)
    out = []
    for p, k in ts.fields:
        if not k.startswith("[") or p in ("name", "names", "joint_names") or "[0]." in p:
            continue
        if _length(sample, p) == 0 or isinstance(_first(sample, p), str):
            continue
        sc = _score(p) or _score(ts.topic)
        if sc == 0:
            continue
        side = "command" if sc > 0 else "state"
        out.append(cand(p, name_field, side, f"field {p!r} of {ts.topic}: a {side} by its name"))
    return out


def _first(sample: Any, path: str) -> Any:
    try:
        v = get_field(sample, split_path(path))
        return v[0] if len(v) else None
    except (AttributeError, KeyError, IndexError, TypeError):
        return None


def _natural(name: str) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def suggest_topic_map(summaries: Sequence[McapSummary]) -> tuple[dict, list[str]]:
    """Draft a topic map from one or more file summaries.

    Returns:
        ``(mapping, notes)``: the map (as ``topics.yaml`` holds it) and one line per
        guess the user should confirm.

    Raises:
        McapIngestError: no command or no state candidate was found (the message
            lists every topic and its fields).
    """
    topics: dict[str, TopicSummary] = {}
    for s in summaries:
        for t, ts in s.topics.items():
            topics.setdefault(t, ts)
    cands = [c for ts in topics.values() for c in _candidates(ts) if c.length > 0]
    cmds = [c for c in cands if c.side == "command"]
    states = [c for c in cands if c.side == "state"]
    if not cmds or not states:
        listing = "; ".join(t.line() for t in topics.values())
        missing = "command" if not cmds else "measured-state"
        raise McapIngestError(
            f"no {missing} topic recognized; write the map by hand (see csdw inspect). The "
            f"file has: {listing or 'no topics'}",
            kind=E.MISSING_TOPIC,
            file=summaries[0].path if summaries else None,
        )
    notes: list[str] = []
    pairs: list[tuple[_Candidate, _Candidate, list[str]]] = []
    used: set[int] = set()
    for c in cmds:
        best, best_score = None, -1
        for k, st in enumerate(states):
            if k in used:
                continue
            if c.names and st.names:
                score = len(set(c.names) & set(st.names)) * 10
            else:
                score = 5 if st.length == c.length else 0
            score += c.topic == st.topic  # same message: the pairing is certain
            if score > best_score:
                best, best_score = k, score
        if best is None or best_score <= 0:
            notes.append(f"GUESS: command {c.topic} {c.field} has no state partner; left out")
            continue
        st = states[best]
        used.add(best)
        if c.names and st.names:
            joints = sorted((n for n in c.names if n in set(st.names)), key=_natural)
            notes.append(f"{c.why}; paired with {st.topic} {st.field} by joint name")
        elif st.names and st.length == c.length:
            joints = sorted(st.names, key=_natural)
            notes.append(
                f"GUESS: {c.topic} {c.field} carries no names; its {c.length} values are assumed "
                f"to be the joints of {st.topic} in sorted order {joints} (check the "
                "controller's `joints` parameter)"
            )
        elif c.names and c.length == st.length:
            joints = list(c.names)
            notes.append(
                f"GUESS: {st.topic} {st.field} carries no names; assumed in the order of "
                f"{c.topic} {joints}"
            )
        else:
            joints = [f"{c.topic.strip('/').replace('/', '_')}_{i}" for i in range(c.length)]
            notes.append(
                f"GUESS: neither {c.topic} nor {st.topic} names its values; paired by index as "
                f"{joints[0]}..{joints[-1]}"
            )
        pairs.append((c, st, joints))
    if not pairs:
        raise McapIngestError(
            "no command topic could be paired with a measured-state topic: " + "; ".join(notes),
            kind=E.MISSING_TOPIC,
            file=summaries[0].path if summaries else None,
        )
    stamped = all(st.stamped for _, st, _ in pairs)
    notes.append(
        "time_source header_stamp: the state topics carry header stamps (messages without one "
        "keep their log time)"
        if stamped
        else "time_source log_time: not every state topic carries a header stamp"
    )

    def entry(c: _Candidate, joints: list[str], by_name: bool) -> dict:
        e: dict[str, Any] = {"topic": c.topic, "field": c.field}
        if c.names_field is not None and by_name:
            e["names_field"] = c.names_field
        e["joints"] = list(joints)  # a copy: no YAML anchors in the output
        return e

    mapping: dict[str, Any] = {
        "time_source": "header_stamp" if stamped else "log_time",
        "command": [entry(c, j, bool(c.names)) for c, _, j in pairs],
        "state": [entry(st, j, bool(st.names)) for _, st, j in pairs],
    }
    grippers = [j for _, _, js in pairs for j in js if "gripper" in j.lower()]
    if grippers:
        mapping["grippers"] = grippers
        notes.append(f"GUESS: grippers by name: {grippers}")
    return mapping, notes


def render_topic_map(mapping: dict, notes: list[str], sources: Sequence[Path]) -> str:
    """The drafted map as YAML, with the guesses as comments at the top."""
    import yaml

    head = [
        f"# topic map drafted by csdw ingest mcap --suggest-map from {', '.join(map(str, sources))}",
        "# confirm every GUESS below, then: csdw ingest mcap LOG... --map THIS.yaml --out DS --fps N",
    ]
    head += [f"# {n}" for n in notes]
    return "\n".join(head) + "\n" + yaml.safe_dump(mapping, sort_keys=False)
