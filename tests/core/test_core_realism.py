"""Weights concentrate where the paper says (DESIGN 3.5): a realistic leader/follower episode."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic as syn

from csdw_core.calibration import calibrate
from csdw_core.config import CsdwConfig
from csdw_core.scoring import score_episode

GRIPPERS = [False] * 6 + [True]


@pytest.fixture(scope="module")
def calibrated():
    cfg = CsdwConfig()
    train = [syn.leader_follower(600, seed=s)[0] for s in range(6)]
    return cfg, calibrate(train, syn.LEADER_FOLLOWER_NAMES, GRIPPERS, syn.FPS, cfg)


def test_calibration_sees_the_realistic_streams(calibrated):
    _, cal = calibrated
    arm, grip = cal.channels[:6], cal.channels[6]
    # a first-order lag (tau 3 frames) + 1 frame latency catches up after ~4.5 frames
    assert all(c.response_frames == 5 and c.shared_range and c.polarity == 1 for c in arm)
    # the 0.01 rad steady offset and the quantised encoders are inside the noise floor
    assert all(c.noise_floor >= 0.9 * 0.01 / (c.hi_command - c.lo_command) for c in arm)
    assert all(c.noise_quantum > 0 for c in arm)
    # gripper: command [0, 1] closed=1 vs finger opening in metres: own ranges, flipped
    assert not grip.shared_range and grip.polarity == -1


@pytest.mark.parametrize("seed", [100, 101, 102])
def test_gripper_hold_outranks_free_reaching(calibrated, seed):
    cfg, cal = calibrated
    ep, hold, free = syn.leader_follower(600, seed=seed)
    w = score_episode(ep, cal, cfg).weight
    assert hold.sum() >= 25 and free.sum() >= 300
    # every hold frame ranks above 90% of the free-reaching frames
    assert w[hold].min() > np.percentile(w[free], 90)
    assert np.median(w[free]) <= 1.1
    assert np.median(w[hold]) >= 1.2


def test_literal_reading_weights_free_reaching_more(calibrated):
    """DESIGN 3.5: the literal reading spreads weight over free reaching; the default does not."""
    cfg, cal = calibrated
    literal = CsdwConfig(
        response_time="change_xcorr",
        response_lag="argmax",
        unresolved="literal",
        cue_scale_values="positive",
        rate_discount="rational",
    )
    train = [syn.leader_follower(600, seed=s)[0] for s in range(6)]
    cal_lit = calibrate(train, syn.LEADER_FOLLOWER_NAMES, GRIPPERS, syn.FPS, literal)
    ep, _, free = syn.leader_follower(600, seed=100)
    w_default = score_episode(ep, cal, cfg).weight
    w_literal = score_episode(ep, cal_lit, literal).weight
    assert np.mean(w_literal[free] > 1.2) > np.mean(w_default[free] > 1.2) + 0.2
