"""Targets of the four settings (DESIGN 3.4): State, Hybrid, Command."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic as syn

from csdw_core.calibration import calibrate
from csdw_core.config import CsdwConfig
from csdw_core.errors import DatasetError
from csdw_core.labels import build_targets, hybrid_mask, hybrid_threshold
from csdw_core.scoring import score_episode

K = 3


@pytest.fixture(scope="module")
def setup():
    """Two arm joints (one flipped, other units) and a gripper in metres; action has an extra coord."""
    rng = np.random.default_rng(0)
    eps = []
    for i in range(4):
        u = syn.reaching(200, 3, rng)
        s = syn.delayed(u, K) + rng.normal(0, 0.001, u.shape)
        s[:, 1] = 2.0 - 3.0 * s[:, 1]  # flipped polarity, other units
        s[:, 2] = 0.04 * (1.0 - s[:, 2])  # gripper opening in metres
        eps.append(syn.episode(i, u, s))
    cfg = CsdwConfig()
    cal = calibrate(eps, ["a", "b", "gripper"], [False, False, True], 30.0, cfg)
    return cfg, cal, eps


def _full_vectors(ep):
    """Action (T, 4): channels 0..2 at coords [2, 0, 3], coord 1 unpaired; state (T, 5)."""
    t_len = ep.num_frames
    command = np.zeros((t_len, 4))
    command[:, [2, 0, 3]] = ep.command
    command[:, 1] = np.linspace(-1, 1, t_len)
    state = np.full((t_len, 5), 7.0)
    state[:, [4, 1, 0]] = ep.state
    return command, state, [2, 0, 3], [4, 1, 0]


def test_state_targets_are_future_states_in_command_units(setup):
    cfg, cal, eps = setup
    ep = eps[0]
    assert [c.response_frames for c in cal.channels[:2]] == [K, K]
    assert cal.channels[1].polarity == -1 and cal.channels[0].shared_range
    command, state, ci, si = _full_vectors(ep)
    score = score_episode(ep, cal, cfg).score
    tg = build_targets(command, state, ci, si, [False, False, True], cal, score, 0.5)
    t_len = ep.num_frames
    later = np.minimum(np.arange(t_len) + K, t_len - 1)
    # shared-range arm channel: the raw future state itself
    np.testing.assert_allclose(tg.state[:, 2], ep.state[later, 0].astype(np.float32), atol=1e-6)
    # flipped channel mapped back into command units: ~ the command K frames... later state
    ch = cal.channels[1]
    s_cal = 1.0 - (ep.state[later, 1] - ch.lo_state) / (ch.hi_state - ch.lo_state)
    want = ch.lo_command + s_cal * (ch.hi_command - ch.lo_command)
    np.testing.assert_allclose(tg.state[:, 0], want, atol=1e-5)
    # a delayed-by-K state shifted by K is the command again (up to noise and the end clamp)
    assert np.abs(tg.state[: t_len - K, 0] - ep.command[: t_len - K, 1]).max() < 0.02
    # the end is clamped at the last frame
    assert tg.state[-1, 0] == pytest.approx(want[-1]) and later[-1] == t_len - 1
    # gripper and the unpaired coordinate keep their commands in every setting
    for arr in (tg.state, tg.hybrid, tg.command):
        np.testing.assert_array_equal(arr[:, 3], command[:, 3].astype(np.float32))
        np.testing.assert_array_equal(arr[:, 1], command[:, 1].astype(np.float32))
    assert tg.command.dtype == tg.state.dtype == tg.hybrid.dtype == np.float32
    np.testing.assert_array_equal(tg.command, command.astype(np.float32))


def test_hybrid_uses_commands_at_or_above_threshold(setup):
    _, cal, eps = setup
    ep = eps[1]
    command, state, ci, si = _full_vectors(ep)
    t_len = ep.num_frames
    score = np.linspace(0.0, 1.0, t_len)
    thr = hybrid_threshold([score], 60.0)
    tg = build_targets(command, state, ci, si, [False, False, True], cal, score, thr)
    assert tg.hybrid_mask.dtype == bool
    np.testing.assert_array_equal(tg.hybrid_mask, score >= thr)
    assert tg.hybrid_mask.mean() == pytest.approx(0.4, abs=0.01)
    np.testing.assert_array_equal(tg.hybrid[tg.hybrid_mask], tg.command[tg.hybrid_mask])
    np.testing.assert_array_equal(tg.hybrid[~tg.hybrid_mask], tg.state[~tg.hybrid_mask])
    assert not np.array_equal(tg.state[:, 2], tg.command[:, 2])


def test_hybrid_threshold_zero_keeps_state_on_zero_scores():
    score = np.array([0.0, 0.0, 0.0, 0.0, 0.2, 0.5])
    thr = hybrid_threshold([score[:2], score[2:]], 60.0)
    assert thr == 0.0
    np.testing.assert_array_equal(hybrid_mask(score, thr), [False] * 4 + [True, True])
    np.testing.assert_array_equal(hybrid_mask(score, thr, positive_only=False), [True] * 6)
    assert hybrid_threshold([], 60.0) == 0.0


def test_bad_indices_and_shapes_are_typed_errors(setup):
    _, cal, eps = setup
    command, state, ci, si = _full_vectors(eps[0])
    score = np.zeros(len(command))
    with pytest.raises(DatasetError, match="state_index") as info:
        build_targets(command, state, ci, [4, 1, 9], [False] * 3, cal, score, 0.0, episode=3)
    assert info.value.episode == 3 and info.value.field == "state_index"
    with pytest.raises(DatasetError, match="3 entries"):
        build_targets(command, state, ci[:2], si[:2], [False] * 2, cal, score, 0.0)
    with pytest.raises(DatasetError, match="score"):
        build_targets(command, state, ci, si, [False] * 3, cal, score[:-1], 0.0)
    with pytest.raises(DatasetError, match="same T"):
        build_targets(command, state[:-1], ci, si, [False] * 3, cal, score, 0.0)
