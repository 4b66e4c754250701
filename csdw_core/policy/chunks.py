"""Action chunks and their per-target weights: the one rule both trainers use (paper eq. 7).

A chunk starting at frame position ``p`` (a row of the training set, or a global
frame ``index``) holds the targets of positions ``p, p+1, ..., p+H-1``. Targets
past the episode's last position ``e`` are padding: their position is clipped to
``e`` (the last frame repeats, as in LeRobot) and their weight is 0. Every other
target keeps the weight of its own frame ``q_bn = p_b + n``, so a frame has the
same weight in every chunk that contains it::

    p_b                       e_b
    |  q=p  p+1  p+2 ...  e   | e    e      <- clipped positions (H of them)
    |  w_p  w_p+1 ...     w_e | 0    0      <- target weights
                              ^ is_pad from here

Used by :class:`csdw_core.policy.data.TrainingSet` (rows) and by the LeRobot
sample weighter :class:`csdw_core.policy.lerobot_weighter.CsdwSampleWeighter`
(global frame indices).
"""

from __future__ import annotations

import numpy as np


def chunk_positions(
    start: np.ndarray, end: np.ndarray, chunk_size: int
) -> tuple[np.ndarray, np.ndarray]:
    """Clipped target positions ``q`` ``(B, H)`` and ``is_pad`` ``(B, H)``.

    Args:
        start: ``(B,)`` first position of each chunk.
        end: ``(B,)`` last position of each chunk's episode (``>= start``).
        chunk_size: ``H``.
    """
    start = np.asarray(start, dtype=np.int64).reshape(-1)
    end = np.asarray(end, dtype=np.int64).reshape(-1, 1)
    q = start[:, None] + np.arange(int(chunk_size), dtype=np.int64)[None, :]
    is_pad = q > end
    return np.minimum(q, end), is_pad


def chunk_weights(weight: np.ndarray, q: np.ndarray, is_pad: np.ndarray) -> np.ndarray:
    """Per-target weights ``(B, H)`` float32: ``weight[q]``, 0 where ``is_pad``.

    Args:
        weight: ``(N,)`` per-position frame weights ``w``.
        q: ``(B, H)`` clipped positions from :func:`chunk_positions`.
        is_pad: ``(B, H)`` padding mask (may include extra padding, e.g. a batch's own).
    """
    return np.where(is_pad, 0.0, np.asarray(weight)[q]).astype(np.float32)
