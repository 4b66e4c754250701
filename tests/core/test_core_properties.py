"""Property tests (hypothesis): weight bounds, unit and polarity invariance, no NaN, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic as syn
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from csdw_core.calibration import NoActiveChannelError, calibrate
from csdw_core.config import CsdwConfig
from csdw_core.episodes import Episode, ShortEpisodeWarning
from csdw_core.errors import DatasetError
from csdw_core.scoring import channel_scores, score_episode

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NAMES = ["arm_a", "arm_b", "gripper"]
GRIP = [False, False, True]


def _episodes(seed: int, num: int = 3, t_len: int = 120, *, wall: bool = True) -> list[Episode]:
    """Arm channels tracking with a lag (one partly against a wall) and a flipped gripper."""
    rng = np.random.default_rng(seed)
    eps = []
    for i in range(num):
        u = syn.reaching(t_len, 3, rng, move=(8, 30), hold=(3, 20))
        k = int(rng.integers(1, 6))
        s = syn.delayed(u, k) + rng.normal(0, 0.003, u.shape)
        if wall:
            s[:, 0] = np.minimum(s[:, 0], rng.uniform(0.4, 0.8))
        s[:, 2] = 0.04 * (1.0 - np.minimum(syn.delayed(u[:, 2:], k)[:, 0], 0.7))  # metres
        eps.append(Episode(episode_index=i, command=u, state=s))
    return eps


@SETTINGS
@given(
    seed=st.integers(0, 10_000),
    gamma=st.floats(0.0, 5.0),
    pool=st.sampled_from(["max", "mean", "rms"]),
    end=st.sampled_from(["unscored", "cut"]),
    spread=st.sampled_from(["max", "mean", "none"]),
)
def test_weights_bounded(seed, gamma, pool, end, spread):
    cfg = CsdwConfig(pool=pool, episode_end=end, gamma=gamma, spread=spread)
    eps = _episodes(seed)
    cal = calibrate(eps, NAMES, GRIP, 30.0, cfg)
    for ep in eps:
        fs = score_episode(ep, cal, cfg)
        for name in ("X", "E", "r", "C_r", "C_l", "C_e", "score", "weight"):
            assert np.all(np.isfinite(getattr(fs, name))), name
        assert np.all(fs.weight >= 1.0) and np.all(fs.weight <= 1.0 + gamma)
        assert np.all((fs.score >= 0) & (fs.score <= 1))


def _weights(eps, cfg):
    cal = calibrate(eps, NAMES, GRIP, 30.0, cfg)
    return [score_episode(ep, cal, cfg).weight for ep in eps], cal


def _transformed(eps, j, a_u, b_u, a_s, b_s):
    out = []
    for ep in eps:
        u, s = ep.command.copy(), ep.state.copy()
        u[:, j] = a_u * u[:, j] + b_u
        s[:, j] = a_s * s[:, j] + b_s
        out.append(Episode(episode_index=ep.episode_index, command=u, state=s))
    return out


@SETTINGS
@given(
    seed=st.integers(0, 10_000),
    a=st.floats(0.01, 100.0),
    b=st.floats(-100.0, 100.0),
    a2=st.floats(0.01, 100.0),
    b2=st.floats(-10.0, 10.0),
)
def test_weights_invariant_under_affine_change_of_units(seed, a, b, a2, b2):
    cfg = CsdwConfig()
    eps = _episodes(seed)
    base, cal0 = _weights(eps, cfg)
    assert max(w.max() for w in base) > 1.0  # something to compare
    # an arm channel in new units (same for both streams: shared range) ...
    w1, cal1 = _weights(_transformed(eps, 0, a, b, a, b), cfg)
    # ... and the gripper with each stream in its own new units (per-stream ranges)
    w2, _ = _weights(_transformed(eps, 2, a, b, a2, b2), cfg)
    assert cal1.channels[0].shared_range == cal0.channels[0].shared_range
    for w0, wa, wb in zip(base, w1, w2, strict=True):
        np.testing.assert_allclose(wa, w0, rtol=0, atol=1e-6)
        np.testing.assert_allclose(wb, w0, rtol=0, atol=1e-6)


@SETTINGS
@given(seed=st.integers(0, 10_000), a=st.floats(0.01, 100.0), b=st.floats(-10.0, 10.0))
# Found by hypothesis: 1 - S leaves sub-precision changes where S held exactly still,
# which the response rate used to count as motion.
@example(seed=2500, a=1.0, b=1.0)
def test_weights_invariant_under_flipped_state_polarity(seed, a, b):
    eps = _episodes(seed)
    # the gripper (per-stream ranges by default): S -> b - a S
    cfg = CsdwConfig()
    base, cal0 = _weights(eps, cfg)
    flipped, cal1 = _weights(_transformed(eps, 2, 1.0, 0.0, -a, b), cfg)
    assert cal0.channels[2].polarity == -cal1.channels[2].polarity
    for w0, w1 in zip(base, flipped, strict=True):
        np.testing.assert_allclose(w1, w0, rtol=0, atol=1e-6)
    # an arm channel flips the same way once its streams have their own ranges
    cfg_ps = CsdwConfig(range_mode="per_stream")
    base_ps, _ = _weights(eps, cfg_ps)
    flipped_ps, cal2 = _weights(_transformed(eps, 1, 1.0, 0.0, -a, b), cfg_ps)
    assert cal2.channels[1].polarity == -1
    for w0, w1 in zip(base_ps, flipped_ps, strict=True):
        np.testing.assert_allclose(w1, w0, rtol=0, atol=1e-6)


@SETTINGS
@given(seed=st.integers(0, 10_000), const=st.floats(-5.0, 5.0), t_len=st.integers(2, 6))
def test_no_nan_on_constant_channels_and_two_frame_episodes(seed, const, t_len):
    eps = _episodes(seed, wall=False)
    for ep in eps:  # channel 1 constant in both streams
        ep.command[:, 1] = const
        ep.state[:, 1] = const
    cfg = CsdwConfig(episode_end="cut")
    cal = calibrate(eps, NAMES, GRIP, 30.0, cfg)
    assert "arm_b" in cal.inactive
    rng = np.random.default_rng(seed)
    short = Episode(episode_index=7, command=rng.random((t_len, 3)), state=rng.random((t_len, 3)))
    for ep in [*eps, short]:
        for c in (cfg, CsdwConfig()):
            cs = channel_scores(ep, cal, c)
            fs = score_episode(ep, cal, c)
            for arr in (cs.X, cs.E, cs.r, fs.weight, fs.C_e):
                assert np.all(np.isfinite(arr))
            assert np.all(cs.X[:, 1] == 0)


def test_all_constant_dataset_is_refused_and_two_frame_episodes_are_skipped():
    const = [
        Episode(episode_index=i, command=np.ones((5, 2)), state=np.ones((5, 2))) for i in range(2)
    ]
    with pytest.raises(NoActiveChannelError) as info:
        calibrate(const, ["a", "b"], [False, True], 30.0, CsdwConfig())
    assert set(info.value.reasons) == {"a", "b"}
    two = [
        Episode(episode_index=i, command=np.ones((2, 2)), state=np.ones((2, 2))) for i in range(2)
    ]
    with pytest.warns(ShortEpisodeWarning), pytest.raises(DatasetError, match="shorter than 3"):
        calibrate(two, ["a", "b"], [False, True], 30.0, CsdwConfig())


@pytest.mark.parametrize("t_len", [1, 2])
def test_short_episodes_are_skipped_in_calibration_with_a_count(t_len):
    eps = _episodes(0)
    short = Episode(episode_index=42, command=np.zeros((t_len, 3)), state=np.zeros((t_len, 3)))
    with pytest.warns(ShortEpisodeWarning, match="skipped 1 episode"):
        cal = calibrate([*eps, short], NAMES, GRIP, 30.0, CsdwConfig())
    assert cal.skipped_episodes == [42] and 42 not in cal.episodes
    assert cal == calibrate(eps, NAMES, GRIP, 30.0, CsdwConfig()).model_copy(
        update={"skipped_episodes": [42]}
    )


def test_one_frame_episode_is_a_typed_error_in_scoring():
    eps = _episodes(0)
    one = Episode(episode_index=42, command=np.zeros((1, 3)), state=np.zeros((1, 3)))
    cal = calibrate(eps, NAMES, GRIP, 30.0, CsdwConfig())
    with pytest.raises(DatasetError, match="shorter than two frames") as info:
        score_episode(one, cal, CsdwConfig())
    assert info.value.episode == 42 and info.value.field == "action"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("stream", ["command", "state"])
def test_non_finite_values_are_typed_errors(bad, stream):
    eps = _episodes(1)
    cal = calibrate(eps, NAMES, GRIP, 30.0, CsdwConfig())
    ep = eps[0]
    getattr(ep, stream)[17, 2] = bad
    field = "action[2]" if stream == "command" else "observation.state[2]"
    for call in (
        lambda: score_episode(ep, cal, CsdwConfig()),
        lambda: calibrate(eps, NAMES, GRIP, 30.0, CsdwConfig()),
    ):
        with pytest.raises(DatasetError, match="frame 17") as info:
            call()
        assert info.value.episode == 0 and info.value.field == field


def test_zero_paired_channels_and_channel_mismatch_are_typed_errors():
    empty = Episode(episode_index=3, command=np.zeros((10, 0)), state=np.zeros((10, 0)))
    with pytest.raises(DatasetError, match="zero paired channels"):
        calibrate([empty], [], [], 30.0, CsdwConfig())
    with pytest.raises(DatasetError, match="zero paired channels") as info:
        calibrate([empty], ["a"], [False], 30.0, CsdwConfig())
    assert info.value.episode == 3
    eps = _episodes(2)
    cal = calibrate(eps, NAMES, GRIP, 30.0, CsdwConfig())
    two = Episode(episode_index=4, command=np.zeros((10, 2)), state=np.zeros((10, 2)))
    with pytest.raises(DatasetError, match="calibration has 3"):
        score_episode(two, cal, CsdwConfig())
    with pytest.raises(DatasetError, match="no training episodes"):
        calibrate([], NAMES, GRIP, 30.0, CsdwConfig())
