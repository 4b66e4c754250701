"""The paired episode: what the numerical core consumes.

An :class:`Episode` holds one demonstration's *paired* channels: column ``j`` of
``command`` is the operator command whose response is column ``j`` of ``state``
(the channel map decides the pairing, see :mod:`csdw_core.channels`). Values are
raw, in each stream's own units; calibration maps them to [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Episode:
    """One demonstration's paired command and state streams.

    Attributes:
        episode_index: the dataset's episode index.
        command: ``(T, J)`` raw commands ``U`` of the paired channels.
        state: ``(T, J)`` raw measured states ``S`` of the same channels.
        index: ``(T,)`` global frame indices (LeRobot's ``index`` column).
        frame_index: ``(T,)`` frame indices within the episode (0..T-1).
    """

    episode_index: int
    command: np.ndarray
    state: np.ndarray
    index: np.ndarray | None = None
    frame_index: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.command = np.asarray(self.command, dtype=np.float64)
        self.state = np.asarray(self.state, dtype=np.float64)
        if self.command.ndim != 2 or self.command.shape != self.state.shape:
            raise ValueError(
                f"episode {self.episode_index}: command {self.command.shape} and state "
                f"{self.state.shape} must both be (T, J)"
            )
        t = self.command.shape[0]
        if self.frame_index is None:
            self.frame_index = np.arange(t, dtype=np.int64)
        if self.index is None:
            self.index = self.frame_index.copy()

    @property
    def num_frames(self) -> int:
        return int(self.command.shape[0])

    @property
    def num_channels(self) -> int:
        return int(self.command.shape[1])


EpisodeSource = Callable[[], Iterator[Episode]] | Iterable[Episode]
"""Something that yields episodes, possibly more than once.

Calibration makes two passes (channel statistics, then cue scales), so it takes
either a re-iterable (a list) or a zero-argument callable returning a fresh
iterator (streaming from disk, so memory stays bounded).
"""


def iterate(source: EpisodeSource) -> Iterator[Episode]:
    """A fresh iterator over ``source``."""
    if callable(source):
        return iter(source())
    return iter(source)
