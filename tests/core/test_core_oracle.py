"""The vectorised scoring matches the literal per-frame oracle (tests/core/oracle.py) to 1e-9."""

from __future__ import annotations

import numpy as np
import oracle
import pytest
import synthetic as syn

from csdw_core.calibration import _LagCorr, calibrate
from csdw_core.config import CsdwConfig
from csdw_core.episodes import Episode
from csdw_core.scoring import channel_scores, score_episode

VARIANTS = {
    "default": {},
    "cut_end": {"episode_end": "cut"},
    "literal": {
        "unresolved": "literal",
        "rate_discount": "rational",
        "cue_scale_values": "positive",
        "noise_floor": "jitter",
        "response_time": "change_xcorr",
        "response_lag": "argmax",
    },
    "mean_pool_mean_spread": {"pool": "mean", "spread": "mean", "m": 2, "gamma": 0.5},
    "rms_no_spread": {"pool": "rms", "spread": "none", "k_bar": 3},
    "wide": {"m": 4, "k_bar": 6, "profile_weights": (0.2, 0.5, 0.3)},
}


def _dataset():
    """Leader/follower episodes (7 channels, mixed k, a flipped gripper) plus a wall channel set."""
    return [syn.leader_follower(160, seed=s, hold_frames=20, grasp_at=60)[0] for s in range(3)]


@pytest.fixture(scope="module", params=list(VARIANTS))
def setup(request):
    cfg = CsdwConfig(**VARIANTS[request.param])
    eps = _dataset()
    cal = calibrate(eps, syn.LEADER_FOLLOWER_NAMES, [False] * 6 + [True], syn.FPS, cfg)
    return cfg, cal, eps


def test_frame_scores_match_oracle(setup):
    cfg, cal, eps = setup
    ep = eps[1]
    got = score_episode(ep, cal, cfg)
    want = oracle.oracle_frames(ep.command, ep.state, cal, cfg)
    for name in ("X", "E", "r", "C_r", "C_l", "C_e", "score", "weight"):
        np.testing.assert_allclose(
            getattr(got, name), np.array(want[name]), rtol=0, atol=1e-9, err_msg=name
        )
    # not a vacuous match: the episode has scored frames and weights above 1
    assert got.X.max() > 0.1 and got.weight.max() > 1.1


def test_channel_scores_match_oracle_on_wall_and_short_episodes(setup):
    cfg, cal, eps = setup
    rng = np.random.default_rng(0)
    u_w, s_w = syn.against_wall(40, k=3, wall=0.5, release_at=30, start=5, ramp=8)
    lo, hi = cal.channels[0].lo_command, cal.channels[0].hi_command
    command = np.repeat(lo + (hi - lo) * u_w, 7, axis=1) + rng.normal(0, 0.01, (40, 7))
    state = eps[0].state[:40].copy()
    state[:, 0] = lo + (hi - lo) * s_w[:, 0]
    for t_len in (40, 5, 2):
        ep = Episode(episode_index=9, command=command[:t_len], state=state[:t_len])
        got = channel_scores(ep, cal, cfg)
        if t_len == 40:  # the wall channel is scored: the comparison is not vacuous
            assert got.X[:, 0].max() > 0.3 and got.E[:, 0].max() > 0.1
        u, s = oracle.oracle_streams(ep.command, ep.state, cal)
        for t in range(t_len):
            for j, ch in enumerate(cal.channels):
                want = oracle.oracle_channel(u[:, j], s[:, j], t, ch, cfg)
                np.testing.assert_allclose(
                    [got.X[t, j], got.E[t, j], got.r[t, j]],
                    want,
                    rtol=0,
                    atol=1e-9,
                    err_msg=f"T={t_len} t={t} j={j}",
                )
    assert got.X.shape == (2, 7)


def test_lag_correlation_matches_pearson_oracle():
    eps = _dataset()[:1]
    lc = _LagCorr(np.arange(1, 8), 7)
    lc.add(eps[0].command, eps[0].state)
    corr = lc.corr()
    for i, k in enumerate(range(1, 8)):
        for j in range(7):
            want = oracle.oracle_lag_corr(eps[0].command[:, j], eps[0].state[:, j], k)
            assert corr[i, j] == pytest.approx(want, abs=1e-9)
