"""Training curves go to MLflow as at most MAX_CURVE_POINTS window means per metric."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from flows.tracking import curve_points


def _curve(n: int) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    return pd.DataFrame(
        {"step": np.arange(1, n + 1), "loss": rng.random(n), "lr": np.linspace(0, 1, n)}
    )


def test_a_short_curve_is_logged_step_by_step():
    c = _curve(12)
    points = curve_points(c, max_points=1000)
    assert [s for s, _ in points] == list(range(1, 13))
    assert [m["train/loss"] for _, m in points] == c["loss"].tolist()


@pytest.mark.parametrize("n", [1001, 2500, 32000])
def test_a_long_curve_becomes_window_means_ending_at_the_last_step(n):
    c = _curve(n)
    points = curve_points(c, max_points=1000)
    every = math.ceil(n / 1000)
    assert len(points) == math.ceil(n / every) <= 1000
    assert points[-1][0] == n  # the final step is always a point
    for i in (0, len(points) // 2, len(points) - 1):  # each point: its window's mean
        step, metrics = points[i]
        window = c.iloc[i * every : (i + 1) * every]
        assert step == window["step"].max()
        assert metrics["train/loss"] == pytest.approx(window["loss"].mean(), rel=1e-12)
        assert metrics["train/lr"] == pytest.approx(window["lr"].mean(), rel=1e-12)


def test_empty_curve_and_bad_limit():
    assert curve_points(_curve(0)) == []
    with pytest.raises(ValueError, match="max_points"):
        curve_points(_curve(5), max_points=0)
