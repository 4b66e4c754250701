"""The topic map: which MCAP topic and field becomes which LeRobot feature.

The YAML (or JSON) shape is the one in ``csdw_core/ARCHITECTURE.md``; ``csdw
simulate`` writes it as ``topics.yaml`` beside the logs it records::

    time_source: log_time
    command:
      - {topic: /left/joint_command, field: position, names_field: name, joints: [...]}
    state:
      - {topic: /left/joint_states, field: position, names_field: name, joints: [...]}
    environment_state:
      - {topic: /objects/poses, field: poses}
    extras:
      gt_phase: {topic: /gt/phase, field: data, dtype: int64}
    images:
      top: {topic: /camera/top/image/compressed}
    grippers: [left_gripper, right_gripper]
    split: null

Topics of one group are concatenated in the declared order (several arms).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from csdw_core.io.configs import load_model

Interpolation = Literal["hold", "linear", "nearest"]
_SEGMENT = r"[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*"
_FIELD_PATH = re.compile(rf"^{_SEGMENT}(\.{_SEGMENT})*$")


def _check_path(value: str | None, what: str) -> str | None:
    if value is not None and not _FIELD_PATH.match(value):
        raise ValueError(
            f"{what} {value!r} must be a dotted path of identifiers, optionally indexed (e.g. header.stamp, points[0].positions)"
        )
    return value


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)

    topic: str = Field(min_length=1)
    """MCAP topic (channel) the values come from."""
    stamp_field: str | None = None
    """Dotted path of the header stamp read when ``time_source`` is ``header_stamp`` (default: ``header.stamp``, else ``timestamp``)."""

    @field_validator("stamp_field")
    @classmethod
    def _stamp_path(cls, v: str | None) -> str | None:
        return _check_path(v, "stamp_field")


class StreamSpec(_Spec):
    """One topic's numeric array mapped onto a span of an output vector (``action``, ``observation.state``)."""

    field: str = "position"
    """Dotted path into the decoded message of the numeric array (e.g. ``position`` of ``sensor_msgs/msg/JointState``, ``points[0].positions`` of ``trajectory_msgs/msg/JointTrajectory``)."""
    names_field: str | None = None
    """Dotted path of the message's name list (``name`` of JointState); ``None`` uses a ``name``/``names``/``joint_names`` list beside the field or at the top of the message when there is one. Joints match by name when a message carries names, by index otherwise."""
    joints: list[str] | None = None
    """Output channel names of this topic, in order; ``None`` takes every value (names from the messages, else ``<topic>/<i>``)."""
    interpolation: Interpolation | None = None
    """Resampling onto the frame grid; ``None`` is the group's rule (commands ``hold``, states ``linear``)."""

    @field_validator("field", "names_field")
    @classmethod
    def _paths(cls, v: str | None) -> str | None:
        return _check_path(v, "field")

    @field_validator("joints")
    @classmethod
    def _unique_joints(cls, v: list[str] | None) -> list[str] | None:
        if v is not None:
            if not v:
                raise ValueError("joints must name at least one joint (or be omitted)")
            dupes = sorted({j for j in v if v.count(j) > 1})
            if dupes:
                raise ValueError(f"joints repeat {dupes}")
        return v


class EnvStreamSpec(_Spec):
    """One topic's object poses (or numeric array) mapped onto ``observation.environment_state``."""

    field: str = "poses"
    """Dotted path of the value: a pose list (``[x, y, z, qw, qx, qy, qz]`` per pose), a pose, or a numeric array."""
    names: list[str] | None = None
    """Output names of the values, in order; ``None`` generates ``<topic>/<i>.<x|y|z|qw|qx|qy|qz>``."""
    interpolation: Interpolation | None = None
    """Resampling onto the frame grid; ``None`` is ``linear``."""

    @field_validator("field")
    @classmethod
    def _path(cls, v: str) -> str:
        return _check_path(v, "field")  # type: ignore[return-value]


class ExtraSpec(_Spec):
    """A per-frame extra column (sample-and-hold), e.g. the simulator's ``gt_phase``."""

    field: str = "data"
    """Dotted path of the scalar or numeric array in the message."""
    dtype: Literal["float32", "float64", "int64", "int32", "bool"] = "float32"
    """Stored dtype of the column."""
    names: list[str] | None = None
    """Names of the column's values; ``None`` leaves them unnamed."""

    @field_validator("field")
    @classmethod
    def _path(cls, v: str) -> str:
        return _check_path(v, "field")  # type: ignore[return-value]


class ImageSpec(_Spec):
    """A camera topic (``sensor_msgs/msg/CompressedImage``, ``Image`` rgb8/bgr8/mono8, or ``foxglove.CompressedImage``), nearest frame."""


class SplitSpec(BaseModel):
    """How one file is cut into several episodes (exactly one rule)."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)

    by_gap_s: float | None = Field(default=None, gt=0)
    """Start a new episode where neither command nor state topics have a message for this many seconds."""
    by_topic: str | None = None
    """Start a new episode at every message on this topic (data before the first marker is dropped)."""

    @model_validator(mode="after")
    def _one_rule(self) -> SplitSpec:
        if (self.by_gap_s is None) == (self.by_topic is None):
            raise ValueError("split needs exactly one of by_gap_s or by_topic")
        return self


class TopicMap(BaseModel):
    """Which MCAP topics and fields become the dataset's features (``csdw ingest mcap --map``)."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)

    time_source: Literal["log_time", "header_stamp"] = "log_time"
    """Message time used for alignment: the MCAP log time or the message's header stamp."""
    command: list[StreamSpec] = Field(min_length=1)
    """Command topics, concatenated in this order into ``action`` (sample-and-hold)."""
    state: list[StreamSpec] = Field(min_length=1)
    """Measured-state topics, concatenated into ``observation.state`` (linear interpolation)."""
    environment_state: list[EnvStreamSpec] = Field(default_factory=list)
    """Object-pose topics, concatenated into ``observation.environment_state``."""
    extras: dict[str, ExtraSpec] = Field(default_factory=dict)
    """Extra per-frame columns by feature name (sample-and-hold)."""
    images: dict[str, ImageSpec] = Field(default_factory=dict)
    """Cameras by name, stored as ``observation.images.<name>`` (nearest frame)."""
    grippers: list[str] = Field(default_factory=list)
    """Channel names that are grippers (recorded in the dataset metadata for calibration)."""
    split: SplitSpec | None = None
    """Cut one file into several episodes by a time gap or a marker topic; ``None``: one file, one episode."""
    max_gap_s: float = Field(default=1.0, gt=0)
    """A larger step between consecutive messages of one topic is a clock jump (or dropout) and rejects the file."""
    robot_type: str | None = None
    """Robot type written into the dataset's ``info.json``."""

    @field_validator("extras", "images")
    @classmethod
    def _feature_names(cls, v: dict) -> dict:
        for name in v:
            if not re.match(r"^[A-Za-z_][A-Za-z0-9_.]*$", name):
                raise ValueError(f"feature name {name!r} must be an identifier")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> TopicMap:
        for group in ("command", "state"):
            specs = getattr(self, group)
            reads = [(s.topic, s.field) for s in specs]
            if len(set(reads)) != len(reads):
                dupes = sorted({r for r in reads if reads.count(r) > 1})
                raise ValueError(f"{group}: the same topic and field are listed twice {dupes}")
            names = [j for s in specs for j in (s.joints or [])]
            dupes = sorted({j for j in names if names.count(j) > 1})
            if dupes:
                raise ValueError(f"{group}: joint names repeat across topics: {dupes}")
        reserved = {"action", "observation.state", "observation.environment_state", "task"}
        clash = reserved & set(self.extras)
        if clash:
            raise ValueError(f"extras: {sorted(clash)} are reserved feature names")
        known = {j for s in [*self.command, *self.state] for j in (s.joints or [])}
        all_named = all(s.joints is not None for s in [*self.command, *self.state])
        if all_named:
            unknown = [g for g in self.grippers if g not in known]
            if unknown:
                raise ValueError(
                    f"grippers: {unknown} are not joints of the command or state topics"
                )
        return self

    def topics(self) -> set[str]:
        """Every topic the map reads."""
        out = {s.topic for s in [*self.command, *self.state, *self.environment_state]}
        out |= {s.topic for s in self.extras.values()}
        out |= {s.topic for s in self.images.values()}
        if self.split is not None and self.split.by_topic is not None:
            out.add(self.split.by_topic)
        return out


def load_topic_map(path: str | Path | None = None, **overrides: object) -> TopicMap:
    """Read a topic map from YAML or JSON; a bad field raises ``ConfigError`` naming it."""
    return load_model(TopicMap, path, **overrides)
