"""Figures of the paper's Fig. 3/4 view: channels, the three cue profiles, the weight.

``plot_episode`` draws one episode: command (solid) and state (dashed) of every
paired channel (or those ``channels`` selects) as small multiples sharing a
y-scale per channel group, then the frame weight built up from the unit baseline
by the three profiles as stacked areas (``gamma * a_r * C_r`` etc., with the
coefficients of ``CsdwConfig.profile_weights``) and the final weight ``w_t`` in
red, and optionally a per-channel contribution strip
(:func:`channel_contributions`) showing which channel drives each bump.
``plot_hybrid_timeline`` shows, per episode, which frames take command targets
in the Hybrid setting (red) and which keep state targets (gray).

All PNGs are written atomically (:mod:`csdw_core.io.atomic`). Matplotlib uses
the non-interactive Agg backend.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

from csdw_core.figures import serialised

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.colors import ListedColormap

from csdw_core.channels import default_arm, default_is_gripper
from csdw_core.constants import EPISODE_INDEX, FRAME_INDEX
from csdw_core.errors import DatasetError
from csdw_core.io.atomic import atomic_path

if TYPE_CHECKING:
    from csdw_core.calibration_model import Calibration
    from csdw_core.config import CsdwConfig

PROFILE_COLORS = {"C_r": "#4c72b0", "C_l": "#dd8452", "C_e": "#55a868"}
"""Fill colours of the three profiles (delayed progress, sustained effort, effort changes)."""
WEIGHT_COLOR = "#d62728"


def _save(fig: plt.Figure, out_path: str | Path, overwrite: bool) -> Path:
    out_path = Path(out_path)
    try:
        with atomic_path(out_path, overwrite=overwrite) as tmp:
            fig.savefig(
                tmp, format="png", dpi=110, bbox_inches="tight", metadata={"Software": "csdw"}
            )
    finally:
        plt.close(fig)
    return out_path


def channel_contributions(
    command: np.ndarray, state: np.ndarray, calib: Calibration, cfg: CsdwConfig
) -> np.ndarray:
    """``(T, J)``: how much each channel alone would raise the frame score (before spreading).

    Channel ``j`` at frame ``t`` contributes ``a_r * clip(r_tj / s_r) + a_l * clip(E_tj / s_E)``
    (the coefficients ``cfg.profile_weights`` and the calibration's cue scales), 0 for
    inactive channels. With max pooling the frame score follows the largest of them, so
    the strip shows which channel drives each weight bump.

    Args:
        command, state: ``(T, J)`` raw paired commands and states.
    """
    from csdw_core.calibration_model import calibrated_streams
    from csdw_core.scoring import channel_scores_arrays

    arrays = calib.arrays()
    u, s = calibrated_streams(command, state, arrays)
    cs = channel_scores_arrays(u, s, arrays, cfg)
    sc = calib.cue_scales
    a_r, a_l, _ = cfg.profile_weights

    def scaled(x: np.ndarray, scale: float) -> np.ndarray:
        return np.clip(x / scale, 0.0, 1.0) if scale > 0 else np.zeros_like(x)

    out = a_r * scaled(cs.r, float(sc["r"])) + a_l * scaled(cs.E, float(sc["E"]))
    out[:, ~arrays.active] = 0.0
    return out


def select_channels(names: Sequence[str], patterns: Sequence[str] | None) -> list[int]:
    """Indices of the channels whose name matches any of ``patterns`` (``fnmatch``; all if None).

    Raises:
        DatasetError: a pattern matches no channel (the message lists the names).
    """
    if not patterns:
        return list(range(len(names)))
    keep = []
    for pat in patterns:
        hits = [i for i, n in enumerate(names) if fnmatch.fnmatchcase(n, pat)]
        if not hits:
            raise DatasetError(
                f"--channels {pat!r} matches no channel; channels: {list(names)}", field="channels"
            )
        keep.extend(hits)
    return sorted(set(keep))


def channel_groups(names: Sequence[str]) -> list[str]:
    """``(J,)`` group of each channel for shared y-scales: the arm and, for grippers, ``gripper``."""
    return [f"{default_arm(n)}/{'gripper' if default_is_gripper(n) else 'joint'}" for n in names]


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
    profile_weights: Sequence[float] | None = None,
    contributions: np.ndarray | None = None,
    channels: Sequence[str] | None = None,
) -> Path:
    """Draw one episode's channels, cue profiles and weight (paper Fig. 3/4) to a PNG.

    Channels are small multiples (up to 4 columns), command solid and state dashed,
    with one y-scale per channel group (arm; grippers apart). Below them, the weight
    built up from the unit baseline by the three profiles as stacked areas, and,
    when ``contributions`` is given, a per-channel strip of which channel drives
    each bump. Legends sit outside the data.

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
        profile_weights: coefficients of ``C_r, C_l, C_e`` (``CsdwConfig.profile_weights``;
            default: that field's default).
        contributions: ``(T, J)`` per-channel contributions
            (:func:`channel_contributions`), drawn as a strip.
        channels: ``fnmatch`` patterns of the channels to draw (default: all); the
            weight and the strip always cover every channel.
    """
    command = np.asarray(command, dtype=np.float64)
    state = np.asarray(state, dtype=np.float64)
    t, j = command.shape
    if state.shape != (t, j) or len(names) != j:
        raise DatasetError(
            f"command {command.shape}, state {state.shape} and {len(names)} names disagree",
            field="channels",
        )
    if contributions is not None and np.shape(contributions) != (t, j):
        raise DatasetError(
            f"contributions {np.shape(contributions)} do not match ({t}, {j})",
            field="contributions",
        )
    missing = [c for c in ("C_r", "C_l", "C_e", "weight") if c not in frame_scores_df]
    if missing:
        raise DatasetError(f"frame scores lack columns {missing}", field=missing[0])
    if len(frame_scores_df) != t:
        raise DatasetError(
            f"{len(frame_scores_df)} score rows for an episode of {t} frames", field=FRAME_INDEX
        )
    from csdw_core.config import CsdwConfig

    coef = tuple(profile_weights or CsdwConfig.model_fields["profile_weights"].default)
    shown = select_channels(names, channels)
    x = np.arange(t) / fps if fps else np.arange(t)
    n = len(shown)
    ncols = 1 if n <= 4 else 2 if n <= 12 else 3 if n <= 24 else 4
    nrows_ch = int(np.ceil(n / ncols))
    strip = contributions is not None
    heights = [1.0] * nrows_ch + [2.2] + ([max(1.2, 0.12 * j)] if strip else [])
    fig = plt.figure(
        figsize=(4.2 * ncols + 2.5, 1.25 * nrows_ch + 2.6 + (heights[-1] if strip else 0)),
        layout="constrained",
    )
    grid = fig.add_gridspec(len(heights), ncols, height_ratios=heights)
    groups = channel_groups(names)
    limits: dict[str, tuple[float, float]] = {}
    for c in shown:
        both = np.concatenate([command[:, c], state[:, c]])
        lo, hi = float(np.min(both, initial=0.0)), float(np.max(both, initial=0.0))
        g = limits.get(groups[c], (lo, hi))
        limits[groups[c]] = (min(g[0], lo), max(g[1], hi))
    axes = []
    for k, c in enumerate(shown):
        ax = fig.add_subplot(grid[k % nrows_ch, k // nrows_ch], sharex=axes[0] if axes else None)
        axes.append(ax)
        ax.plot(x, command[:, c], color="black", lw=1.0, label="command")
        ax.plot(x, state[:, c], color="#1f77b4", lw=1.0, ls="--", label="state")
        ax.set_title(names[c], fontsize=8, loc="left", pad=2)
        ax.tick_params(labelsize=7)
        lo, hi = (-0.05, 1.05) if calibrated else limits[groups[c]]
        pad = 0.05 * (hi - lo) or 0.05
        ax.set_ylim(lo - pad, hi + pad)
        if k % nrows_ch != nrows_ch - 1 and k != n - 1:
            ax.tick_params(labelbottom=False)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper right", fontsize=7, ncol=2, frameon=False)
    ax_w = fig.add_subplot(grid[nrows_ch, :], sharex=axes[0])
    parts = [
        gamma * coef[i] * frame_scores_df[col].to_numpy(dtype=float)
        for i, col in enumerate(("C_r", "C_l", "C_e"))
    ]
    what = ("delayed progress", "sustained effort", "effort changes")
    labels = [f"γ·{coef[i]:g}·{col} ({what[i]})" for i, col in enumerate(("C_r", "C_l", "C_e"))]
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
    ax_w.tick_params(labelsize=7)
    ax_w.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), frameon=False)
    bottom = ax_w
    if strip:
        ax_c = fig.add_subplot(grid[nrows_ch + 1, :], sharex=axes[0])
        extent = (float(x[0]), float(x[-1]) if t > 1 else float(x[0]) + 1, j - 0.5, -0.5)
        im = ax_c.imshow(
            np.asarray(contributions, dtype=float).T,
            aspect="auto",
            cmap="magma_r",
            vmin=0.0,
            vmax=max(coef[0] + coef[1], 1e-9),
            interpolation="nearest",
            extent=extent,
        )
        ax_c.set_yticks(range(j), list(names), fontsize=max(4, 8 - j // 8))
        ax_c.set_ylabel("channel", fontsize=8)
        ax_c.tick_params(labelsize=7)
        cb = fig.colorbar(im, ax=ax_c, location="right", pad=0.005, fraction=0.03)
        cb.set_label("contribution", fontsize=7)
        cb.ax.tick_params(labelsize=6)
        ax_w.tick_params(labelbottom=False)
        bottom = ax_c
    bottom.set_xlabel("time [s]" if fps else "frame", fontsize=8)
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
