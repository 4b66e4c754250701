"""Hierarchical bootstrap, exact McNemar and Holm against known values and statsmodels."""

from __future__ import annotations

import numpy as np
import pytest
from statsmodels.stats.contingency_tables import mcnemar
from statsmodels.stats.multitest import multipletests

from csdw_core.stats import Estimate, hierarchical_bootstrap, holm, mcnemar_exact, paired_bootstrap


@pytest.mark.parametrize("seed", range(5))
def test_mcnemar_matches_statsmodels(seed):
    rng = np.random.default_rng(seed)
    a = rng.random(60) < 0.6
    b = rng.random(60) < 0.35
    n_ab, n_ba, p = mcnemar_exact(a, b)
    table = [[int((a & b).sum()), n_ab], [n_ba, int((~a & ~b).sum())]]
    assert p == pytest.approx(mcnemar(table, exact=True).pvalue, rel=1e-12)


def test_mcnemar_known_values():
    # 8 discordant pairs all one way: p = 2 / 2^8
    assert mcnemar_exact([1] * 8 + [0] * 4, [0] * 8 + [0] * 4) == (8, 0, pytest.approx(2 / 256))
    assert mcnemar_exact([1, 0, 1], [1, 0, 1]) == (0, 0, 1.0)


def test_holm_matches_statsmodels():
    p = [0.01, 0.04, 0.03, 0.005, 0.5, 0.2]
    expected = multipletests(p, method="holm")[1]
    np.testing.assert_allclose(holm(p), expected, rtol=1e-12)
    assert holm([]).size == 0


def test_bootstrap_degenerate_and_single_seed():
    est = hierarchical_bootstrap([np.ones(30), np.ones(30)])
    assert (est.value, est.low, est.high) == (1.0, 1.0, 1.0)
    # one seed: the trial-level percentile bootstrap of a proportion (about p +- 1.96 sqrt(pq/n))
    est = hierarchical_bootstrap([np.r_[np.ones(25), np.zeros(25)]], n_boot=20000)
    assert est.value == 0.5
    half = 1.96 * np.sqrt(0.25 / 50)
    assert est.low == pytest.approx(0.5 - half, abs=0.03)
    assert est.high == pytest.approx(0.5 + half, abs=0.03)


def test_between_seed_variance_widens_the_interval():
    """Three seeds at 10 / 50 / 90 %: pooling trials would hide the seed-to-seed spread."""
    seeds = [np.r_[np.ones(k), np.zeros(50 - k)] for k in (5, 25, 45)]
    hier = hierarchical_bootstrap(seeds)
    pooled = hierarchical_bootstrap([np.concatenate(seeds)])
    assert hier.value == pytest.approx(0.5)
    assert (hier.high - hier.low) > 2 * (pooled.high - pooled.low)


def test_paired_bootstrap_of_identical_settings_is_zero():
    rng = np.random.default_rng(0)
    a = [rng.random(50) < 0.5 for _ in range(3)]
    est = paired_bootstrap(a, a)
    assert (est.value, est.low, est.high) == (0.0, 0.0, 0.0)
    b = [np.zeros(50) for _ in range(3)]
    diff = paired_bootstrap(a, b)
    assert diff.value == pytest.approx(np.mean([x.mean() for x in a]))
    assert diff.low > 0
    with pytest.raises(ValueError, match="same trials"):
        paired_bootstrap(a, [np.zeros(49)] * 3)


def test_overlap():
    assert Estimate(0.5, 0.4, 0.6).overlaps(Estimate(0.7, 0.6, 0.8))
    assert not Estimate(0.5, 0.4, 0.59).overlaps(Estimate(0.7, 0.6, 0.8))
