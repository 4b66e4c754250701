"""Table 1 in the paper's layout, the paper's numbers beside ours, and weight localisation.

Pure functions over evaluation summaries and weight tables; figures via matplotlib.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from csdw_core.constants import TASK_STAGES
from csdw_core.errors import ConfigError
from csdw_core.figures import serialised
from csdw_core.settings import get_setting, setting_names
from csdw_core.stats import Estimate, hierarchical_bootstrap, holm, mcnemar_exact, paired_bootstrap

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


COMPARISONS: tuple[tuple[str, str], ...] = (
    ("csdw", "state"),
    ("csdw", "command"),
    ("csdw", "hybrid"),
    ("command", "state"),
)
"""Paired differences the report tests (the paper's questions): ``a - b``."""
ALPHA = 0.05
"""Family-wise error rate of the Holm-corrected paired tests."""


def _reached(group: pd.DataFrame, stage: str) -> np.ndarray:
    return group[stage].astype("boolean").fillna(False).to_numpy(dtype=bool)


def _outcomes(trials: pd.DataFrame, task: str, setting: str, stage: str) -> pd.DataFrame:
    """``train_seed, seed, ok`` of one cell, sorted (one row per trial)."""
    rows = trials[(trials.task == task) & (trials.setting == setting)]
    if rows.empty or stage not in rows:
        return pd.DataFrame(columns=["train_seed", "seed", "ok"])
    out = rows[["train_seed", "seed"]].assign(ok=_reached(rows, stage))
    return out.sort_values(["train_seed", "seed"]).reset_index(drop=True)


def cell_table(trials: pd.DataFrame, tasks: Sequence[str]) -> pd.DataFrame:
    """One row per (setting, task, stage): the mean over training seeds of the per-seed rates.

    ``trials`` has columns ``task``, ``setting``, ``train_seed``, ``seed`` (trial
    seed) and one bool column per stage. ``ci_low``/``ci_high`` are the 95%
    hierarchical bootstrap interval (seeds, then trials); ``seed_rates`` the
    per-seed rates; ``paper_rate`` the paper's number for the same cell.
    """
    rows = []
    for setting in setting_names():
        for task in tasks:
            for i, stage in enumerate(TASK_STAGES[task]):
                cell = _outcomes(trials, task, setting, stage)
                if cell.empty:
                    continue
                groups = [g.ok.to_numpy() for _, g in cell.groupby("train_seed", sort=True)]
                est = hierarchical_bootstrap(groups)
                paper = PAPER_TABLE1.get(setting, {}).get(task)
                rows.append(
                    {
                        "setting": setting,
                        "task": task,
                        "stage": stage,
                        "rate": est.value,
                        "ci_low": est.low,
                        "ci_high": est.high,
                        "seeds": len(groups),
                        "trials": len(cell),
                        "successes": int(cell.ok.sum()),
                        "seed_rates": [float(g.mean()) for g in groups],
                        "paper_rate": None if paper is None else paper[i] / 100.0,
                        "paper_trials": PAPER_TRIALS.get(task),
                    }
                )
    return pd.DataFrame(rows)


def paired_table(
    trials: pd.DataFrame,
    tasks: Sequence[str],
    comparisons: Sequence[tuple[str, str]] = COMPARISONS,
    alpha: float = ALPHA,
) -> pd.DataFrame:
    """Paired differences ``a - b`` per task stage on the trials both settings ran.

    Columns: ``task, stage, a, b, diff, ci_low, ci_high`` (95% hierarchical
    bootstrap of the paired difference), ``only_a, only_b`` (discordant trials),
    ``p`` (exact McNemar), ``p_holm`` (Holm over every row) and ``supported``
    (``p_holm < alpha``).
    """
    rows = []
    for task in tasks:
        for stage in TASK_STAGES[task]:
            for a, b in comparisons:
                oa, ob = _outcomes(trials, task, a, stage), _outcomes(trials, task, b, stage)
                if oa.empty or ob.empty:
                    continue
                both = oa.merge(ob, on=["train_seed", "seed"], suffixes=("_a", "_b"))
                if both.empty:
                    continue
                ga = [g.ok_a.to_numpy() for _, g in both.groupby("train_seed", sort=True)]
                gb = [g.ok_b.to_numpy() for _, g in both.groupby("train_seed", sort=True)]
                est = paired_bootstrap(ga, gb)
                only_a, only_b, pval = mcnemar_exact(both.ok_a, both.ok_b)
                rows.append(
                    {
                        "task": task,
                        "stage": stage,
                        "a": a,
                        "b": b,
                        "diff": est.value,
                        "ci_low": est.low,
                        "ci_high": est.high,
                        "pairs": len(both),
                        "only_a": only_a,
                        "only_b": only_b,
                        "p": pval,
                    }
                )
    df = pd.DataFrame(rows)
    if df.empty:
        return df.assign(p_holm=[], supported=[])
    df["p_holm"] = holm(df["p"].to_numpy())
    df["supported"] = df["p_holm"] < alpha
    return df


def overlap_table(cells: pd.DataFrame) -> pd.DataFrame:
    """Every pair of settings per task stage, and whether their cell intervals overlap."""
    rows = []
    for (task, stage), group in cells.groupby(["task", "stage"], sort=False):
        recs = group.to_dict("records")
        for i, x in enumerate(recs):
            for y in recs[i + 1 :]:
                ex = Estimate(x["rate"], x["ci_low"], x["ci_high"])
                ey = Estimate(y["rate"], y["ci_low"], y["ci_high"])
                rows.append(
                    {
                        "task": task,
                        "stage": stage,
                        "a": x["setting"],
                        "b": y["setting"],
                        "overlap": ex.overlaps(ey),
                    }
                )
    return pd.DataFrame(rows, columns=["task", "stage", "a", "b", "overlap"])


def _pct(x: float | None) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def _title(setting: str) -> str:
    try:
        return get_setting(setting).title
    except ConfigError:
        return setting


def _cell_name(task: str, stage: str) -> str:
    return f"{TASK_TITLES.get(task, task)} {STAGE_TITLES.get(stage, stage).lower()}"


def table1_markdown(
    cells: pd.DataFrame, paired: pd.DataFrame, tasks: Sequence[str], *, title: str = ""
) -> str:
    """Markdown in the paper's Table 1 layout, the paired-difference table and what they show.

    Every claim (which intervals overlap, which differences are supported, which
    of the paper's signs hold) is computed from ``cells`` and ``paired``.
    """
    tasks = [t for t in tasks if t in set(cells["task"])]
    header, sub = ["Method"], [""]
    for task in tasks:
        n = cells.loc[cells.task == task, "trials"].max()
        s = cells.loc[cells.task == task, "seeds"].max()
        for stage in TASK_STAGES[task]:
            header.append(f"{TASK_TITLES[task]} ({s}x{n // max(s, 1)}): {STAGE_TITLES[stage]}")
            sub.append("---:")
    lines = [f"### {title}", ""] if title else []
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
        rows = cells[cells.setting == setting]
        if rows.empty:
            continue
        ours, paper = [_title(setting)], [_title(setting)]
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
    seeds = int(cells["seeds"].max())
    lines += [
        "",
        f"Ours: stage success, mean over {seeds} training seed{'s' if seeds != 1 else ''} of the "
        "per-seed rates, with 95% hierarchical bootstrap intervals (seeds, then trials); "
        "seeds x trials per seed in parentheses, the same trial seeds for every setting. "
        "Full insertion and placement are not conditioned on the earlier stage.",
        "",
    ]
    lines += _overlap_lines(overlap_table(cells))
    lines += ["", *_competence_lines(cells, tasks)]
    if not paired.empty:
        lines += ["", *_paired_lines(paired)]
        lines += ["", *_paper_pattern_lines(paired)]
    lines += [
        "",
        "Paper (real robot; its Table 1 reports one rate per cell, without intervals):",
        "",
        *paper_lines,
    ]
    return "\n".join(lines) + "\n"


def _competence_lines(cells: pd.DataFrame, tasks: Sequence[str]) -> list[str]:
    """The learned Command policy against the paper's Command row, cell by cell.

    Table 1 can only measure supervision with policies that work: the Command row of
    the paper (its operator's commands replayed through a learned policy) is the bar.
    """
    rows = cells[cells.setting == "command"]
    if rows.empty:
        return []
    parts = []
    for task in tasks:
        for stage in TASK_STAGES[task]:
            r = rows[(rows.task == task) & (rows.stage == stage)]
            if r.empty or pd.isna(r.iloc[0].paper_rate):
                continue
            r = r.iloc[0]
            if r.rate >= r.paper_rate:
                verdict = "at or above"
            elif r.ci_high >= r.paper_rate:
                verdict = "below, the paper's rate inside our interval"
            else:
                verdict = "below, the paper's rate above our interval"
            parts.append(
                f"{_cell_name(task, stage)} {_pct(r.rate)} vs {_pct(r.paper_rate)}: {verdict}"
            )
    if not parts:
        return []
    return ["Command policy against the paper's Command row: " + "; ".join(parts) + "."]


def _overlap_lines(overlaps: pd.DataFrame) -> list[str]:
    apart = overlaps[~overlaps.overlap]
    if apart.empty:
        return ["Every pair of intervals in the same column overlaps."]
    pairs = [
        f"{_title(r.a)} vs {_title(r.b)} ({_cell_name(r.task, r.stage)})"
        for r in apart.itertuples()
    ]
    return [
        f"Intervals that do not overlap ({len(pairs)} of {len(overlaps)} pairs): "
        + "; ".join(pairs)
        + "."
    ]


def _paired_lines(paired: pd.DataFrame) -> list[str]:
    lines = [
        f"Paired differences (a - b, percentage points; exact McNemar on the discordant "
        f"trials, Holm-corrected over all {len(paired)} rows; supported: p_Holm < {ALPHA}):",
        "",
        "| Cell | a - b | difference [95% CI] | only a / only b | p | p_Holm | supported |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for r in paired.itertuples():
        lines.append(
            f"| {_cell_name(r.task, r.stage)} | {_title(r.a)} - {_title(r.b)} | "
            f"{100 * r.diff:+.1f} [{100 * r.ci_low:+.0f}, {100 * r.ci_high:+.0f}] | "
            f"{r.only_a} / {r.only_b} | {r.p:.3g} | {r.p_holm:.3g} | "
            f"{'yes' if r.supported else 'no'} |"
        )
    sup = paired[paired.supported]
    lines += [""]
    if sup.empty:
        lines.append("No paired difference is supported after Holm correction.")
    else:
        lines.append(
            f"Supported differences ({len(sup)} of {len(paired)}): "
            + "; ".join(
                f"{_title(r.a)} {'>' if r.diff > 0 else '<'} {_title(r.b)} "
                f"({_cell_name(r.task, r.stage)}, {100 * r.diff:+.1f} pp)"
                for r in sup.itertuples()
            )
            + "."
        )
    return lines


def _paper_pattern_lines(paired: pd.DataFrame) -> list[str]:
    """For each tested final-stage difference: the paper's sign, ours, and whether it is shown."""
    lines = ["Against the paper's pattern (final stage of each task):", ""]
    for r in paired.itertuples():
        if r.stage != TASK_STAGES[r.task][-1]:
            continue
        pa, pb = PAPER_TABLE1.get(r.a, {}).get(r.task), PAPER_TABLE1.get(r.b, {}).get(r.task)
        if pa is None or pb is None:
            continue
        paper_diff = pa[-1] - pb[-1]
        same_sign = np.sign(paper_diff) == np.sign(r.diff)
        if paper_diff == 0:
            verdict = "the paper shows no difference"
        elif same_sign and r.supported:
            verdict = "same direction, supported here"
        elif same_sign:
            verdict = "same direction, not supported here (could be chance)"
        elif r.supported:
            verdict = "opposite direction, supported here"
        else:
            verdict = "not reproduced (opposite or zero direction, not supported)"
        lines.append(
            f"- {TASK_TITLES.get(r.task, r.task)}, {_title(r.a)} - {_title(r.b)}: paper "
            f"{paper_diff:+.1f} pp, ours {100 * r.diff:+.1f} pp: {verdict}."
        )
    return lines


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


def _save(fig, out: Path) -> Path:
    import matplotlib.pyplot as plt

    from csdw_core.io.atomic import atomic_path

    out = Path(out)
    with atomic_path(out, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=120, metadata={"Software": "csdw"})
    plt.close(fig)
    return out


def _diff_bars(ax, paired: pd.DataFrame, tasks, pairs, stage_pos, colors) -> None:
    """Grouped bars of paired differences with their 95% intervals; a dot marks each value
    so that a zero difference stays visible."""
    x = np.arange(len(tasks))
    width = 0.8 / len(pairs)
    for k, (a, b) in enumerate(pairs):
        vals, lo, hi = [], [], []
        for task in tasks:
            stage = TASK_STAGES[task][stage_pos]
            r = paired[
                (paired.task == task) & (paired.stage == stage) & (paired.a == a) & (paired.b == b)
            ]
            if r.empty:
                vals.append(np.nan)
                lo.append(np.nan)
                hi.append(np.nan)
            else:
                vals.append(100 * r.iloc[0]["diff"])
                lo.append(100 * r.iloc[0]["ci_low"])
                hi.append(100 * r.iloc[0]["ci_high"])
        v = np.array(vals)
        err = np.array([v - np.array(lo), np.array(hi) - v])
        pos = x + (k - (len(pairs) - 1) / 2) * width
        ax.bar(pos, v, width * 0.9, color=colors[k], alpha=0.85, label=f"{_title(a)} - {_title(b)}")
        ax.errorbar(pos, v, yerr=err, fmt="o", color="k", ms=3, capsize=3, lw=1)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xticks(x, [TASK_TITLES.get(t, t) for t in tasks])


@serialised
def plot_gains(paired: pd.DataFrame, tasks: Sequence[str], out: Path) -> Path:
    """Paper Fig. 5/8 view with intervals: Command - State per stage, and CSDW's final-stage gains."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in tasks if not paired.empty and t in set(paired["task"])]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    x = np.arange(len(tasks))
    for k, stage_pos in enumerate((0, -1)):
        sub = paired[paired.stage.isin([TASK_STAGES[t][stage_pos] for t in tasks])]
        shift = (k - 0.5) * 0.4
        vals, lo, hi = [], [], []
        for task in tasks:
            r = sub[(sub.task == task) & (sub.a == "command") & (sub.b == "state")]
            r = r[r.stage == TASK_STAGES[task][stage_pos]]
            ok = not r.empty
            vals.append(100 * r.iloc[0]["diff"] if ok else np.nan)
            lo.append(100 * r.iloc[0]["ci_low"] if ok else np.nan)
            hi.append(100 * r.iloc[0]["ci_high"] if ok else np.nan)
        v = np.array(vals)
        label = "earlier stage" if k == 0 else "final stage"
        axes[0].bar(x + shift, v, 0.36, color=["#b9a6d9", "#5b3a8e"][k], label=f"ours, {label}")
        axes[0].errorbar(
            x + shift,
            v,
            yerr=[v - np.array(lo), np.array(hi) - v],
            fmt="o",
            color="k",
            ms=3,
            capsize=3,
            lw=1,
        )
        paper = [
            PAPER_TABLE1["command"][t][stage_pos] - PAPER_TABLE1["state"][t][stage_pos]
            if t in PAPER_TABLE1["command"]
            else np.nan
            for t in tasks
        ]
        axes[0].scatter(
            x + shift,
            paper,
            marker="_",
            s=400,
            color="#d62728",
            zorder=3,
            label="paper" if k else None,
        )
    axes[0].axhline(0, color="k", lw=0.6)
    axes[0].set_xticks(x, [TASK_TITLES.get(t, t) for t in tasks])
    axes[0].set_ylabel("Command - State (pp), 95% CI")
    axes[0].set_title("Task and phase dependence")
    axes[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    _diff_bars(
        axes[1],
        paired,
        tasks,
        [("csdw", "state"), ("csdw", "command"), ("csdw", "hybrid")],
        -1,
        ["#1b9e77", "#d95f02", "#7570b3"],
    )
    axes[1].set_ylabel("CSDW gain, final stage (pp), 95% CI")
    axes[1].set_title("CSDW gains (paired trials)")
    axes[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return _save(fig, out)


@serialised
def plot_seed_rates(cells: pd.DataFrame, tasks: Sequence[str], out: Path) -> Path:
    """Strip plot: each training seed's rate per cell, with the cell's mean and interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in tasks if t in set(cells["task"])]
    columns = [(t, s) for t in tasks for s in TASK_STAGES[t]]
    settings = [s for s in setting_names() if s in set(cells["setting"])]
    fig, axes = plt.subplots(1, len(columns), figsize=(2.4 * len(columns) + 1, 3.6), squeeze=False)
    for ax, (task, stage) in zip(axes[0], columns, strict=True):
        for i, setting in enumerate(settings):
            r = cells[(cells.task == task) & (cells.stage == stage) & (cells.setting == setting)]
            if r.empty:
                continue
            r = r.iloc[0]
            rates = 100 * np.asarray(r.seed_rates, dtype=float)
            jitter = np.linspace(-0.12, 0.12, len(rates)) if len(rates) > 1 else [0.0]
            ax.scatter(i + np.asarray(jitter), rates, s=14, color="#555555", zorder=3)
            ax.errorbar(
                [i],
                [100 * r.rate],
                yerr=[[100 * (r.rate - r.ci_low)], [100 * (r.ci_high - r.rate)]],
                fmt="D",
                color="#d95f02",
                ms=5,
                capsize=4,
            )
        ax.set_xticks(range(len(settings)), [_title(s) for s in settings], rotation=45, fontsize=8)
        ax.set_ylim(-5, 105)
        ax.set_title(_cell_name(task, stage), fontsize=9)
    axes[0][0].set_ylabel("success (%): seeds (dots), mean and 95% CI")
    fig.tight_layout()
    return _save(fig, out)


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


# ------------------------------------------------------- any source: data, weights, training

OFFLINE_SUBSET_TITLES = {
    "all": "all frames",
    "high_weight": "high-weight frames (top decile of w_t)",
    "contact": "contact-like frames (Hybrid mask on)",
}
"""Frame subsets of the offline evaluation, as the report names them."""
SETTING_COLORS = {"state": "#7f7f7f", "command": "#1f77b4", "hybrid": "#9467bd", "csdw": "#d62728"}
"""One colour per setting in every figure (others cycle through matplotlib's)."""


def _setting_color(setting: str, k: int) -> str:
    import matplotlib

    cycle = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    return SETTING_COLORS.get(setting, cycle[k % len(cycle)])


def weighted_mean_bootstrap(
    groups: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    n_boot: int = 2000,
    level: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """Mean over seeds of per-seed weighted means, with a seeds-then-units bootstrap interval.

    Args:
        groups: per training seed, ``(values (n_s,), weights (n_s,))`` of its units (e.g. the
            mean error of each held-out episode and its number of chunk targets). Units with a
            NaN value or zero weight are dropped; a seed with none left is dropped.
        n_boot: resamples.
        level: coverage of the percentile interval.
        seed: RNG seed (intervals are reproducible).

    Returns:
        NaN everywhere when no unit is left; a zero-width interval when only one unit is.
    """
    kept = []
    for values, weights in groups:
        v, w = np.asarray(values, dtype=np.float64), np.asarray(weights, dtype=np.float64)
        ok = np.isfinite(v) & (w > 0)
        if ok.any():
            kept.append((v[ok], w[ok]))
    if not kept:
        return Estimate(float("nan"), float("nan"), float("nan"))
    point = float(np.mean([np.average(v, weights=w) for v, w in kept]))
    rng = np.random.default_rng(seed)
    per_seed = np.empty((len(kept), n_boot))
    for s, (v, w) in enumerate(kept):
        idx = rng.integers(0, v.size, size=(n_boot, v.size))
        per_seed[s] = (v[idx] * w[idx]).sum(axis=1) / w[idx].sum(axis=1)
    pick = rng.integers(0, len(kept), size=(n_boot, len(kept)))
    means = per_seed[pick, np.arange(n_boot)[:, None]].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return Estimate(point, float(min(lo, point)), float(max(hi, point)))


def calibration_markdown(calibration: Mapping) -> str:
    """Markdown table of a ``calibration.json`` (its dict): one row per channel.

    Ranges per stream, polarity, response time (frames and seconds), noise floor, and
    whether the channel is active (contributes to the weight) or why not.
    """
    ch = calibration.get("channels", [])
    lines = [
        "### Calibration (per channel)",
        "",
        f"{len(ch)} paired channels, fps {calibration.get('fps', float('nan')):g}, median response "
        f"k_bar = {calibration.get('k_bar')} frames, calibrated on "
        f"{len(calibration.get('episodes', []))} episodes.",
        "",
        "| Channel | Gripper | Command range | State range | Polarity | Response (frames / s) "
        "| Response corr. | Noise floor | Active |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for c in ch:
        active = "yes" if c["active"] else f"no: {c.get('inactive_reason') or 'inactive'}"
        lines.append(
            f"| {c['name']} | {'yes' if c['gripper'] else 'no'} | "
            f"[{c['lo_command']:.4g}, {c['hi_command']:.4g}] | "
            f"[{c['lo_state']:.4g}, {c['hi_state']:.4g}] | {c['polarity']:+d} | "
            f"{c['response_frames']} / {c['response_s']:.3f} | {c['response_corr']:.3f} | "
            f"{c['noise_floor']:.3g} | {active} |"
        )
    return "\n".join(lines) + "\n"


def weight_stats(frame: pd.DataFrame) -> dict[str, float]:
    """Distribution of the frame weights ``w_t`` and the Hybrid fraction of a weights table."""
    w = frame["weight"].to_numpy(dtype=np.float64)
    if w.size == 0:
        raise ConfigError("the weights table holds no frames", field="weight")
    q = np.percentile(w, [50, 90, 99])
    return {
        "frames": float(w.size),
        "episodes": float(frame["episode_index"].nunique()),
        "mean": float(w.mean()),
        "std": float(w.std()),
        "p50": float(q[0]),
        "p90": float(q[1]),
        "p99": float(q[2]),
        "max": float(w.max()),
        "frac_gt_1_2": float((w > 1.2).mean()),
        "hybrid_fraction": float(frame["hybrid"].to_numpy(dtype=bool).mean()),
        **{f"term_mean_{t}": float(frame[t].mean()) for t in ("C_r", "C_l", "C_e")},
    }


def weights_markdown(stats: Mapping[str, float], threshold: float | None = None) -> str:
    """Markdown summary of :func:`weight_stats`."""
    thr = "" if threshold is None else f" (Hybrid threshold on the score: {threshold:.3f})"
    return (
        "### Weight distribution and Hybrid fraction\n\n"
        "| Frames | Episodes | mean w_t | std | median | P90 | P99 | max | w_t > 1.2 | "
        "Hybrid fraction | mean C_r | mean C_l | mean C_e |\n"
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
        f"| {int(stats['frames'])} | {int(stats['episodes'])} | {stats['mean']:.3f} | "
        f"{stats['std']:.3f} | {stats['p50']:.3f} | {stats['p90']:.3f} | {stats['p99']:.3f} | "
        f"{stats['max']:.3f} | {_pct(stats['frac_gt_1_2'])} | {_pct(stats['hybrid_fraction'])} | "
        f"{stats['term_mean_C_r']:.3f} | {stats['term_mean_C_l']:.3f} | "
        f"{stats['term_mean_C_e']:.3f} |\n\n"
        f"Hybrid fraction: frames whose Hybrid target is the command{thr}.\n"
    )


@serialised
def plot_weight_histogram(frame: pd.DataFrame, out: Path, *, title: str = "") -> Path:
    """Histogram of ``w_t`` (log counts, so the mass at 1 does not hide the tail), P90 marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = frame["weight"].to_numpy(dtype=np.float64)
    hyb = frame["hybrid"].to_numpy(dtype=bool)
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    lo, hi = float(w.min()), float(w.max())
    bins = np.linspace(lo, hi if hi > lo else lo + 1e-6, 41)
    ax.hist(
        [w[~hyb], w[hyb]],
        bins=bins,
        stacked=True,
        color=["#b0b0b0", "#d62728"],
        label=["Hybrid: state target", "Hybrid: command target"],
    )
    p90 = float(np.percentile(w, 90))
    ax.axvline(p90, color="k", ls="--", lw=1, label=f"P90 = {p90:.3f} (high-weight cut)")
    ax.set_yscale("log")
    ax.set_xlabel("frame weight w_t")
    ax.set_ylabel("frames (log scale)")
    ax.set_title(title or f"Weight distribution ({w.size} frames)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, out)


@serialised
def plot_weight_terms(
    frame: pd.DataFrame,
    out: Path,
    *,
    episodes: Sequence[int],
    profile_weights: Sequence[float],
    gamma: float,
    title: str = "",
) -> Path:
    """Per episode: the score's terms ``a_r C_r``, ``a_l C_l``, ``a_e C_e`` stacked, the
    clipped score (right axis: ``w_t = 1 + gamma * score``) and the Hybrid frames shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    eps = list(episodes)
    if not eps:
        raise ConfigError("no episode to draw", field="episodes")
    groups = {int(k): g.sort_values("frame_index") for k, g in frame.groupby("episode_index")}
    colors = {"C_r": "#4c72b0", "C_l": "#dd8452", "C_e": "#55a868"}
    fig, axes = plt.subplots(len(eps), 1, figsize=(9, 2.1 * len(eps) + 0.6), squeeze=False)
    for ax, ep in zip(axes[:, 0], eps, strict=True):
        if ep not in groups:
            raise ConfigError(f"episode {ep} is not in the weights table", field="episode_index")
        g = groups[ep]
        t = g["frame_index"].to_numpy()
        parts = [
            a * g[c].to_numpy(dtype=np.float64)
            for a, c in zip(profile_weights, colors, strict=True)
        ]
        hyb = g["hybrid"].to_numpy(dtype=bool)
        ax.fill_between(t, 0, 1.05, where=hyb, color="#f2b8b8", step="mid", lw=0)
        ax.stackplot(
            t, *parts, colors=list(colors.values()), alpha=0.85, step=None, edgecolor="none"
        )
        ax.plot(t, g["score"].to_numpy(), color="k", lw=1)
        ax.set_ylim(0, 1.05)
        ax.set_xlim(t.min(), t.max() if t.max() > t.min() else t.min() + 1)
        ax.set_ylabel(f"episode {ep}\nscore", fontsize=8)
        right = ax.secondary_yaxis(
            "right", functions=(lambda s: 1 + gamma * s, lambda w: (w - 1) / max(gamma, 1e-12))
        )
        right.set_ylabel("w_t", fontsize=8)
    axes[-1, 0].set_xlabel("frame")
    a_r, a_l, a_e = profile_weights
    handles = [
        Patch(color=colors["C_r"], label=f"{a_r:g} C_r (delayed progress)"),
        Patch(color=colors["C_l"], label=f"{a_l:g} C_l (sustained effort)"),
        Patch(color=colors["C_e"], label=f"{a_e:g} C_e (effort changes)"),
        plt.Line2D([], [], color="k", lw=1, label="score = clip(sum, 0, 1)"),
        Patch(color="#f2b8b8", label="Hybrid: command target"),
    ]
    top = 1 - 0.75 / (2.1 * len(eps) + 0.6)
    fig.suptitle(title or "Per-episode weight and its terms", fontsize=10, y=0.998)
    fig.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, top + 0.5 * (1 - top)),
        ncol=3,
        fontsize=7,
        frameon=False,
    )
    fig.tight_layout(rect=(0, 0, 1, top - 0.02))
    return _save(fig, out)


def training_curves(histories: Sequence[tuple[str, int, Path]]) -> pd.DataFrame:
    """``setting, train_seed, step, loss`` of every run's ``losses.csv`` (validated)."""
    frames = []
    for setting, seed, path in histories:
        path = Path(path)
        try:
            df = pd.read_csv(path, usecols=["step", "loss"])
        except (OSError, ValueError, pd.errors.ParserError) as exc:
            raise ConfigError(f"cannot read the loss curve: {exc}", file=path) from exc
        if not np.isfinite(df["loss"].to_numpy(dtype=np.float64)).all():
            raise ConfigError("non-finite training loss", file=path, field="loss")
        frames.append(df.assign(setting=setting, train_seed=int(seed)))
    if not frames:
        return pd.DataFrame(columns=["step", "loss", "setting", "train_seed"])
    return pd.concat(frames, ignore_index=True)


def training_markdown(curves: pd.DataFrame) -> str:
    """Final loss per run (mean of the last 10% of logged steps)."""
    if curves.empty:
        return ""
    lines = [
        "### Training (eq. 7 loss per setting)",
        "",
        "| Setting | Seed | Steps | Final loss (mean of last 10% of logged steps) |",
        "|---|---:|---:|---:|",
    ]
    for (setting, seed), g in curves.groupby(["setting", "train_seed"], sort=False):
        g = g.sort_values("step")
        tail = g["loss"].to_numpy()[-max(1, len(g) // 10) :]
        lines.append(f"| {_title(setting)} | {seed} | {int(g['step'].max())} | {tail.mean():.4g} |")
    lines += [
        "",
        "Losses of different settings are not comparable as model quality: each setting "
        "fits its own targets (and CSDW its weights); compare settings by the evaluation.",
    ]
    return "\n".join(lines) + "\n"


@serialised
def plot_training_curves(curves: pd.DataFrame, out: Path, *, title: str = "") -> Path:
    """Loss against step, one colour per setting, one line per training seed (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    settings = list(dict.fromkeys(curves["setting"]))
    for k, setting in enumerate(settings):
        color = _setting_color(setting, k)
        for i, (_, g) in enumerate(curves[curves.setting == setting].groupby("train_seed")):
            g = g.sort_values("step")
            ax.plot(
                g["step"],
                g["loss"],
                color=color,
                lw=1.2,
                marker="o" if len(g) < 3 else None,
                ms=3,
                label=_title(setting) if i == 0 else None,
            )
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("training loss (eq. 7)")
    ax.set_title(title or "Training curves (one line per seed)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, out)


def offline_table(errors: pd.DataFrame) -> pd.DataFrame:
    """Per setting, target and subset: the held-out action error with its 95% interval.

    ``errors`` has columns ``setting, train_seed, episode_index, target, subset, mse,
    targets`` (the ``errors.parquet`` of every ``offline_eval`` run). ``mse`` here is the
    mean over training seeds of each seed's error pooled over its chunk targets;
    ``ci_low``/``ci_high`` a bootstrap over seeds, then held-out episodes.
    """
    rows = []
    settings = [s for s in setting_names() if s in set(errors["setting"])]
    settings += [s for s in dict.fromkeys(errors["setting"]) if s not in settings]
    for setting in settings:
        for target in ("command", "state"):
            for subset in OFFLINE_SUBSET_TITLES:
                sel = errors[
                    (errors.setting == setting)
                    & (errors.target == target)
                    & (errors.subset == subset)
                ]
                if sel.empty:
                    continue
                groups = [
                    (g["mse"].to_numpy(), g["targets"].to_numpy())
                    for _, g in sel.groupby("train_seed", sort=True)
                ]
                est = weighted_mean_bootstrap(groups)
                rows.append(
                    {
                        "setting": setting,
                        "target": target,
                        "subset": subset,
                        "mse": est.value,
                        "ci_low": est.low,
                        "ci_high": est.high,
                        "seeds": int(sel["train_seed"].nunique()),
                        "episodes": int(sel["episode_index"].nunique()),
                        "targets": int(sel["targets"].sum()),
                    }
                )
    return pd.DataFrame(
        rows,
        columns=[
            "setting",
            "target",
            "subset",
            "mse",
            "ci_low",
            "ci_high",
            "seeds",
            "episodes",
            "targets",
        ],
    )


def _num(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.4g}"


def offline_markdown(table: pd.DataFrame, held_out: Sequence[int]) -> str:
    """Markdown of :func:`offline_table`: one row per setting, a column per target and subset."""
    if table.empty:
        return ""
    subsets = list(OFFLINE_SUBSET_TITLES)
    header = ["Setting"] + [
        f"vs {t} targets: {OFFLINE_SUBSET_TITLES[s]}" for t in ("command", "state") for s in subsets
    ]
    lines = [
        "### Offline evaluation on held-out episodes (action error, lower is better)",
        "",
        f"Held-out episodes (never trained on): {list(held_out)}. Each frame's sampled chunk "
        "is compared with the recorded targets of its own frames: mean squared error per "
        "coordinate, in command units, with 95% bootstrap intervals (training seeds, then "
        "held-out episodes).",
        "",
        "| " + " | ".join(header) + " |",
        "|---|" + "|".join(["---:"] * (len(header) - 1)) + "|",
    ]
    for setting in dict.fromkeys(table["setting"]):
        cells = [_title(setting)]
        for target in ("command", "state"):
            for subset in subsets:
                r = table[
                    (table.setting == setting) & (table.target == target) & (table.subset == subset)
                ]
                if r.empty or not np.isfinite(r.iloc[0]["mse"]):
                    cells.append("n/a (no such frames)")
                    continue
                r = r.iloc[0]
                cells.append(f"{_num(r.mse)} [{_num(r.ci_low)}, {_num(r.ci_high)}]")
        lines.append("| " + " | ".join(cells) + " |")
    n = table.groupby("subset")["targets"].max()
    lines += [
        "",
        "Chunk targets per subset (one setting, summed over its training seeds): "
        + ", ".join(f"{OFFLINE_SUBSET_TITLES[s]} {int(n.get(s, 0))}" for s in subsets)
        + ".",
    ]
    return "\n".join(lines) + "\n"


@serialised
def plot_offline_errors(table: pd.DataFrame, out: Path, *, title: str = "") -> Path:
    """Held-out action error per setting and frame subset, one panel per target, 95% CIs.

    A dot marks every value so that a near-zero bar stays visible; a subset without
    frames is written as "n/a" instead of drawn as a zero.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = list(dict.fromkeys(table["setting"]))
    subsets = list(OFFLINE_SUBSET_TITLES)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.0), squeeze=False)
    x = np.arange(len(subsets))
    width = 0.8 / max(len(settings), 1)
    for ax, target in zip(axes[0], ("command", "state"), strict=True):
        for k, setting in enumerate(settings):
            vals, lo, hi = [], [], []
            for subset in subsets:
                r = table[
                    (table.setting == setting) & (table.target == target) & (table.subset == subset)
                ]
                ok = not r.empty and np.isfinite(r.iloc[0]["mse"])
                vals.append(r.iloc[0]["mse"] if ok else np.nan)
                lo.append(r.iloc[0]["ci_low"] if ok else np.nan)
                hi.append(r.iloc[0]["ci_high"] if ok else np.nan)
            v = np.array(vals, dtype=float)
            pos = x + (k - (len(settings) - 1) / 2) * width
            color = _setting_color(setting, k)
            ax.bar(pos, v, width * 0.9, color=color, alpha=0.8, label=_title(setting))
            ax.errorbar(
                pos,
                v,
                yerr=[v - np.array(lo, dtype=float), np.array(hi, dtype=float) - v],
                fmt="o",
                color="k",
                ms=3,
                capsize=3,
                lw=1,
            )
            for p, val in zip(pos, v, strict=True):
                if not np.isfinite(val):
                    ax.text(p, 0, "n/a", ha="center", va="bottom", fontsize=7, rotation=90)
        ax.set_xticks(x, [OFFLINE_SUBSET_TITLES[s].split(" (")[0] for s in subsets], fontsize=8)
        ax.set_ylabel(f"MSE vs {target} targets, 95% CI")
        ax.set_title(f"Against recorded {target} targets", fontsize=10)
        ax.set_ylim(bottom=0)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, out)
