"""Table 1 in the paper's layout, the paper's numbers beside ours, and weight localisation.

Pure functions over evaluation summaries and weight tables; figures via matplotlib.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from csdw_core.constants import TASK_STAGES
from csdw_core.evaluate import wilson_interval
from csdw_core.figures import serialised
from csdw_core.settings import get_setting, setting_names

PAPER_TRIALS = {"cable_insertion": 35, "connector_mating": 30, "package_transfer": 30}
"""Real-robot trials per setting in the paper's Table 1."""

PAPER_TABLE1 = {
    # setting -> task -> (first stage, final stage) success in %
    "state": {
        "cable_insertion": (77.1, 25.7),
        "connector_mating": (26.7, 0.0),
        "package_transfer": (96.7, 80.0),
    },
    "command": {
        "cable_insertion": (77.1, 60.0),
        "connector_mating": (36.7, 33.3),
        "package_transfer": (86.7, 80.0),
    },
    "hybrid": {
        "cable_insertion": (71.4, 71.4),
        "connector_mating": (36.7, 36.7),
        "package_transfer": (93.3, 76.7),
    },
    "csdw": {
        "cable_insertion": (94.3, 94.3),
        "connector_mating": (73.3, 73.3),
        "package_transfer": (100.0, 83.3),
    },
}
"""The paper's Table 1 (stage success rates, %)."""

TASK_TITLES = {
    "cable_insertion": "Cable insertion",
    "connector_mating": "Connector mating",
    "package_transfer": "Package transfer",
}
STAGE_TITLES = {
    "alignment": "Alignment",
    "full_insertion": "Full insertion",
    "pickup": "Pickup",
    "placement": "Placement",
}


@dataclass(frozen=True)
class Cell:
    """One stage's pooled success over every seed of one (task, setting)."""

    successes: int
    trials: int

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.trials)


def pool_trials(trials: pd.DataFrame) -> dict[tuple[str, str, str], Cell]:
    """Pool per-trial records into cells keyed by (task, setting, stage).

    ``trials`` has columns ``task``, ``setting``, ``seed`` (training seed) and
    one bool column per stage (reached or not); a stage missing for a task is
    ignored.
    """
    cells: dict[tuple[str, str, str], Cell] = {}
    for (task, setting), group in trials.groupby(["task", "setting"], sort=False):
        for stage in TASK_STAGES.get(task, ()):
            if stage in group:
                reached = group[stage].astype("boolean").fillna(False).astype(bool)
                cells[(task, setting, stage)] = Cell(int(reached.sum()), len(reached))
    return cells


def table1_frame(cells: Mapping[tuple[str, str, str], Cell], tasks: Sequence[str]) -> pd.DataFrame:
    """Long table: one row per (setting, task, stage) with ours, interval, paper."""
    rows = []
    for setting in setting_names():
        for task in tasks:
            for i, stage in enumerate(TASK_STAGES[task]):
                cell = cells.get((task, setting, stage))
                if cell is None:
                    continue
                lo, hi = cell.interval
                paper = PAPER_TABLE1.get(setting, {}).get(task)
                rows.append(
                    {
                        "setting": setting,
                        "task": task,
                        "stage": stage,
                        "successes": cell.successes,
                        "trials": cell.trials,
                        "rate": cell.rate,
                        "ci_low": lo,
                        "ci_high": hi,
                        "paper_rate": None if paper is None else paper[i] / 100.0,
                        "paper_trials": PAPER_TRIALS.get(task),
                    }
                )
    return pd.DataFrame(rows)


def _pct(x: float | None) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def table1_markdown(df: pd.DataFrame, tasks: Sequence[str], *, title: str = "") -> str:
    """Markdown in the paper's Table 1 layout: settings as rows, task stages as columns.

    Each of our cells reads ``rate [lo, hi]`` (95% Wilson); the header gives the
    trials per setting in parentheses, as in the paper. A second table holds the
    paper's published numbers for the same cells.
    """
    tasks = [t for t in tasks if t in set(df["task"])]
    header = ["Method"]
    sub = [""]
    for task in tasks:
        n = df.loc[df.task == task, "trials"].max()
        for stage in TASK_STAGES[task]:
            header.append(f"{TASK_TITLES[task]} ({n}): {STAGE_TITLES[stage]}")
            sub.append("---:")
    lines = []
    if title:
        lines += [f"### {title}", ""]
    lines += ["| " + " | ".join(header) + " |", "|---|" + "|".join(sub[1:]) + "|"]
    paper_lines = [
        "| "
        + " | ".join(
            ["Method"]
            + [
                f"{TASK_TITLES[t]} ({PAPER_TRIALS[t]}): {STAGE_TITLES[s]}"
                for t in tasks
                for s in TASK_STAGES[t]
            ]
        )
        + " |",
        "|---|" + "|".join(sub[1:]) + "|",
    ]
    for setting in setting_names():
        rows = df[df.setting == setting]
        if rows.empty:
            continue
        title = get_setting(setting).title
        ours, paper = [title], [title]
        for task in tasks:
            for stage in TASK_STAGES[task]:
                r = rows[(rows.task == task) & (rows.stage == stage)]
                if r.empty:
                    ours.append("")
                    paper.append("")
                    continue
                r = r.iloc[0]
                ours.append(f"{_pct(r.rate)} [{100 * r.ci_low:.0f}, {100 * r.ci_high:.0f}]")
                paper.append(_pct(r.paper_rate))
        lines.append("| " + " | ".join(ours) + " |")
        paper_lines.append("| " + " | ".join(paper) + " |")
    lines += [
        "",
        "Ours: stage success over all trials of every training seed, with 95% Wilson intervals; "
        "trials per setting in parentheses. Full insertion and placement are not conditioned on "
        "the earlier stage.",
        "",
        "Paper (real robot, one training run each):",
        "",
        *paper_lines,
    ]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------ localisation


def auroc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for ``positive`` labels (ties count 1/2).

    Mann-Whitney U over average ranks; NaN when either class is empty.
    """
    scores = np.asarray(scores, dtype=np.float64)
    positive = np.asarray(positive, dtype=bool)
    n_pos = int(positive.sum())
    n_neg = positive.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = pd.Series(scores).rank(method="average").to_numpy()
    u = ranks[positive].sum() - n_pos * (n_pos + 1) / 2
    return float(u / (n_pos * n_neg))


def weight_localisation(weight: np.ndarray, contact: np.ndarray) -> dict[str, float]:
    """How well frame weights find constrained-contact frames.

    Returns the AUROC of ``w_t`` for contact frames, the share of the total extra
    weight ``sum(w - 1)`` that falls in contact frames, and the share of frames
    that are contact (the share a uniform weighting would give).
    """
    weight = np.asarray(weight, dtype=np.float64)
    contact = np.asarray(contact, dtype=bool)
    extra = weight - 1.0
    total = float(extra.sum())
    return {
        "auroc": auroc(weight, contact),
        "extra_weight_share_in_contact": float(extra[contact].sum() / total)
        if total > 0
        else float("nan"),
        "contact_frame_share": float(contact.mean()) if contact.size else float("nan"),
        "frames": float(contact.size),
    }


# ----------------------------------------------------------------- figures


@serialised
def plot_gains(df: pd.DataFrame, tasks: Sequence[str], out: Path) -> Path:
    """Paper Fig. 5/8 view: Command-State differences per stage, and CSDW's final-stage gains."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from csdw_core.io.atomic import atomic_path

    tasks = [t for t in tasks if t in set(df["task"])]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    width = 0.38
    x = np.arange(len(tasks))
    for k, stage_idx in enumerate((0, 1)):
        diffs, paper = [], []
        for task in tasks:
            stage = TASK_STAGES[task][stage_idx]
            get = df.set_index(["setting", "task", "stage"])
            try:
                diffs.append(
                    100
                    * (
                        get.loc[("command", task, stage), "rate"]
                        - get.loc[("state", task, stage), "rate"]
                    )
                )
            except KeyError:
                diffs.append(np.nan)
            pc, ps = (
                PAPER_TABLE1["command"][task][stage_idx],
                PAPER_TABLE1["state"][task][stage_idx],
            )
            paper.append(pc - ps)
        label = "earlier stage" if stage_idx == 0 else "final stage"
        axes[0].bar(
            x + (k - 0.5) * width,
            diffs,
            width,
            label=f"ours, {label}",
            color=["#b9a6d9", "#5b3a8e"][k],
        )
        axes[0].scatter(
            x + (k - 0.5) * width,
            paper,
            marker="_",
            s=300,
            color="k",
            zorder=3,
            label="paper" if k else None,
        )
    axes[0].axhline(0, color="k", lw=0.6)
    axes[0].set_xticks(x, [TASK_TITLES[t] for t in tasks])
    axes[0].set_ylabel("Command - State (pp)")
    axes[0].legend(fontsize=8)
    axes[0].set_title("Task and phase dependence")
    gains_cmd, gains_best = [], []
    for task in tasks:
        final = TASK_STAGES[task][1]
        rates = {
            s: df[(df.setting == s) & (df.task == task) & (df.stage == final)]["rate"]
            for s in setting_names()
        }
        rates = {s: float(v.iloc[0]) for s, v in rates.items() if len(v)}
        if "csdw" in rates and "command" in rates:
            gains_cmd.append(100 * (rates["csdw"] - rates["command"]))
            best = max(v for s, v in rates.items() if s != "csdw")
            gains_best.append(100 * (rates["csdw"] - best))
        else:
            gains_cmd.append(np.nan)
            gains_best.append(np.nan)
    axes[1].bar(x - width / 2, gains_cmd, width, label="over Command", color="#d95f02")
    axes[1].bar(x + width / 2, gains_best, width, label="over best baseline", color="#7570b3")
    axes[1].axhline(0, color="k", lw=0.6)
    axes[1].set_xticks(x, [TASK_TITLES[t] for t in tasks])
    axes[1].set_ylabel("CSDW gain, final stage (pp)")
    axes[1].legend(fontsize=8)
    axes[1].set_title("CSDW gains")
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    return out


def localisation_markdown(localisations: Mapping[str, Mapping[str, float]]) -> str:
    """Markdown table: where each task's frame weights fall relative to constrained contact."""
    rows = [(t, v) for t, v in localisations.items() if v]
    if not rows:
        return ""
    lines = [
        "### Where the weights fall (simulator ground truth, never used for scoring)",
        "",
        "| Task | AUROC of w_t for constrained-contact frames | Share of extra weight in contact frames | Share of frames in contact |",
        "|---|---:|---:|---:|",
    ]
    for task, v in rows:
        lines.append(
            f"| {TASK_TITLES.get(task, task)} | {v['auroc']:.3f} | "
            f"{_pct(v['extra_weight_share_in_contact'])} | {_pct(v['contact_frame_share'])} |"
        )
    lines += [
        "",
        "A uniform weighting puts the share of frames in contact on contact frames; CSDW does "
        "better when the extra-weight share exceeds it and the AUROC exceeds 0.5.",
    ]
    return "\n".join(lines) + "\n"
