"""Issue 10 item 11: plot-episode readable for many channels; coefficients from CsdwConfig."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from lerobot_builders import tracking_episode

import csdw_core.plots as plots
from csdw_core.config import CsdwConfig
from csdw_core.episodes import Episode
from csdw_core.errors import DatasetError

ARMS = [f"{a}_{j}" for a in ("left", "right") for j in ("j1", "j2", "j3", "j4", "j5", "j6")]
NAMES26 = [*ARMS, "left_gripper", "right_gripper", *[f"torso_{i}" for i in range(12)]]


def _frame_scores(t, rng):
    c = rng.uniform(0, 1, size=(t, 3))
    score = np.clip(c @ np.array([0.5, 0.25, 0.25]), 0, 1)
    return pd.DataFrame({"C_r": c[:, 0], "C_l": c[:, 1], "C_e": c[:, 2], "weight": 1 + score})


@pytest.fixture
def captured(monkeypatch):
    figs = []

    def keep(fig, out_path, overwrite):
        figs.append(fig)
        return out_path

    monkeypatch.setattr(plots, "_save", keep)
    return figs


def test_26_channels_filter_shared_scales_strip_and_legends_outside(captured, tmp_path):
    rng = np.random.default_rng(0)
    t = 120
    cmd = rng.normal(size=(t, 26)) * np.linspace(0.1, 3, 26)
    contrib = rng.uniform(0, 0.75, size=(t, 26))
    plots.plot_episode.__wrapped__(
        cmd,
        cmd + 0.01,
        NAMES26,
        _frame_scores(t, rng),
        tmp_path / "p.png",
        contributions=contrib,
        channels=["left_*"],
        title="ep 0",
        fps=30,
    )
    fig = captured[0]
    small = [ax for ax in fig.axes if ax.get_title(loc="left") in NAMES26]
    assert [ax.get_title(loc="left") for ax in small] == [
        n for n in NAMES26 if n.startswith("left_")
    ]
    joints = [ax for ax in small if "gripper" not in ax.get_title(loc="left")]
    assert len({ax.get_ylim() for ax in joints}) == 1  # one y-scale for the left arm's joints
    strip = [ax for ax in fig.axes if ax.get_ylabel() == "channel"]
    assert len(strip) == 1 and [t.get_text() for t in strip[0].get_yticklabels()] == NAMES26
    weight_ax = next(ax for ax in fig.axes if ax.get_ylabel() == "w_t")
    leg = weight_ax.get_legend()
    assert leg.get_bbox_to_anchor().x0 >= weight_ax.get_window_extent().x1 - 1  # right of the data
    assert fig.get_layout_engine() is not None  # constrained layout: no empty band under the title


def test_stack_uses_the_configured_profile_weights(captured, tmp_path, monkeypatch):
    seen = {}
    real = plots.plt.Axes.stackplot

    def spy(self, x, *ys, **kw):
        seen["ys"] = ys
        return real(self, x, *ys, **kw)

    monkeypatch.setattr(plots.plt.Axes, "stackplot", spy)
    rng = np.random.default_rng(1)
    df = _frame_scores(50, rng)
    cmd = rng.normal(size=(50, 3))
    plots.plot_episode.__wrapped__(
        cmd,
        cmd,
        ["a", "b", "c"],
        df,
        tmp_path / "p.png",
        gamma=2.0,
        profile_weights=(0.2, 0.3, 0.5),
    )
    for got, col, a in zip(seen["ys"][1:], ("C_r", "C_l", "C_e"), (0.2, 0.3, 0.5), strict=True):
        np.testing.assert_allclose(got, 2.0 * a * df[col].to_numpy())
    labels = [t.get_text() for t in captured[0].axes[-1].get_legend().get_texts()]
    assert any("0.2·C_r" in s for s in labels)


def test_unknown_channel_pattern_lists_the_channels():
    with pytest.raises(DatasetError, match="matches no channel"):
        plots.select_channels(["a", "b"], ["z*"])


def test_contributions_point_at_the_lagging_channel():
    from csdw_core.calibration import calibrate

    cfg = CsdwConfig()
    eps = []
    for i in range(3):
        ep = tracking_episode(300, 3, seed=i, lag=2)
        u, s = ep["action"], ep["observation.state"].copy()
        s[150:200, 1] = s[149, 1]  # channel 1 stalls for 50 frames: delayed progress
        eps.append(Episode(episode_index=i, command=u, state=s))
    calib = calibrate(eps, ["x", "y", "z"], [False] * 3, 30, cfg)
    contrib = plots.channel_contributions(eps[0].command, eps[0].state, calib, cfg)
    assert contrib.shape == (300, 3)
    a_r, a_l, _ = cfg.profile_weights
    assert contrib.min() >= 0 and contrib.max() <= a_r + a_l + 1e-12
    stall = contrib[160:200]
    assert (stall.argmax(axis=1) == 1).mean() > 0.8
