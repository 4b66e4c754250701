"""Figures of the paper's Fig. 3/4 view: channels, the three cue profiles, the weight.

``plot_episode`` draws one episode: command (solid) and state (dashed) of every
paired channel as small multiples, then the frame weight built up from the unit
baseline by the three profiles as stacked areas (``gamma * C_r/2``,
``gamma * C_l/4``, ``gamma * C_e/4``) and the final weight ``w_t`` in red.
``plot_hybrid_timeline`` shows, per episode, which frames take command targets
in the Hybrid setting (red) and which keep state targets (gray).

All PNGs are written atomically (:mod:`csdw_core.io.atomic`). Matplotlib uses
the non-interactive Agg backend.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

from csdw_core.figures import serialised

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.colors import ListedColormap

from csdw_core.constants import EPISODE_INDEX, FRAME_INDEX
from csdw_core.errors import DatasetError
from csdw_core.io.atomic import atomic_path

PROFILE_COLORS = {"C_r": "#4c72b0", "C_l": "#dd8452", "C_e": "#55a868"}
"""Fill colours of the three profiles (delayed progress, sustained effort, effort changes)."""
WEIGHT_COLOR = "#d62728"


def _save(fig: plt.Figure, out_path: str | Path, overwrite: bool) -> Path:
    out_path = Path(out_path)
    try:
        with atomic_path(out_path, overwrite=overwrite) as tmp:
            fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)
    return out_path


@serialised
def plot_episode(
    command: np.ndarray,
    state: np.ndarray,
    names: Sequence[str],
    frame_scores_df: pd.DataFrame,
    out_path: str | Path,
    *,
    gamma: float = 1.0,
    title: str | None = None,
    fps: float | None = None,
    calibrated: bool = False,
    overwrite: bool = False,
) -> Path:
    """Draw one episode's channels, cue profiles and weight (paper Fig. 3/4) to a PNG.

    Args:
        command: ``(T, J)`` commands of the paired channels (raw or calibrated).
        state: ``(T, J)`` states of the same channels.
        names: ``(J,)`` channel names.
        frame_scores_df: ``T`` rows with ``C_r, C_l, C_e, weight`` (and optionally
            ``frame_index``), e.g. one episode's rows of ``weights.parquet``.
        out_path: the PNG to write (atomically).
        gamma: the weight scale used for ``weight`` (stacks are scaled by it).
        title: figure title.
        fps: when given, the x axis is in seconds, else in frames.
        calibrated: label the channel axes as calibrated [0, 1] values.
        overwrite: replace an existing PNG.
    """
    command = np.asarray(command, dtype=np.float64)
    state = np.asarray(state, dtype=np.float64)
    t, j = command.shape
    if state.shape != (t, j) or len(names) != j:
        raise DatasetError(
            f"command {command.shape}, state {state.shape} and {len(names)} names disagree",
            field="channels",
        )
    missing = [c for c in ("C_r", "C_l", "C_e", "weight") if c not in frame_scores_df]
    if missing:
        raise DatasetError(f"frame scores lack columns {missing}", field=missing[0])
    if len(frame_scores_df) != t:
        raise DatasetError(
            f"{len(frame_scores_df)} score rows for an episode of {t} frames", field=FRAME_INDEX
        )
    x = np.arange(t) / fps if fps else np.arange(t)
    ncols = 2 if j > 4 else 1
    nrows_ch = int(np.ceil(j / ncols))
    fig = plt.figure(figsize=(11 if ncols == 2 else 8, 1.4 * nrows_ch + 3.2))
    grid = fig.add_gridspec(nrows_ch + 2, ncols, hspace=0.55, wspace=0.18)
    for c in range(j):
        ax = fig.add_subplot(grid[c % nrows_ch, c // nrows_ch])
        ax.plot(x, command[:, c], color="black", lw=1.0, label="command")
        ax.plot(x, state[:, c], color="#1f77b4", lw=1.0, ls="--", label="state")
        ax.set_title(names[c], fontsize=8, loc="left", pad=2)
        ax.tick_params(labelsize=7)
        if calibrated:
            ax.set_ylim(-0.1, 1.1)
        if c == 0:
            ax.legend(fontsize=7, loc="best", ncol=2, frameon=False)
    ax_w = fig.add_subplot(grid[nrows_ch:, :])
    parts = [
        gamma * frame_scores_df["C_r"].to_numpy(dtype=float) / 2,
        gamma * frame_scores_df["C_l"].to_numpy(dtype=float) / 4,
        gamma * frame_scores_df["C_e"].to_numpy(dtype=float) / 4,
    ]
    labels = [
        "γ·C_r/2 (delayed progress)",
        "γ·C_l/4 (sustained effort)",
        "γ·C_e/4 (effort changes)",
    ]
    ax_w.stackplot(
        x,
        np.ones(t),
        *parts,
        colors=["#f2f2f2", *PROFILE_COLORS.values()],
        labels=["baseline 1", *labels],
        alpha=0.85,
    )
    weight = frame_scores_df["weight"].to_numpy(dtype=float)
    ax_w.plot(x, weight, color=WEIGHT_COLOR, lw=1.6, label="weight w_t")
    ax_w.set_ylim(0.9, max(1.0 + gamma, float(np.max(weight, initial=1.0))) + 0.1)
    ax_w.set_ylabel("w_t", fontsize=8)
    ax_w.set_xlabel("time [s]" if fps else "frame", fontsize=8)
    ax_w.tick_params(labelsize=7)
    ax_w.legend(fontsize=7, loc="upper left", ncol=3, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, out_path, overwrite)


@serialised
def plot_hybrid_timeline(
    frame_table: pd.DataFrame,
    out_path: str | Path,
    *,
    episodes: Sequence[int] | None = None,
    title: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Per episode, a strip of frames: red = command targets (Hybrid), gray = state targets.

    Args:
        frame_table: rows of ``weights.parquet`` (``episode_index``, ``frame_index``, ``hybrid``).
        out_path: the PNG to write (atomically).
        episodes: which episodes to draw (default: all in the table, at most 40).
        title: figure title.
        overwrite: replace an existing PNG.
    """
    missing = [c for c in (EPISODE_INDEX, FRAME_INDEX, "hybrid") if c not in frame_table]
    if missing:
        raise DatasetError(f"frame table lacks columns {missing}", field=missing[0])
    eps = list(episodes) if episodes is not None else sorted(frame_table[EPISODE_INDEX].unique())
    eps = eps[:40]
    if not eps:
        raise DatasetError("no episodes to draw", field=EPISODE_INDEX)
    groups = {int(k): g for k, g in frame_table.groupby(EPISODE_INDEX)}
    width = max(int(groups[e][FRAME_INDEX].max()) + 1 for e in eps if e in groups)
    grid = np.full((len(eps), width), np.nan)
    for row, e in enumerate(eps):
        if e not in groups:
            raise DatasetError(f"episode {e} is not in the table", episode=e, field=EPISODE_INDEX)
        g = groups[e]
        grid[row, g[FRAME_INDEX].to_numpy(dtype=int)] = g["hybrid"].to_numpy(dtype=float)
    fig, ax = plt.subplots(figsize=(10, 0.3 * len(eps) + 1.2))
    cmap = ListedColormap(["#b0b0b0", WEIGHT_COLOR]).with_extremes(bad="white")
    ax.imshow(
        np.ma.masked_invalid(grid), aspect="auto", cmap=cmap, vmin=0, vmax=1, interpolation="none"
    )
    ax.set_yticks(range(len(eps)), [str(e) for e in eps], fontsize=7)
    ax.set_ylabel("episode", fontsize=8)
    ax.set_xlabel("frame", fontsize=8)
    frac = float(frame_table["hybrid"].mean()) if len(frame_table) else 0.0
    ax.set_title(title or f"Hybrid targets: red = command ({frac:.0%} of frames), gray = state")
    return _save(fig, out_path, overwrite)
