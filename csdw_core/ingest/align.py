"""Time alignment of per-topic series onto a fixed-fps frame grid (pure numpy).

Frame ``k`` of an episode sits at ``t_k = t_start + k / fps``::

    command  u:  |----u0----------u1----------u2----     sample-and-hold: frame k takes
    state    s:  |-s0---s1---s2---s3---s4---s5---s6-     the last command at or before t_k;
    frames   t:  |t0        t1        t2        t3       states are linearly interpolated,
                 ^ t_start = max(first command, first state)    images the nearest one.

``t_start`` is when both the command and the state streams have begun (every
topic of each group), ``t_end`` when the first of them ends. A recording may be
cut into several episodes at gaps in the command/state streams or at the
messages of a marker topic.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from csdw_core.ingest import errors as E
from csdw_core.ingest.errors import McapIngestError
from csdw_core.ingest.topic_map import TopicMap

NS = 1_000_000_000
TOLERANCE_NS = 100_000
"""Timing tolerance (0.1 ms, LeRobot's ``tolerance_s``): a message this close after a frame
time counts as at the frame, so clocks rounded differently do not shift commands by a frame."""
POSE_NAMES = ("x", "y", "z", "qw", "qx", "qy", "qz")
"""Order of one pose's 7 values in ``observation.environment_state``."""


@dataclass
class TopicSeries:
    """The messages of one mapped topic, in recorded order.

    Attributes:
        topic: the MCAP topic.
        times_ns: ``(N,)`` int64 message times (log time or header stamp), ns.
        values: ``(N, D)`` float64 values selected by the topic map.
        names: ``(D,)`` names of the values.
    """

    topic: str
    times_ns: np.ndarray
    values: np.ndarray
    names: list[str]


@dataclass
class ImageSeries:
    """Times and frame shape of one camera topic (payloads are read in a second pass).

    Attributes:
        topic: the MCAP topic.
        times_ns: ``(N,)`` int64 message times, ns.
        shape: ``(H, W, 3)`` of the first image.
    """

    topic: str
    times_ns: np.ndarray
    shape: tuple[int, int, int]


@dataclass
class McapRecording:
    """What one pass over an MCAP file collected for the topic map."""

    path: Path
    sha256: str
    size_bytes: int
    t0_ns: int | None
    """First message time over the mapped topics (for relative times in errors)."""
    command: list[TopicSeries]
    state: list[TopicSeries]
    environment_state: list[TopicSeries]
    extras: dict[str, TopicSeries]
    images: dict[str, ImageSeries]
    markers_ns: np.ndarray | None
    """``(M,)`` times of the split topic's messages, when the map splits by topic."""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    num_messages: int = 0
    """Messages of mapped topics decoded."""


def frame_grid(t_start_ns: int, t_end_ns: int, fps: int, tol_ns: int = TOLERANCE_NS) -> np.ndarray:
    """``(T,)`` int64 frame times ``t_start + round(k * 1e9 / fps)`` that are ``<= t_end + tol_ns``."""
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if t_end_ns < t_start_ns:
        return np.empty(0, dtype=np.int64)
    n = (int(t_end_ns) + int(tol_ns) - int(t_start_ns)) * int(fps) // NS + 1
    k = np.arange(n, dtype=np.int64)
    return int(t_start_ns) + (k * NS + fps // 2) // fps


def sample_and_hold(
    times: np.ndarray, values: np.ndarray, grid: np.ndarray, tol_ns: int = TOLERANCE_NS
) -> np.ndarray:
    """``(T, D)``: for each grid time the last value issued at or before it (within ``tol_ns``).

    Args:
        times: ``(N,)`` increasing message times.
        values: ``(N, D)`` message values.
        grid: ``(T,)`` frame times.
        tol_ns: a message up to this much after a frame time counts as at it.

    Grid times before the first message take the first value (back-fill).
    """
    idx = np.searchsorted(times, grid + tol_ns, side="right") - 1
    return values[np.clip(idx, 0, len(times) - 1)]


def interpolate_linear(
    times: np.ndarray, values: np.ndarray, grid: np.ndarray, tol_ns: int = TOLERANCE_NS
) -> np.ndarray:
    """``(T, D)`` values linearly interpolated at the grid times (held constant past the ends).

    A grid time within ``tol_ns`` of a message takes that message's value exactly.
    """
    n = len(times)
    if n == 1:
        return np.repeat(values[:1], len(grid), axis=0)
    hi = np.clip(np.searchsorted(times, grid, side="right"), 1, n - 1)
    lo = hi - 1
    t0 = times[lo].astype(np.float64)
    dt = (times[hi] - times[lo]).astype(np.float64)
    w = np.clip((grid - t0) / dt, 0.0, 1.0)
    w[np.abs(grid - times[lo]) <= tol_ns] = 0.0
    w[np.abs(times[hi] - grid) <= tol_ns] = 1.0
    w = w[:, None]
    return values[lo] * (1.0 - w) + values[hi] * w


def nearest_indices(times: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """``(T,)`` index of the message nearest in time to each grid time (ties go to the earlier)."""
    n = len(times)
    hi = np.clip(np.searchsorted(times, grid, side="left"), 0, n - 1)
    lo = np.clip(hi - 1, 0, n - 1)
    pick_lo = np.abs(grid - times[lo]) <= np.abs(times[hi] - grid)
    return np.where(pick_lo, lo, hi)


def resample(times: np.ndarray, values: np.ndarray, grid: np.ndarray, how: str) -> np.ndarray:
    """Resample ``(N, D)`` values onto the grid by ``hold``, ``linear`` or ``nearest``."""
    if how == "hold":
        return sample_and_hold(times, values, grid)
    if how == "linear":
        return interpolate_linear(times, values, grid)
    if how == "nearest":
        return values[nearest_indices(times, grid)]
    raise ValueError(f"unknown interpolation {how!r}")


def check_order(times: np.ndarray) -> tuple[str, int] | None:
    """``(kind, i)`` of the first duplicate or backwards step of ``times``, else None."""
    if len(times) < 2:
        return None
    d = np.diff(times)
    bad = d <= 0
    if not bad.any():
        return None
    i = int(np.argmax(bad)) + 1
    return (E.DUPLICATE_TIMESTAMP if d[i - 1] == 0 else E.BACKWARDS_TIMESTAMP), i


def first_gap(times: np.ndarray, max_gap_ns: int) -> int | None:
    """Index of the first message that follows its predecessor by more than ``max_gap_ns``."""
    if len(times) < 2:
        return None
    big = np.diff(times) > max_gap_ns
    return int(np.argmax(big)) + 1 if big.any() else None


def split_by_gap(times: np.ndarray, gap_ns: int) -> list[tuple[int, int]]:
    """``[(lo, hi), ...]`` half-open time ranges between gaps longer than ``gap_ns``.

    Args:
        times: ``(N,)`` sorted times of the streams that define activity.
    """
    if len(times) == 0:
        return []
    cut = np.flatnonzero(np.diff(times) > gap_ns)
    starts = [int(times[0]), *(int(times[c + 1]) for c in cut)]
    ends = [*(int(times[c]) + 1 for c in cut), int(times[-1]) + 1]
    return list(zip(starts, ends, strict=True))


def split_by_markers(markers: np.ndarray, t_last: int) -> list[tuple[int, int]]:
    """Half-open ranges ``[m_i, m_{i+1})``, the last one to ``t_last`` (data before ``m_0`` dropped)."""
    m = np.unique(markers)
    ends = [*m[1:].tolist(), int(t_last) + 1]
    return [(int(a), int(b)) for a, b in zip(m.tolist(), ends, strict=True) if b > a]


@dataclass
class AlignedEpisode:
    """One episode on the frame grid.

    Attributes:
        segment: index of the episode within its source file (0 unless split).
        times_ns: ``(T,)`` frame times, ns (source clock).
        action: ``(T, D_u)`` float32 commands (sample-and-hold).
        state: ``(T, D_s)`` float32 measured states (linear interpolation).
        environment_state: ``(T, D_e)`` float32 or None.
        extras: name -> ``(T, k)`` values (sample-and-hold), cast by the writer.
        image_picks: camera -> ``(T,)`` index of the nearest image message.
        action_names, state_names, env_names: feature names.
    """

    segment: int
    times_ns: np.ndarray
    action: np.ndarray
    state: np.ndarray
    environment_state: np.ndarray | None
    extras: dict[str, np.ndarray]
    image_picks: dict[str, np.ndarray]
    action_names: list[str]
    state_names: list[str]
    env_names: list[str] | None
    extra_names: dict[str, list[str] | None] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.times_ns.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.times_ns[-1] - self.times_ns[0]) / NS if self.num_frames else 0.0


def _concat_names(series: list[TopicSeries]) -> list[str]:
    names = [n for s in series for n in s.names]
    if len(set(names)) == len(names):
        return names
    return [f"{s.topic}/{n}" for s in series for n in s.names]


def _window(times: np.ndarray, lo: int, hi: int) -> slice:
    a, b = np.searchsorted(times, [lo, hi], side="left")
    return slice(int(a), int(b))


def build_episodes(rec: McapRecording, topic_map: TopicMap, fps: int) -> list[AlignedEpisode]:
    """Check the recording's timestamps and cut it into frame-aligned episodes.

    Raises:
        McapIngestError: duplicate/backwards timestamps, a clock jump (a step
            longer than ``max_gap_s`` on a topic, or command and state clocks
            that do not overlap), an episode without frames.
    """
    path, t0 = rec.path, rec.t0_ns

    def fail(msg: str, kind: str, topic: str | None, t: int | None, seg: int | None = None):
        return McapIngestError(
            msg, kind=kind, file=path, topic=topic, time_ns=t, t0_ns=t0, episode=seg
        )

    timed: list[tuple[str, np.ndarray, bool]] = []  # topic, times, gap-checked
    for s in [*rec.command, *rec.state, *rec.environment_state]:
        timed.append((s.topic, s.times_ns, True))
    for s in rec.extras.values():
        timed.append((s.topic, s.times_ns, False))
    for im in rec.images.values():
        timed.append((im.topic, im.times_ns, True))
    for topic, times, _ in timed:
        bad = check_order(times)
        if bad is not None:
            kind, i = bad
            word = "duplicate" if kind == E.DUPLICATE_TIMESTAMP else "backwards"
            raise fail(
                f"{word} timestamp on topic {topic}: message {i} at {int(times[i])} ns follows "
                f"one at {int(times[i - 1])} ns",
                kind,
                topic,
                int(times[i]),
            )

    cs = [*rec.command, *rec.state]
    cmd_range = (
        max(int(s.times_ns[0]) for s in rec.command),
        min(int(s.times_ns[-1]) for s in rec.command),
    )
    st_range = (
        max(int(s.times_ns[0]) for s in rec.state),
        min(int(s.times_ns[-1]) for s in rec.state),
    )
    if cmd_range[0] > st_range[1] or st_range[0] > cmd_range[1]:
        raise fail(
            f"clock jump: command times [{cmd_range[0]}, {cmd_range[1]}] ns and state times "
            f"[{st_range[0]}, {st_range[1]}] ns do not overlap (different clocks?)",
            E.CLOCK_JUMP,
            rec.state[0].topic,
            st_range[0],
        )

    split = topic_map.split
    t_last = max(int(s.times_ns[-1]) for s in cs)
    if split is None:
        bounds = [(min(int(s.times_ns[0]) for s in cs), t_last + 1)]
    elif split.by_gap_s is not None:
        union = np.sort(np.concatenate([s.times_ns for s in cs]))
        bounds = split_by_gap(union, round(split.by_gap_s * NS))
    else:
        if rec.markers_ns is None or len(rec.markers_ns) == 0:
            raise fail(
                f"split topic {split.by_topic} has no messages",
                E.MISSING_TOPIC,
                split.by_topic,
                None,
            )
        bounds = split_by_markers(rec.markers_ns, t_last)

    max_gap = round(topic_map.max_gap_s * NS)
    episodes: list[AlignedEpisode] = []
    for seg, (lo, hi) in enumerate(bounds):
        seg_label = seg if len(bounds) > 1 else None
        for topic, times, gap_checked in timed:
            if not gap_checked:
                continue
            w = times[_window(times, lo, hi)]
            g = first_gap(w, max_gap)
            if g is not None:
                raise fail(
                    f"clock jump on topic {topic}: {(int(w[g]) - int(w[g - 1])) / NS:.3f} s between "
                    f"consecutive messages (max_gap_s={topic_map.max_gap_s})",
                    E.CLOCK_JUMP,
                    topic,
                    int(w[g]),
                    seg_label,
                )
        firsts, lasts = [], []
        for s in cs:
            w = s.times_ns[_window(s.times_ns, lo, hi)]
            if len(w) == 0:
                raise fail(
                    f"empty episode: topic {s.topic} has no messages in it",
                    E.EMPTY_EPISODE,
                    s.topic,
                    lo,
                    seg_label,
                )
            firsts.append(int(w[0]))
            lasts.append(int(w[-1]))
        t_start, t_end = max(firsts), min(lasts)
        grid = frame_grid(t_start, t_end, fps)
        if len(grid) < 2:
            raise fail(
                f"empty episode: command and state overlap for {(t_end - t_start) / NS:.3f} s, "
                f"less than two frames at {fps} fps",
                E.EMPTY_EPISODE,
                rec.command[0].topic,
                t_start,
                seg_label,
            )

        def group(series: list[TopicSeries], specs, default: str, grid=grid) -> np.ndarray:
            cols = [
                resample(s.times_ns, s.values, grid, sp.interpolation or default)
                for s, sp in zip(series, specs, strict=True)
            ]
            return np.concatenate(cols, axis=1).astype(np.float32)

        action = group(rec.command, topic_map.command, "hold")
        state = group(rec.state, topic_map.state, "linear")
        env = None
        if rec.environment_state:
            env = group(rec.environment_state, topic_map.environment_state, "linear")
        extras = {n: sample_and_hold(s.times_ns, s.values, grid) for n, s in rec.extras.items()}
        picks = {}
        for name, im in rec.images.items():
            idx = nearest_indices(im.times_ns, grid)
            far = np.abs(im.times_ns[idx] - grid) > max_gap
            if far.any():
                k = int(np.argmax(far))
                raise fail(
                    f"camera {name!r}: no image within max_gap_s={topic_map.max_gap_s} of frame {k}",
                    E.CLOCK_JUMP,
                    im.topic,
                    int(grid[k]),
                    seg_label,
                )
            picks[name] = idx
        episodes.append(
            AlignedEpisode(
                segment=seg,
                times_ns=grid,
                action=action,
                state=state,
                environment_state=env,
                extras=extras,
                image_picks=picks,
                action_names=_concat_names(rec.command),
                state_names=_concat_names(rec.state),
                env_names=_concat_names(rec.environment_state) if rec.environment_state else None,
                extra_names={n: topic_map.extras[n].names for n in rec.extras},
            )
        )
    return episodes
