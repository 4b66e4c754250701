"""The ablation sweeps' weighting variants and statistics (tables in, numbers out).

Shared by :mod:`csdw_core.ablations` (the sweeps) and
:mod:`csdw_core.ablations_report` (figures and text), so the report never
imports the sweeps.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from csdw_core.config import CsdwConfig
from csdw_core.constants import TASK_STAGES

DEFAULT_ARM = "default"
"""The weighting variant every other one is compared with (CSDW as Table 1 trains it)."""

# --------------------------------------------------------------------------- weighting arms


@dataclass(frozen=True)
class Arm:
    """One weighting variant: the scoring fields it changes and the setting it trains."""

    name: str
    group: str
    """Which sweep it belongs to (gamma, percentile, terms, channels, formulas)."""
    scoring: Mapping[str, Any] = field(default_factory=dict)
    setting: str = "csdw"

    def config(self, base: CsdwConfig) -> CsdwConfig:
        """``base`` with this arm's fields (validated)."""
        return CsdwConfig.model_validate({**base.model_dump(), **dict(self.scoring)})

    def params_value(self, knob: str) -> Any:
        """One swept value of this arm over the default config (for plots)."""
        return self.params(CsdwConfig())[knob]

    def params(self, base: CsdwConfig) -> dict[str, Any]:
        """The swept values (MLflow params): every knob any arm varies, at this arm's value."""
        cfg = self.config(base)
        literal = sum(getattr(cfg, k) == v for k, v in LITERAL.items())
        return {
            "arm": self.name,
            "group": self.group,
            "setting": self.setting,
            "gamma": 0.0 if self.setting == "command" else cfg.gamma,
            "hybrid_percentile": cfg.hybrid_percentile,
            "w_C_r": cfg.profile_weights[0],
            "w_C_l": cfg.profile_weights[1],
            "w_C_e": cfg.profile_weights[2],
            "channel_group": cfg.channel_group,
            "literal_switches": int(literal),
        }


LITERAL: dict[str, str] = {
    "response_time": "change_xcorr",
    "unresolved": "literal",
    "cue_scale_values": "positive",
    "rate_discount": "rational",
    "noise_floor": "jitter",
    "episode_end": "cut",
}
"""The paper's literal reading of each formula the design corrected (``csdw_core.config``)."""


def _arms() -> dict[str, Arm]:
    arms = [Arm(DEFAULT_ARM, "default")]
    arms.append(Arm("gamma=0", "gamma", {"gamma": 0.0}, setting="command"))
    arms += [Arm(f"gamma={g:g}", "gamma", {"gamma": g}) for g in (0.5, 2.0, 4.0)]
    arms += [
        Arm(f"hybrid p{p}", "percentile", {"hybrid_percentile": float(p)}, setting="hybrid")
        for p in (40, 60, 80, 90)
    ]
    terms = ("C_r", "C_l", "C_e")
    base = (0.5, 0.25, 0.25)
    for i, t in enumerate(terms):
        alone = tuple(1.0 if j == i else 0.0 for j in range(3))
        arms.append(Arm(f"{t} alone", "terms", {"profile_weights": alone}))
        rest = sum(w for j, w in enumerate(base) if j != i)
        out = tuple(0.0 if j == i else w / rest for j, w in enumerate(base))
        arms.append(Arm(f"without {t}", "terms", {"profile_weights": out}))
    arms += [Arm(f"{g} only", "channels", {"channel_group": g}) for g in ("arms", "grippers")]
    arms.append(Arm("literal", "formulas", dict(LITERAL)))
    arms += [Arm(f"literal {k}", "formulas", {k: v}) for k, v in LITERAL.items()]
    return {a.name: a for a in arms}


ARMS: dict[str, Arm] = _arms()
"""Every weighting variant by name (``gamma=0`` is the Command setting: unit weights)."""


def _trains_weights(arm: Arm) -> bool:
    """Whether an arm's weights differ from unit weights (a localisation is meaningful)."""
    return arm.setting == "csdw"


# --------------------------------------------------------------------------- statistics


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson interval of ``k`` successes in ``n`` trials."""
    from csdw_core.evaluate import wilson_interval

    return wilson_interval(k, n, z)


def replay_gap(trials: pd.DataFrame) -> dict[str, float]:
    """Command and State replay rates with Wilson intervals, and the paired gap with its interval."""
    from csdw_core.stats import mcnemar_exact, paired_bootstrap

    n = len(trials)
    cmd, st = trials["command"].to_numpy(bool), trials["state"].to_numpy(bool)
    c_lo, c_hi = wilson(int(cmd.sum()), n)
    s_lo, s_hi = wilson(int(st.sum()), n)
    gap = paired_bootstrap([cmd.astype(float)], [st.astype(float)])
    _, _, p = mcnemar_exact(cmd, st)
    return {
        "trials": float(n),
        "command_rate": float(cmd.mean()),
        "command_low": c_lo,
        "command_high": c_hi,
        "state_rate": float(st.mean()),
        "state_low": s_lo,
        "state_high": s_hi,
        "gap": gap.value,
        "gap_low": gap.low,
        "gap_high": gap.high,
        "p": p,
    }


def fit_closing_margin(margin: np.ndarray, seated: np.ndarray) -> dict[str, float]:
    """Where State replay starts seating the part: a logistic fit in ``log(margin)``.

    ``P(seated) = 1 / (1 + exp(-(a + b log m)))`` by maximum likelihood (a small
    ridge keeps separable data finite); ``m50 = exp(-a / b)`` is the margin at
    which half the State replays seat the part, to compare with the quasi-static
    prediction ``m = 1``. Also the largest margin at which no State replay seated
    and the smallest at which every one did (the bracket the data give directly).
    """
    from scipy.optimize import minimize

    m = np.asarray(margin, dtype=float)
    y = np.asarray(seated, dtype=float)
    ok = np.isfinite(m) & (m > 0)
    m, y = m[ok], y[ok]
    out = {
        "m50": math.nan,
        "slope": math.nan,
        "below_all_fail": math.nan,
        "above_all_seat": math.nan,
    }
    if m.size == 0:
        return out
    x = np.log(m)

    def nll(w: np.ndarray) -> float:
        z = w[0] + w[1] * x
        return float(np.sum(np.logaddexp(0, z) - y * z) + 1e-3 * (w @ w))

    if 0 < y.sum() < y.size:
        w = minimize(nll, np.zeros(2), method="BFGS").x
        if w[1] > 0:
            out["m50"], out["slope"] = float(math.exp(-w[0] / w[1])), float(w[1])
    levels = pd.DataFrame({"m": np.round(m, 4), "y": y}).groupby("m")["y"].mean()
    fails = levels[levels == 0].index
    seats = levels[levels == 1].index
    below = fails[fails < (seats.min() if len(seats) else np.inf)]
    out["below_all_fail"] = float(below.max()) if len(below) else math.nan
    above = seats[seats > (fails.max() if len(fails) else -np.inf)]
    out["above_all_seat"] = float(above.min()) if len(above) else math.nan
    return out


def arm_trials(trials: Mapping[str, pd.DataFrame], task: str) -> pd.DataFrame:
    """One trials table with ``task`` and ``setting`` = the arm's name (for ``report.paired_table``)."""
    return pd.concat(
        [df.assign(task=task, setting=name) for name, df in trials.items()], ignore_index=True
    )


def arm_rates(trials: pd.DataFrame, task: str) -> pd.DataFrame:
    """Per arm and stage: mean over seeds with the hierarchical bootstrap interval."""
    from csdw_core.report import _reached
    from csdw_core.stats import hierarchical_bootstrap

    rows = []
    for arm, df in trials.groupby("setting", sort=False):
        for stage in TASK_STAGES[task]:
            groups = [_reached(g, stage).astype(float) for _, g in df.groupby("train_seed")]
            est = hierarchical_bootstrap(groups)
            rows.append(
                {
                    "task": task,
                    "arm": arm,
                    "stage": stage,
                    "rate": est.value,
                    "ci_low": est.low,
                    "ci_high": est.high,
                    "trials": len(df),
                }
            )
    return pd.DataFrame(rows)


def arm_comparisons(arms: Sequence[str]) -> list[tuple[str, str]]:
    """Each learned arm vs ``default``; Hybrid percentiles also vs the default percentile."""
    pairs = [(a, DEFAULT_ARM) for a in arms if a != DEFAULT_ARM]
    pairs += [(a, "hybrid p60") for a in arms if a.startswith("hybrid p") and a != "hybrid p60"]
    return [p for p in pairs if p[1] in arms or p[1] == DEFAULT_ARM]


@dataclass
class Results:
    """What the sweeps measured (tables; the report and figures are written from these)."""

    replay: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Per replay grid point: the knobs, rates, gap, K_ax and margin."""
    replay_trials: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Every replay trial (for the closing-margin fit)."""
    mechanism: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Per learned stiffness point: State and Command rates, paired gap, margin."""
    localisation: dict[str, dict[str, pd.DataFrame]] = field(default_factory=dict)
    """task -> arm -> phase breakdown."""
    learned: dict[str, pd.DataFrame] = field(default_factory=dict)
    """task -> trials of every learned arm (``setting`` = arm)."""
