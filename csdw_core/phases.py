"""Where CSDW puts its emphasis, by ground-truth interaction phase (simulated data only).

For every phase of :data:`csdw_core.constants.PHASES` (free, grasping, holding,
constrained contact, released): the share of frames in it, the share of the
total extra weight ``sum(w_t - 1)`` that falls in it, the AUROC of ``w_t`` for
that phase against all others, and the same extra-weight share for each score
term (``C_r``, ``C_l``, ``C_e``, with their profile coefficients), so a user
sees what CSDW emphasises in each task. A uniform weighting puts on each phase
exactly its share of frames.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from csdw_core.constants import PHASES
from csdw_core.figures import serialised
from csdw_core.report import auroc

TERMS = ("C_r", "C_l", "C_e")
"""The score's profiles (DESIGN 3.3)."""


def phase_breakdown(
    weight: np.ndarray,
    phase: np.ndarray,
    terms: Mapping[str, np.ndarray] | None = None,
    coefficients: Mapping[str, float] | None = None,
) -> pd.DataFrame:
    """One row per phase: frames, frame share, extra-weight share, AUROC, per-term shares.

    Args:
        weight: ``(N,)`` frame weights ``w_t``.
        phase: ``(N,)`` ground-truth phase codes (indices into ``PHASES``).
        terms: ``(N,)`` profile values per term (``C_r``, ``C_l``, ``C_e``).
        coefficients: the score's profile weights (default 1/2, 1/4, 1/4): a term's
            contribution to the score is ``coefficient * C``.
    """
    weight = np.asarray(weight, dtype=np.float64)
    phase = np.asarray(phase).astype(np.int64)
    if weight.shape != phase.shape:
        raise ValueError(f"weight {weight.shape} and phase {phase.shape} differ")
    extra = weight - 1.0
    total = float(extra.sum())
    coefficients = dict(coefficients or {"C_r": 0.5, "C_l": 0.25, "C_e": 0.25})
    contrib = {
        k: coefficients.get(k, 0.0) * np.asarray(v, dtype=np.float64)
        for k, v in (terms or {}).items()
    }
    rows = []
    for code, name in enumerate(PHASES):
        mask = phase == code
        row = {
            "phase": name,
            "frames": int(mask.sum()),
            "frame_share": float(mask.mean()) if mask.size else float("nan"),
            "extra_weight_share": float(extra[mask].sum() / total) if total > 0 else float("nan"),
            "auroc": auroc(weight, mask),
        }
        for k, v in contrib.items():
            tot = float(v.sum())
            row[f"{k}_share"] = float(v[mask].sum() / tot) if tot > 0 else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


def breakdown_markdown(tables: Mapping[str, pd.DataFrame]) -> str:
    """Markdown: per task, each phase's share of frames and of the extra weight."""
    if not tables:
        return ""
    lines = [
        "### Where the extra weight goes, by ground-truth phase (simulator only)",
        "",
        "| Task | Phase | Share of frames | Share of extra weight | AUROC of w_t |",
        "|---|---|---:|---:|---:|",
    ]
    for task, df in tables.items():
        for r in df.itertuples():
            if r.frames == 0:
                continue
            lines.append(
                f"| {task} | {r.phase} | {100 * r.frame_share:.1f}% | "
                f"{100 * r.extra_weight_share:.1f}% | {r.auroc:.3f} |"
            )
    lines += [
        "",
        "A uniform weighting gives each phase its share of frames; a phase whose share of "
        "the extra weight is larger is emphasised by CSDW.",
    ]
    return "\n".join(lines) + "\n"


@serialised
def plot_phase_breakdown(tables: Mapping[str, pd.DataFrame], out: Path) -> Path:
    """Stacked bars per task: share of frames vs share of extra weight (and per term) by phase."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from csdw_core.io.atomic import atomic_path

    tasks = list(tables)
    cols: list[tuple[str, str, str]] = []  # (task, column, label)
    for task in tasks:
        cols.append((task, "frame_share", "frames"))
        cols.append((task, "extra_weight_share", "extra w"))
        cols += [(task, f"{k}_share", k) for k in TERMS if f"{k}_share" in tables[task]]
    colors = plt.get_cmap("tab10")
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(cols) + 2), 4.2))
    x = np.arange(len(cols))
    bottom = np.zeros(len(cols))
    for code, name in enumerate(PHASES):
        vals = np.array(
            [
                float(tables[t].set_index("phase").loc[name, c])
                if np.isfinite(tables[t].set_index("phase").loc[name, c])
                else 0.0
                for t, c, _ in cols
            ]
        )
        ax.bar(x, 100 * vals, bottom=100 * bottom, color=colors(code), label=name, width=0.8)
        bottom += vals
    ax.set_xticks(x, [lab for _, _, lab in cols], rotation=60, fontsize=8)
    starts = np.cumsum([0] + [sum(1 for t, _, _ in cols if t == task) for task in tasks])[:-1]
    for s, task in zip(starts, tasks, strict=True):
        ax.text(s - 0.4, 103, task.replace("_", " "), fontsize=8, ha="left")
    ax.set_ylim(0, 112)
    ax.set_ylabel("share (%)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0), title="phase")
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=120, metadata={"Software": "csdw"})
    plt.close(fig)
    return out


def coefficients_of(cfg) -> dict[str, float]:
    """The profile coefficients of a :class:`~csdw_core.config.CsdwConfig` by term."""
    weights: Sequence[float] = tuple(getattr(cfg, "profile_weights", (0.5, 0.25, 0.25)))
    return dict(zip(TERMS, (float(w) for w in weights), strict=False))
