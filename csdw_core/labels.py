"""Targets of the four supervision settings (DESIGN 3.4).

* **Command**: the recorded commands ``U_t`` (the ``action`` vector).
* **State**: for arm channels, the paired measured state ``d_j`` frames later,
  ``S_{t+d_j}`` (``d_j`` = the channel's response time, clamped at the episode end),
  mapped into command units through the calibration; grippers, inactive channels
  and unpaired command coordinates keep their commands.
* **Hybrid**: Command targets for arm channels where the frame's score is at or
  above the threshold (a dataset percentile, default 60), State targets elsewhere.
* **CSDW**: Command targets; the loss of each target is scaled by its frame
  weight ``w_t`` (paper eq. 7, in the trainer), so it needs no array here.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from csdw_core.calibration_model import Calibration
from csdw_core.errors import DatasetError


@dataclass
class Targets:
    """Per-frame targets of one episode in the ``action`` space.

    Attributes:
        command: ``(T, D_u)`` float32 Command targets (= ``action``).
        state: ``(T, D_u)`` float32 State targets.
        hybrid: ``(T, D_u)`` float32 Hybrid targets.
        hybrid_mask: ``(T,)`` bool, True where Hybrid uses command targets.
    """

    command: np.ndarray
    state: np.ndarray
    hybrid: np.ndarray
    hybrid_mask: np.ndarray


def state_in_command_units(state_col: np.ndarray, ch) -> np.ndarray:
    """Map a raw ``(T,)`` state column into the paired command's units.

    ``s_cal = (S - lo_s)/(hi_s - lo_s)``, flipped (``1 - s_cal``) when the polarity
    is negative, then ``lo_u + s_cal * (hi_u - lo_u)``. With a shared range this is
    the identity.
    """
    s_cal = (state_col - ch.lo_state) / (ch.hi_state - ch.lo_state)
    if ch.polarity < 0:
        s_cal = 1.0 - s_cal
    return ch.lo_command + s_cal * (ch.hi_command - ch.lo_command)


def build_targets(
    command: np.ndarray,
    state: np.ndarray,
    command_index: Sequence[int],
    state_index: Sequence[int],
    is_gripper: Sequence[bool],
    calib: Calibration,
    score: np.ndarray,
    threshold: float,
    *,
    positive_only: bool = True,
    episode: int | None = None,
) -> Targets:
    """Command, State and Hybrid targets of one episode (DESIGN 3.4).

    Args:
        command: ``(T, D_u)`` full raw action vectors ``U``.
        state: ``(T, D_s)`` full raw measured states ``S``.
        command_index: ``(J,)`` action coordinate of each paired channel ``j``.
        state_index: ``(J,)`` state coordinate of each paired channel ``j``.
        is_gripper: ``(J,)`` gripper flags (grippers keep commands).
        calib: the calibration (channel ``j`` = ``calib.channels[j]``).
        score: ``(T,)`` frame scores.
        threshold: the Hybrid threshold (:func:`hybrid_threshold` of the training frames' scores,
            computed in bounded memory by :class:`csdw_core.io.weights_io.WeightsWriter`).
        positive_only: see :func:`hybrid_mask`.
        episode: episode index, for error messages.

    Returns:
        :class:`Targets`. Raises ``DatasetError`` for inconsistent shapes.
    """
    command = np.asarray(command, dtype=np.float64)
    state = np.asarray(state, dtype=np.float64)
    score = np.asarray(score, dtype=np.float64)
    if command.ndim != 2 or state.ndim != 2 or command.shape[0] != state.shape[0]:
        raise DatasetError(
            f"command {command.shape} and state {state.shape} must be (T, D) with the same T",
            episode=episode,
            field="action",
        )
    t_len, d_u = command.shape
    num_ch = len(calib.channels)
    if not (len(command_index) == len(state_index) == len(is_gripper) == num_ch):
        raise DatasetError(
            f"command_index/state_index/is_gripper must have {num_ch} entries (calibration "
            f"channels), got {len(command_index)}/{len(state_index)}/{len(is_gripper)}",
            episode=episode,
            field="channels",
        )
    if score.shape != (t_len,):
        raise DatasetError(
            f"score has shape {score.shape}, expected ({t_len},)", episode=episode, field="score"
        )
    for name, idx, dim in (
        ("command_index", command_index, d_u),
        ("state_index", state_index, state.shape[1]),
    ):
        bad = [i for i in idx if not 0 <= int(i) < dim]
        if bad:
            raise DatasetError(
                f"{name} {bad} out of range for {dim} coordinates", episode=episode, field=name
            )
    state_t = command.copy()
    frames = np.arange(t_len)
    for j, ch in enumerate(calib.channels):
        if is_gripper[j] or not ch.active:
            continue
        later = np.minimum(frames + ch.response_frames, t_len - 1)
        col = state[later, int(state_index[j])]
        state_t[:, int(command_index[j])] = state_in_command_units(col, ch)
    mask = hybrid_mask(score, threshold, positive_only=positive_only)
    hybrid = np.where(mask[:, None], command, state_t)
    return Targets(
        command=command.astype(np.float32),
        state=state_t.astype(np.float32),
        hybrid=hybrid.astype(np.float32),
        hybrid_mask=mask,
    )


# ---------------------------------------------------------------------------------------
# the Hybrid rule (DESIGN 3.4): its one owner


def hybrid_threshold(scores: Iterable[np.ndarray], percentile: float) -> float:
    """The Hybrid threshold: ``percentile`` (default 60) of all training-frame scores.

    Args:
        scores: per-episode ``(T,)`` score arrays.
        percentile: in [0, 100].
    """
    parts = [np.asarray(s, dtype=np.float64).ravel() for s in scores]
    allv = np.concatenate(parts) if parts else np.zeros(0)
    if allv.size == 0:
        return 0.0
    return float(np.percentile(allv, percentile))


def hybrid_mask(score: np.ndarray, threshold: float, *, positive_only: bool = True) -> np.ndarray:
    """``(T,)`` bool: frames that take command targets in the Hybrid setting.

    ``score >= threshold``; with ``positive_only`` (``CsdwConfig.hybrid_positive_only``,
    default) frames scoring exactly 0 keep State targets even when the threshold is 0,
    so a dataset where most frames score 0 does not turn Hybrid into Command.
    """
    score = np.asarray(score)
    mask = score >= threshold
    if positive_only:
        mask &= score > 0
    return mask
