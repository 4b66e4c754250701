"""Known-answer episodes (issue 2): wall, release, prompt tracking, pure noise, delay k."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic as syn

from csdw_core.calibration import NoActiveChannelError, calibrate
from csdw_core.config import CsdwConfig
from csdw_core.episodes import Episode
from csdw_core.scoring import channel_scores, score_episode

CFG = CsdwConfig()
K = 4


@pytest.fixture(scope="module")
def calib():
    """Calibration from prompt-tracking training episodes (one channel, delay K, noise 0.002)."""
    eps = syn.tracking_episodes(8, 300, 1, k=K, noise=0.002, seed=3)
    return calibrate(eps, ["joint"], [False], syn.FPS, CFG)


@pytest.mark.parametrize("k", [1, 3, 7, 12])
def test_delayed_state_gives_response_time_k(k):
    eps = syn.tracking_episodes(4, 300, 3, k=k, noise=0.001, seed=k)
    cal = calibrate(eps, ["a", "b", "c"], [False] * 3, syn.FPS, CFG)
    assert [c.response_frames for c in cal.channels] == [k, k, k]
    assert cal.channels[0].response_s == pytest.approx(k / syn.FPS)
    assert cal.k_bar == k
    assert all(c.polarity == 1 and c.shared_range for c in cal.channels)


def test_delayed_state_literal_change_lag_also_finds_pure_delay():
    eps = syn.tracking_episodes(4, 300, 2, k=5, noise=0.0, seed=2)
    cfg = CsdwConfig(response_time="change_xcorr", response_lag="argmax")
    cal = calibrate(eps, ["a", "b"], [False, False], syn.FPS, cfg)
    assert [c.response_frames for c in cal.channels] == [5, 5]


def _wall_scores(calib, release_at=None):
    u, s = syn.against_wall(200, k=K, wall=0.5, release_at=release_at)
    ep = Episode(episode_index=0, command=u, state=s)
    return channel_scores(ep, calib, CFG), score_episode(ep, calib, CFG)


def test_held_against_wall_has_high_unfulfilled_and_corrected_effort(calib):
    cs, fs = _wall_scores(calib)
    # after the ramp (frames 40-60) the state sits at the wall: gap 0.4 raw, held
    hold = slice(70, 190)
    X, E = cs.X[hold, 0], cs.E[hold, 0]
    assert X.min() > 0.8
    # a persistent residual (h = 1) keeps E ~ X (paper: "the held command preserves h, E ~ X")
    assert np.all(E >= 0.98 * X)
    assert np.all(cs.h[hold, 0] > 0.97)  # noise only
    assert fs.C_l[hold].min() > 0.9
    assert fs.weight[hold].min() >= 1.2


def test_released_command_attenuates_corrected_effort(calib):
    release = 120
    held, _ = _wall_scores(calib)
    rel, _ = _wall_scores(calib, release_at=release)
    k = calib.channels[0].response_frames
    m = CFG.m
    # frames whose response interval ends before the release but whose later window sees it
    t = np.arange(release - m * k // 2, release - k)
    assert len(t) >= 2
    np.testing.assert_allclose(rel.X[t, 0], held.X[t, 0], rtol=1e-12)
    assert np.all(held.E[t, 0] > 0.8)
    assert np.all(rel.E[t, 0] < 0.7 * held.E[t, 0])
    assert np.all(rel.h[t, 0] < held.h[t, 0])


def test_prompt_tracking_weights_near_one(calib):
    ep = syn.tracking_episodes(1, 600, 1, k=K, noise=0.002, seed=99)[0]
    fs = score_episode(ep, calib, CFG)
    assert np.median(fs.weight) == 1.0
    assert np.percentile(fs.weight, 95) <= 1.05
    assert fs.X.max() < 0.05


def test_pure_sensor_noise_gets_weight_exactly_one(calib):
    rng = np.random.default_rng(7)
    u = np.full((600, 1), 0.47)
    s = u + rng.normal(0.0, 0.002, size=u.shape)
    fs = score_episode(Episode(episode_index=5, command=u, state=s), calib, CFG)
    assert np.all(fs.weight == 1.0)
    assert np.all(fs.X == 0.0) and np.all(fs.score == 0.0)


def test_noise_only_dataset_is_refused_naming_each_channels_reason():
    rng = np.random.default_rng(1)
    eps = [
        Episode(
            episode_index=i,
            command=np.full((100, 2), 0.3),
            state=np.column_stack([0.3 + rng.normal(0, 0.01, 100), rng.normal(0, 1, 100)]),
        )
        for i in range(3)
    ]
    with pytest.raises(NoActiveChannelError, match="no paired channel is active") as info:
        calibrate(eps, ["a", "b"], [False, False], syn.FPS, CFG)
    assert sorted(info.value.reasons) == ["a", "b"]
    assert all(r.startswith("constant command") for r in info.value.reasons.values())
    assert info.value.field == "action" and info.value.exit_code == 2


def test_noise_only_channel_beside_a_tracking_one_is_inactive_and_scores_zero():
    rng = np.random.default_rng(1)
    track = syn.tracking_episodes(3, 100, 1, k=2, seed=5)
    eps = [
        Episode(
            episode_index=i,
            command=np.column_stack([ep.command[:, 0], np.full(100, 0.3)]),
            state=np.column_stack([ep.state[:, 0], 0.3 + rng.normal(0, 0.01, 100)]),
        )
        for i, ep in enumerate(track)
    ]
    cal = calibrate(eps, ["a", "b"], [False, False], syn.FPS, CFG)
    assert cal.inactive == ["b"] and cal.channels[0].active
    assert cal.inactive_reasons["b"].startswith("constant command")
    assert channel_scores(eps[0], cal, CFG).X[:, 1].max() == 0.0


def test_wall_outweighs_tracking(calib):
    _, wall = _wall_scores(calib)
    track = score_episode(syn.tracking_episodes(1, 200, 1, k=K, seed=5)[0], calib, CFG)
    assert wall.weight.mean() > track.weight.mean() + 0.1
