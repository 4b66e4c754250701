"""Statistics of paired rollouts: hierarchical bootstrap, exact McNemar, Holm (arrays in, numbers out).

Evaluation trials are nested: training seeds ``s = 1..S`` (each a separately
trained policy) and, per seed, ``n_s`` trials on seeds shared by every setting
(paired). A cell's rate is the mean over seeds of the per-seed rates; its
interval comes from a two-level bootstrap (seeds with replacement, then trials
with replacement within each drawn seed), so between-seed variance widens it,
unlike a Wilson interval over pooled trials. A paired difference resamples the
per-trial differences the same way. Its p-value is the exact McNemar test on
the discordant pairs pooled over seeds, which is the exact paired
(sign-flip) permutation test of the trial outcomes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import binom

DEFAULT_BOOT = 4000
"""Bootstrap resamples per interval."""


@dataclass(frozen=True)
class Estimate:
    """A rate (or difference of rates) with its bootstrap interval."""

    value: float
    low: float
    high: float

    def overlaps(self, other: Estimate) -> bool:
        """True when the two intervals share a point."""
        return self.low <= other.high and other.low <= self.high


def _as_groups(groups: Sequence[np.ndarray]) -> list[np.ndarray]:
    out = [np.asarray(g, dtype=np.float64).ravel() for g in groups]
    if not out or any(g.size == 0 for g in out):
        raise ValueError("need at least one seed, each with at least one trial")
    return out


def hierarchical_bootstrap(
    successes: Sequence[np.ndarray],
    *,
    n_boot: int = DEFAULT_BOOT,
    level: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """Mean over seeds of per-seed success rates, with a seeds-then-trials bootstrap interval.

    Args:
        successes: per training seed, a ``(n_s,)`` array of 0/1 trial outcomes.
        n_boot: resamples.
        level: coverage of the percentile interval.
        seed: RNG seed (intervals are reproducible).
    """
    groups = _as_groups(successes)
    n = np.array([g.size for g in groups])
    p = np.array([g.mean() for g in groups])
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(groups), size=(n_boot, len(groups)))
    # resampling n_s trials with replacement from a seed with rate p_s: Binomial(n_s, p_s) / n_s
    means = (rng.binomial(n[pick], p[pick]) / n[pick]).mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return Estimate(float(p.mean()), float(lo), float(hi))


def paired_bootstrap(
    a: Sequence[np.ndarray],
    b: Sequence[np.ndarray],
    *,
    n_boot: int = DEFAULT_BOOT,
    level: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """Mean over seeds of the per-seed rate difference ``a - b`` on paired trials, with interval.

    ``a[s][i]`` and ``b[s][i]`` are the outcomes of trial ``i`` of training seed
    ``s`` under two settings (same trial seed). Trials are resampled as pairs.
    """
    ga, gb = _as_groups(a), _as_groups(b)
    if [g.size for g in ga] != [g.size for g in gb]:
        raise ValueError("paired outcomes need the same trials per seed")
    d = [x - y for x, y in zip(ga, gb, strict=True)]
    n = np.array([x.size for x in d])
    # per seed: probabilities of a trial difference of +1, -1 and 0
    probs = np.array([[np.mean(x > 0), np.mean(x < 0), np.mean(x == 0)] for x in d])
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(d), size=(n_boot, len(d)))
    counts = rng.multinomial(n[pick], probs[pick])  # (n_boot, S, 3)
    means = ((counts[..., 0] - counts[..., 1]) / n[pick]).mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return Estimate(float(np.mean([x.mean() for x in d])), float(lo), float(hi))


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> tuple[int, int, float]:
    """Exact two-sided McNemar test of paired 0/1 outcomes.

    Returns:
        ``(n_ab, n_ba, p)``: trials where only ``a`` succeeded, only ``b``
        succeeded, and ``p = min(1, 2 P(X <= min))`` with ``X ~ Bin(n_ab + n_ba, 1/2)``
        (1 when there is no discordant pair).
    """
    a = np.asarray(a, dtype=bool).ravel()
    b = np.asarray(b, dtype=bool).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired outcomes differ in length: {a.size} vs {b.size}")
    n_ab, n_ba = int((a & ~b).sum()), int((~a & b).sum())
    n = n_ab + n_ba
    if n == 0:
        return n_ab, n_ba, 1.0
    return n_ab, n_ba, float(min(1.0, 2.0 * binom.cdf(min(n_ab, n_ba), n, 0.5)))


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values (same order as given)."""
    p = np.asarray(pvalues, dtype=np.float64)
    m = p.size
    if m == 0:
        return p
    order = np.argsort(p, kind="stable")
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adjusted = np.maximum.accumulate(scaled)
    out = np.empty(m)
    out[order] = adjusted
    return out
