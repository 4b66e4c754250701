"""The paired episode: what the numerical core consumes.

An :class:`Episode` holds one demonstration's *paired* channels: column ``j`` of
``command`` is the operator command whose response is column ``j`` of ``state``
(the channel map decides the pairing, see :mod:`csdw_core.channels`). Values are
raw, in each stream's own units; calibration maps them to [0, 1].
"""

from __future__ import annotations

import hashlib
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

Calibration makes three passes (raw statistics, calibrated statistics, cue scales), so it takes
either a re-iterable (a list) or a zero-argument callable returning a fresh
iterator (streaming from disk, so memory stays bounded).
"""


def iterate(source: EpisodeSource) -> Iterator[Episode]:
    """A fresh iterator over ``source``."""
    if callable(source):
        return iter(source())
    return iter(source)


MIN_EPISODE_FRAMES = 3
"""Shortest episode calibration uses: a change (two frames) and a state response to it
one frame later. Shorter episodes (one- and two-frame ones) are skipped with a count and
a :class:`ShortEpisodeWarning`; calibration refuses when none is left."""


class ShortEpisodeWarning(UserWarning):
    """Episodes were skipped because they are too short to calibrate or to score."""


class EpisodeFingerprint:
    """Order-independent digest of a set of episodes (indices, shapes and values).

    ``add`` each episode once; :meth:`hexdigest` is the sha256 (first 16 hex digits)
    of the sorted per-episode digests, so any iteration order gives the same result.
    Memory: 32 bytes per episode.
    """

    def __init__(self) -> None:
        self._digests: dict[int, bytes] = {}

    def add(self, ep: Episode) -> None:
        """Digest ``ep``: ``episode_index``, ``(T, J)`` and the float64 command and state."""
        h = hashlib.sha256()
        h.update(np.asarray([ep.episode_index, *ep.command.shape], dtype=np.int64).tobytes())
        h.update(np.ascontiguousarray(ep.command, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(ep.state, dtype=np.float64).tobytes())
        self._digests[int(ep.episode_index)] = h.digest()

    def __len__(self) -> int:
        return len(self._digests)

    def hexdigest(self) -> str:
        h = hashlib.sha256()
        for index in sorted(self._digests):
            h.update(np.int64(index).tobytes())
            h.update(self._digests[index])
        return h.hexdigest()[:16]
