"""The ablation sweeps' figures (PNG) and ``ablations.md``; every sentence's numbers come from the tables.

Written after each sweep by :func:`csdw_core.ablations.drive`, so a run cut
short still leaves the finished sweeps' report behind.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from csdw_core.constants import PHASES, TASK_STAGES
from csdw_core.figures import serialised

if TYPE_CHECKING:
    from csdw_core.ablations_stats import Results


def _pct(x: float) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.1f}%"


def _num(x: float, digits: int = 2) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _csv(df: pd.DataFrame, out: Path) -> Path:
    from csdw_core.io.atomic import atomic_path

    with atomic_path(out, overwrite=True) as tmp:
        df.to_csv(tmp, index=False)
    return out


def _save(fig, out: Path) -> Path:
    import matplotlib.pyplot as plt

    from csdw_core.io.atomic import atomic_path

    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110, metadata={"Software": "csdw"})
    plt.close(fig)
    return out


# --------------------------------------------------------------------------- figures


def _errorbar(
    ax, x, df: pd.DataFrame, value: str, low: str | None = None, high: str | None = None, **kw
):
    """``ax.errorbar`` of column ``value`` with its interval columns (``<value>_low/_high``)."""
    v = df[value].to_numpy(float)
    lo = df[low or f"{value}_low"].to_numpy(float)
    hi = df[high or f"{value}_high"].to_numpy(float)
    err = np.clip(np.stack([v - lo, hi - v]), 0, None)
    return ax.errorbar(np.asarray(x, dtype=float), v, yerr=err, **kw)


@serialised
def plot_gap_vs_margin(
    replay: pd.DataFrame, mechanism: pd.DataFrame, fits: dict[str, dict], out: Path
) -> Path:
    """Command - State success at full insertion against ``K_ax d / (F + f)``, with intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.4))
    markers = {"stiffness_scale": "o", "latency_ms": "s", "seat_travel": "^", "latch_force": "D"}
    colors = {"cable_insertion": "tab:blue", "connector_mating": "tab:orange"}
    for (task, axis), g in replay.groupby(["task", "axis"], sort=False):
        _errorbar(
            ax,
            g["margin"],
            g,
            "gap",
            fmt=markers.get(axis, "o"),
            color=colors.get(task, "tab:gray"),
            alpha=0.8,
            capsize=2,
            label=f"replay {task.split('_')[0]}, {axis}",
        )
    if not mechanism.empty:
        _errorbar(
            ax,
            mechanism["margin"],
            mechanism,
            "gap",
            fmt="*",
            color="black",
            markersize=11,
            capsize=3,
            label="learned policies",
        )
    ax.axvline(1.0, color="gray", ls="--", lw=1, label="quasi-static prediction (m = 1)")
    for task, fit in fits.items():
        if math.isfinite(fit.get("m50", math.nan)):
            ax.axvline(
                fit["m50"],
                color=colors.get(task, "tab:red"),
                ls=":",
                lw=1.5,
                label=f"fitted m50, {task.split('_')[0]} = {fit['m50']:.2f}",
            )
    ax.axhline(0.0, color="black", lw=0.6)
    ax.set_xscale("log")
    ax.set_xlabel("margin K_ax d / (F + f)")
    ax.set_ylabel("Command - State success at full insertion")
    ax.set_ylim(-0.35, 1.1)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return _save(fig, out)


@serialised
def plot_replay_axes(replay: pd.DataFrame, out: Path) -> Path:
    """Per knob: Command and State replay success (Wilson intervals) against its value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes_names = list(dict.fromkeys(replay["axis"]))
    fig, axs = plt.subplots(1, len(axes_names), figsize=(3.4 * len(axes_names), 3.4), squeeze=False)
    default = replay[(replay.axis == "stiffness_scale") & (replay.stiffness_scale == 1.0)]
    styles = {"cable_insertion": ("o", 0.0), "connector_mating": ("s", 0.02)}
    for ax, axis in zip(axs[0], axes_names, strict=True):
        g = replay[replay.axis == axis]
        if axis != "stiffness_scale":  # the default config is this knob's default value too
            g = pd.concat([g, default.assign(axis=axis)])
        for task, t in g.groupby("task", sort=False):
            t = t.sort_values(axis)
            marker, dy = styles.get(task, ("^", 0.0))
            for what, style in (("command", "-"), ("state", "--")):
                _errorbar(
                    ax,
                    t[axis],
                    t.assign(**{f"{what}_rate": t[f"{what}_rate"] + dy}),
                    f"{what}_rate",
                    f"{what}_low",
                    f"{what}_high",
                    ls=style,
                    marker=marker,
                    alpha=0.8,
                    capsize=2,
                    label=f"{what} {task.split('_')[0]}",
                )
        ax.set_xlabel(axis)
        ax.set_ylim(-0.05, 1.08)
        if axis == "stiffness_scale":
            ax.set_xscale("log")
            values = sorted(set(g[axis]))
            ax.set_xticks(values, [f"{v:g}" for v in values])
            ax.minorticks_off()
    axs[0][0].set_ylabel("replay success (full insertion)")
    axs[0][-1].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, out)


@serialised
def plot_localisation(arms: dict[str, pd.DataFrame], task: str, out: Path) -> Path:
    """One stacked bar per variant: its extra weight by ground-truth phase (frames first).

    The number above each bar is the AUROC of ``w_t`` for constrained-contact frames;
    gamma variants other than the default are left out (their shares equal the
    default's, which the report checks). The term-alone variants are the per-term view.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [a for a in arms if not a.startswith("gamma=")]
    first = arms[names[0]].set_index("phase")
    cols = [("frames", first["frame_share"])] + [
        (a, arms[a].set_index("phase")["extra_weight_share"]) for a in names
    ]
    colors = plt.get_cmap("tab10")
    fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * len(cols) + 2.5), 4.2))
    x = np.arange(len(cols))
    bottom = np.zeros(len(cols))
    for code, phase in enumerate(PHASES):
        vals = np.array([float(v.get(phase, np.nan)) for _, v in cols])
        vals = np.where(np.isfinite(vals), vals, 0.0)
        ax.bar(x, 100 * vals, bottom=100 * bottom, color=colors(code), label=phase, width=0.8)
        bottom += vals
    for i, a in enumerate(names, start=1):
        auc = float(arms[a].set_index("phase").loc["constrained_contact", "auroc"])
        ax.text(i, 102, f"{auc:.2f}", ha="center", fontsize=7)
    ax.set_xticks(x, [c for c, _ in cols], rotation=50, ha="right", fontsize=8)
    ax.set_ylim(0, 110)
    ax.set_ylabel("share of extra weight sum(w - 1) (%)")
    ax.set_title(f"{task}: extra weight by phase (number: contact AUROC)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0), title="phase")
    fig.tight_layout()
    return _save(fig, out)


@serialised
def plot_weighting_success(rates: pd.DataFrame, out: Path) -> Path:
    """Learned success (final stage) vs gamma and vs Hybrid percentile, hierarchical-bootstrap CIs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from csdw_core.ablations_stats import ARMS, DEFAULT_ARM

    fig, axs = plt.subplots(1, 3, figsize=(11, 3.6))
    for task, t in rates.groupby("task", sort=False):
        final = t[t.stage == TASK_STAGES[task][-1]].set_index("arm")
        for ax, group, knob in (
            (axs[0], "gamma", "gamma"),
            (axs[1], "percentile", "hybrid_percentile"),
        ):
            names = [a for a in final.index if ARMS[a].group == group or a == DEFAULT_ARM]
            if group == "percentile":
                names = [a for a in names if a != DEFAULT_ARM]
            if not names:
                continue
            x = [ARMS[a].params_value(knob) for a in names]
            order = np.argsort(x)
            xs = np.array(x)[order]
            sel = final.loc[[names[i] for i in order]]
            _errorbar(
                ax,
                xs,
                sel,
                "rate",
                "ci_low",
                "ci_high",
                marker="o",
                capsize=3,
                label=task,
            )
            ax.set_xlabel(knob)
        others = [a for a in final.index if ARMS[a].group not in ("gamma", "percentile")]
        sel = final.loc[others]
        _errorbar(
            axs[2],
            np.arange(len(others)),
            sel,
            "rate",
            "ci_low",
            "ci_high",
            fmt="o",
            capsize=3,
            label=task,
        )
        axs[2].set_xticks(np.arange(len(others)), others, rotation=45, fontsize=7, ha="right")
    for ax in axs:
        ax.set_ylim(-0.05, 1.05)
    axs[0].set_ylabel("learned success (final stage)")
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, out)


# --------------------------------------------------------------------------- markdown


def _mechanism_lines(res: Results, fits: dict[str, dict]) -> list[str]:
    rp = res.replay
    lines = ["## Mechanism: open-loop Command vs State replay", ""]
    if rp.empty:
        return [*lines, "Not run.", ""]
    lines += [
        "| Task | Knob | K scale | latency ms | d mm | F N | K_ax N/m | margin | Command | State | gap [95% CI] | McNemar p |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rp.itertuples():
        lines.append(
            f"| {r.task} | {r.axis} | {r.stiffness_scale:g} | {r.latency_ms:g} | {1000 * r.seat_travel:g} "
            f"| {r.latch_force:g} | {_num(r.k_ax, 0)} | {_num(r.margin)} | {_pct(r.command_rate)} "
            f"| {_pct(r.state_rate)} | {100 * r.gap:+.0f} [{100 * r.gap_low:+.0f}, {100 * r.gap_high:+.0f}] "
            f"| {r.p:.3g} |"
        )
    n = int(rp["trials"].iloc[0])
    above, below = rp[rp.margin > 1], rp[rp.margin <= 1]
    lines += [
        "",
        f"{n} seeds per point; intervals: Wilson for rates, paired bootstrap for the gap; "
        "McNemar p per point, uncorrected.",
        "",
        f"- Quasi-static prediction: State replay seats the part iff the margin exceeds 1. "
        f"Of {len(above)} points with margin > 1, State seats the part in more than half of the "
        f"seeds at {(above.state_rate > 0.5).sum()}; of {len(below)} points with margin <= 1, at "
        f"{(below.state_rate > 0.5).sum()}.",
    ]
    wrong = rp[(rp.margin <= 1) & (rp.state_rate > 0.5) | (rp.margin > 1) & (rp.state_rate < 0.5)]
    if len(wrong):
        pts = ", ".join(
            f"{r.point} (margin {_num(r.margin)}, State {_pct(r.state_rate)})"
            for r in wrong.itertuples()
        )
        lines.append(f"- Points where the prediction is wrong: {pts}.")
    for task, fit in fits.items():
        lines.append(
            f"- Logistic fit of State replay success on log(margin), {task} "
            f"({fit['trials']} trials): half the State replays seat the part at margin "
            f"m50 = {_num(fit['m50'])} (prediction 1.00); every State replay with a margin up to "
            f"{_num(fit['below_all_fail'])} failed and every one from "
            f"{_num(fit['above_all_seat'])} on seated."
        )
    cmd_fail = rp[rp.command_rate < 1]
    if len(cmd_fail):
        pts = ", ".join(f"{r.point} ({_pct(r.command_rate)})" for r in cmd_fail.itertuples())
        lines.append(f"- Command replay does not always seat the part at: {pts}.")
    else:
        lines.append("- Command replay seated the part at every grid point and seed.")
    lines.append("")
    return lines


def _learned_mechanism_lines(res: Results) -> list[str]:
    mech = res.mechanism
    lines = ["## Mechanism: learned State vs Command along the stiffness axis", ""]
    if mech.empty:
        return [*lines, "Not run (or not finished).", ""]
    lines += [
        "| Task | K scale | margin | State | Command | gap [95% CI] | McNemar p | trials "
        "| demos | steps | training seeds |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in mech.itertuples():
        lines.append(
            f"| {r.task} | {r.stiffness_scale:g} | {_num(r.margin)} | {_pct(r.state_rate)} | "
            f"{_pct(r.command_rate)} | {100 * r.gap:+.0f} [{100 * r.gap_low:+.0f}, "
            f"{100 * r.gap_high:+.0f}] | {r.p:.3g} | {int(r.trials)} | {r.episodes} | {r.steps} | "
            f"{int(r.train_seeds)} |"
        )
    closed = mech[(mech.gap_low <= 0)]
    open_ = mech[(mech.gap_low > 0)]
    below = mech.margin < 1
    agree = (below & (mech.gap_low > 0)) | (~below & (mech.gap_low <= 0) & (mech.gap_high >= 0))
    lines += [
        "",
        f"- The paired gap's interval excludes 0 at stiffness scale(s) "
        f"{', '.join(f'{s:g}' for s in open_.stiffness_scale) or 'none'} and includes 0 at "
        f"{', '.join(f'{s:g}' for s in closed.stiffness_scale) or 'none'}.",
        f"- Against the quasi-static prediction (a gap above 0 below margin 1, none above): "
        f"{int(agree.sum())} of {len(mech)} points agree{_disagreeing(mech[~agree])}",
        "",
    ]
    return lines


def _disagreeing(rows: pd.DataFrame) -> str:
    if rows.empty:
        return "."
    names = ", ".join(f"x{r.stiffness_scale:g} (margin {r.margin:.2f})" for r in rows.itertuples())
    return f"; disagreeing: {names}."


def _localisation_lines(res: Results) -> list[str]:
    lines = ["## Weighting: where the extra weight goes, by ground-truth phase", ""]
    if not res.localisation:
        return [*lines, "Not run.", ""]
    lines += [
        "Share of the extra weight sum(w - 1) per phase (frames' share in the first row per task), "
        "and the AUROC of w_t for constrained-contact frames.",
        "",
        "| Task | Variant | " + " | ".join(PHASES) + " | AUROC contact |",
        "|---|---|" + "---:|" * (len(PHASES) + 1),
    ]
    notes: list[str] = []
    for task, arms in res.localisation.items():
        first = next(iter(arms.values())).set_index("phase")
        lines.append(
            f"| {task} | *frames* | "
            + " | ".join(_pct(first.loc[p, "frame_share"]) for p in PHASES)
            + " | |"
        )
        for arm, table in arms.items():
            t = table.set_index("phase")
            lines.append(
                f"| {task} | {arm} | "
                + " | ".join(_pct(t.loc[p, "extra_weight_share"]) for p in PHASES)
                + f" | {_num(t.loc['constrained_contact', 'auroc'], 3)} |"
            )
        contact = {
            a: t.set_index("phase").loc["constrained_contact", "extra_weight_share"]
            for a, t in arms.items()
        }
        contact = {a: v for a, v in contact.items() if math.isfinite(v)}
        auc = {a: t.set_index("phase").loc["constrained_contact", "auroc"] for a, t in arms.items()}
        top = {
            a: t.set_index("phase")["extra_weight_share"].idxmax()
            for a, t in arms.items()
            if t["extra_weight_share"].notna().any()
        }
        if contact:
            best = max(contact, key=contact.get)
            best_auc = max(auc, key=auc.get)
            holding = sorted(a for a, p in top.items() if p == "holding")
            notes.append(
                f"- {task}: most extra weight on constrained contact with **{best}** "
                f"({_pct(contact[best])}; default {_pct(contact.get('default', math.nan))}; "
                f"{_pct(first.loc['constrained_contact', 'frame_share'])} of frames); highest "
                f"contact AUROC with **{best_auc}** ({_num(auc[best_auc], 3)}; default "
                f"{_num(auc.get('default', math.nan), 3)}); holding gets the largest share of the "
                f"extra weight in {len(holding)} of {len(top)} variants."
            )
    lines += ["", *notes, ""]
    diffs = [
        float(
            np.nanmax(
                np.abs(
                    t[["extra_weight_share", "auroc"]].to_numpy(float)
                    - arms["default"][["extra_weight_share", "auroc"]].to_numpy(float)
                )
            )
        )
        for arms in res.localisation.values()
        if "default" in arms
        for a, t in arms.items()
        if a.startswith("gamma=")
    ]
    if diffs:
        lines += [
            f"- gamma rescales w - 1 only: over {len(diffs)} (task, gamma) pairs the largest "
            f"difference from the default in any phase's extra-weight share or AUROC is "
            f"{max(diffs):.2g} (each row is computed from that variant's own weights).",
            "",
        ]
    return lines


def _learned_lines(res: Results) -> list[str]:
    from csdw_core.ablations_stats import arm_comparisons, arm_rates
    from csdw_core.report import paired_table

    lines = ["## Weighting: learned success, paired with the default variant", ""]
    if not res.learned:
        return [*lines, "Not run (or not finished).", ""]
    for task, table in res.learned.items():
        final = TASK_STAGES[task][-1]
        rates = arm_rates(table, task)
        lines += [f"### {task}", "", "| Variant | " + " | ".join(TASK_STAGES[task]) + " |"]
        lines.append("|---|" + "---:|" * len(TASK_STAGES[task]))
        for arm, g in rates.groupby("arm", sort=False):
            g = g.set_index("stage")
            cells = [
                f"{_pct(g.loc[s, 'rate'])} [{_pct(g.loc[s, 'ci_low'])}, {_pct(g.loc[s, 'ci_high'])}]"
                for s in TASK_STAGES[task]
            ]
            lines.append(f"| {arm} | " + " | ".join(cells) + " |")
        arms = list(dict.fromkeys(table["setting"]))
        paired = paired_table(table, [task], arm_comparisons(arms))
        if paired.empty:
            lines += ["", "No paired comparison yet (only the default variant is trained).", ""]
            continue
        lines += [
            "",
            "| a | b | stage | a - b [95% CI] | only a | only b | p | p (Holm) | supported |",
            "|---|---|---|---:|---:|---:|---:|---:|---|",
        ]
        for r in paired.itertuples():
            lines.append(
                f"| {r.a} | {r.b} | {r.stage} | {100 * r.diff:+.1f} [{100 * r.ci_low:+.1f}, "
                f"{100 * r.ci_high:+.1f}] | {r.only_a} | {r.only_b} | {r.p:.3g} | {r.p_holm:.3g} "
                f"| {'yes' if r.supported else 'no'} |"
            )
        sup = paired[(paired.stage == final) & paired.supported]
        lines += [
            "",
            f"- {task}, {final}: {len(sup)} of {int((paired.stage == final).sum())} paired "
            "differences are supported after Holm correction"
            + (
                ": " + ", ".join(f"{r.a} vs {r.b} ({100 * r.diff:+.1f})" for r in sup.itertuples())
                if len(sup)
                else "."
            ),
            "",
        ]
    return lines


def write(profile: str, res: Results, out: Path) -> list[Path]:
    """Figures and ``ablations.md`` (plus the tables as CSV) for whatever ``res`` holds."""
    from csdw_core.ablations_stats import arm_rates, fit_closing_margin
    from csdw_core.io.atomic import atomic_path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    fits: dict[str, dict] = {}
    if not res.replay.empty:
        t = res.replay_trials
        for task, g in [*t.groupby("task", sort=False), ("all tasks", t)]:
            fit = fit_closing_margin(g["margin"].to_numpy(), g["state"].to_numpy())
            fits[str(task)] = fit | {"trials": len(g)}
        _csv(res.replay, out / "replay.csv")
        files += [out / "replay.csv", plot_replay_axes(res.replay, out / "replay_axes.png")]
        files.append(plot_gap_vs_margin(res.replay, res.mechanism, fits, out / "gap_vs_margin.png"))
    if not res.mechanism.empty:
        _csv(res.mechanism, out / "mechanism_learned.csv")
        files.append(out / "mechanism_learned.csv")
    for task, arms in res.localisation.items():
        files.append(plot_localisation(arms, task, out / f"localisation_{task}.png"))
        _csv(
            pd.concat([t.assign(arm=a) for a, t in arms.items()]), out / f"localisation_{task}.csv"
        )
        files.append(out / f"localisation_{task}.csv")
    if res.learned:
        rates = pd.concat(
            [arm_rates(t, task) for task, t in res.learned.items()], ignore_index=True
        )
        _csv(rates, out / "weighting_learned.csv")
        files += [
            out / "weighting_learned.csv",
            plot_weighting_success(rates, out / "weighting_success.png"),
        ]
    md = [
        f"# Ablations ({profile} profile)",
        "",
        "Generated by `csdw_core.ablations_report` from the sweeps' tables; every number below "
        "is computed, none typed.",
        "",
        *_mechanism_lines(res, fits),
        *_learned_mechanism_lines(res),
        *_localisation_lines(res),
        *_learned_lines(res),
        "Figures: " + ", ".join(f"`{f.name}`" for f in files if f.suffix == ".png"),
        "",
    ]
    with atomic_path(out / "ablations.md", overwrite=True) as tmp:
        Path(tmp).write_text("\n".join(md))
    files.append(out / "ablations.md")
    return files
