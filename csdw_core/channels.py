"""Which command coordinate pairs with which state coordinate (the channel map).

CSDW compares each recorded command ``u_j`` with the measured state ``s_j`` that
responds to it, so the ``action`` vector (``D_u`` coordinates) and the
``observation.state`` vector (``D_s`` coordinates) must be *paired* first:

* without a map, coordinates pair by identical names (the usual LeRobot case,
  where ``action`` and ``observation.state`` share their ``names``);
* when the names differ, or the vectors have different lengths (a 6-D leader
  arm commanding a 7-D follower), a :class:`ChannelMap` says which command
  coordinate drives which state coordinate, which channels are grippers and
  which arm each belongs to.

``pair_channels`` turns the two name lists (and an optional map) into
:class:`PairedChannels`: index arrays that select the ``(T, J)`` paired command
and state columns from the ``(T, D_u)`` and ``(T, D_s)`` feature arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict

from csdw_core.errors import ChannelMapError

ARMS = ("left", "right")
"""Name prefixes that name an arm; any other channel belongs to the arm ``"arm"``."""


def default_is_gripper(name: str) -> bool:
    """A channel is a gripper when ``"gripper"`` is part of its name (case-insensitive)."""
    return "gripper" in name.lower()


def default_arm(name: str) -> str:
    """The channel name's prefix before the first ``_`` when it is ``left``/``right``, else ``arm``."""
    prefix = name.split("_", 1)[0].lower()
    return prefix if prefix in ARMS else "arm"


class ChannelSpec(BaseModel):
    """One paired channel: a command coordinate, the state coordinate that answers it."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)

    name: str = pydantic.Field(min_length=1)
    """Channel name used in calibration.json, plots and reports."""
    command: str | int
    """The command (``action``) coordinate: a feature name or a 0-based index."""
    state: str | int
    """The state (``observation.state``) coordinate: a feature name or a 0-based index."""
    arm: str | None = None
    """The arm this channel belongs to (default: the name's ``left``/``right`` prefix, else ``arm``)."""
    gripper: bool | None = None
    """Whether the channel is a gripper (default: ``"gripper"`` in the name)."""

    @pydantic.field_validator("command", "state")
    @classmethod
    def _non_negative(cls, v: str | int) -> str | int:
        if isinstance(v, int) and v < 0:
            raise ValueError(f"index must be >= 0, got {v}")
        if isinstance(v, str) and not v:
            raise ValueError("feature name must not be empty")
        return v

    @property
    def resolved_arm(self) -> str:
        return self.arm if self.arm is not None else default_arm(self.name)

    @property
    def resolved_gripper(self) -> bool:
        return self.gripper if self.gripper is not None else default_is_gripper(self.name)


class ChannelMap(BaseModel):
    """Pairs command coordinates with state coordinates (YAML or JSON, see ARCHITECTURE.md)."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)

    channels: list[ChannelSpec] = pydantic.Field(min_length=1)
    """The paired channels, in the order they are scored and reported."""

    @pydantic.field_validator("channels")
    @classmethod
    def _unique_names(cls, v: list[ChannelSpec]) -> list[ChannelSpec]:
        seen: set[str] = set()
        for spec in v:
            if spec.name in seen:
                raise ValueError(f"channel name {spec.name!r} appears more than once")
            seen.add(spec.name)
        return v


@dataclass
class PairedChannels:
    """The paired channels of a dataset.

    Attributes:
        names: ``(J,)`` channel names.
        command_index: ``(J,)`` int64 column of each channel in the command vector ``(D_u,)``.
        state_index: ``(J,)`` int64 column of each channel in the state vector ``(D_s,)``.
        is_gripper: ``(J,)`` bool, gripper channels.
        arms: ``(J,)`` arm name of each channel.
        command_names: ``(D_u,)`` names of the full command vector.
        state_names: ``(D_s,)`` names of the full state vector.
    """

    names: list[str]
    command_index: np.ndarray
    state_index: np.ndarray
    is_gripper: np.ndarray
    arms: list[str]
    command_names: list[str] = field(default_factory=list)
    state_names: list[str] = field(default_factory=list)

    @property
    def num_channels(self) -> int:
        return len(self.names)

    def select(self, command: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(T, D_u)``, ``(T, D_s)`` feature arrays -> ``(T, J)`` paired command and state."""
        return command[:, self.command_index], state[:, self.state_index]


def _resolve(
    ref: str | int, names: Sequence[str], *, stream: str, where: str, file: str | Path | None
) -> int:
    if isinstance(ref, int):
        if ref >= len(names):
            raise ChannelMapError(
                f"{where}: index {ref} is out of range for the {stream} vector of "
                f"{len(names)} coordinates",
                file=file,
                field=where,
            )
        return ref
    if ref not in names:
        raise ChannelMapError(
            f"{where}: {ref!r} is not a {stream} coordinate; known names: {list(names)}",
            file=file,
            field=where,
        )
    return list(names).index(ref)


def _check_unique(names: Sequence[str], stream: str, file: str | Path | None) -> None:
    dupes = sorted({n for n in names if list(names).count(n) > 1})
    if dupes:
        raise ChannelMapError(
            f"the {stream} names repeat {dupes}: pairing by name is ambiguous; pass "
            "--channel-map with indices",
            file=file,
            field=stream,
        )


def pair_channels(
    command_names: Sequence[str],
    state_names: Sequence[str],
    channel_map: ChannelMap | None = None,
    *,
    file: str | Path | None = None,
) -> PairedChannels:
    """Pair command coordinates with state coordinates.

    Args:
        command_names: ``(D_u,)`` names of the command (``action``) vector.
        state_names: ``(D_s,)`` names of the state (``observation.state``) vector.
        channel_map: the explicit pairing; without it, identical names pair.
        file: the file errors should name (the dataset's ``info.json``, or the map).

    Raises:
        ChannelMapError: names or lengths differ and no map is given (the message
            says a map is required); a map names an unknown coordinate or an
            index out of range (``field`` is ``channels[i].command`` / ``.state``);
            two channels use the same coordinate; nothing pairs.
    """
    command_names = [str(n) for n in command_names]
    state_names = [str(n) for n in state_names]
    if channel_map is None:
        if not command_names or not state_names:
            raise ChannelMapError(
                "no paired channels: the command or the state vector is empty",
                file=file,
                field="action" if not command_names else "observation.state",
            )
        if len(command_names) != len(state_names):
            raise ChannelMapError(
                f"the command vector has {len(command_names)} coordinates and the state vector "
                f"{len(state_names)}: a channel map is required (--channel-map) to say which "
                "command coordinate drives which state coordinate",
                file=file,
                field="names",
            )
        _check_unique(command_names, "action", file)
        _check_unique(state_names, "observation.state", file)
        missing = [n for n in command_names if n not in state_names]
        if missing:
            raise ChannelMapError(
                f"command names {missing} have no identical state name: a channel map is "
                "required (--channel-map) to pair channels whose names differ",
                file=file,
                field="names",
            )
        specs = [ChannelSpec(name=n, command=n, state=n) for n in command_names]
    else:
        specs = list(channel_map.channels)

    cmd_idx, st_idx = [], []
    for i, spec in enumerate(specs):
        cmd_idx.append(
            _resolve(
                spec.command,
                command_names,
                stream="command",
                where=f"channels[{i}].command",
                file=file,
            )
        )
        st_idx.append(
            _resolve(
                spec.state, state_names, stream="state", where=f"channels[{i}].state", file=file
            )
        )
    for stream, idx in (("command", cmd_idx), ("state", st_idx)):
        seen: dict[int, int] = {}
        for i, k in enumerate(idx):
            if k in seen:
                raise ChannelMapError(
                    f"channels[{seen[k]}] and channels[{i}] use the same {stream} coordinate {k}",
                    file=file,
                    field=f"channels[{i}].{stream}",
                )
            seen[k] = i
    return PairedChannels(
        names=[s.name for s in specs],
        command_index=np.asarray(cmd_idx, dtype=np.int64),
        state_index=np.asarray(st_idx, dtype=np.int64),
        is_gripper=np.asarray([s.resolved_gripper for s in specs], dtype=bool),
        arms=[s.resolved_arm for s in specs],
        command_names=command_names,
        state_names=state_names,
    )
