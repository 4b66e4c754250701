"""The compiled scoring engine (numba) gives the numpy engine's values, to the last bit.

The numpy engine is the per-offset vector loop that scoring used before issue 16 (and
that ``test_core_oracle.py`` checks against the literal per-frame oracle); here every
channel field and frame value of the compiled loop is compared with it on the
synthetic bimanual data, short episodes (``T`` below the windows), constant and
inactive channels, and every scoring variant of the config.
"""

from __future__ import annotations

import numpy as np
import pytest
import synthetic as syn

from csdw_core import scoring
from csdw_core.calibration import calibrate
from csdw_core.calibration_model import calibrated_streams
from csdw_core.config import CsdwConfig
from csdw_core.episodes import Episode
from csdw_core.scoring import _CHANNEL_FIELDS, channel_scores, score_episode

VARIANTS = {
    "default": {},
    "cut_end": {"episode_end": "cut"},
    "literal": {"unresolved": "literal", "rate_discount": "rational"},
    "mean_pool": {"pool": "mean", "spread": "mean", "m": 2},
    "rms_m1": {"pool": "rms", "m": 1, "k_bar": 3},
    "wide_cut": {"m": 4, "episode_end": "cut", "rate_discount": "rational"},
}
FRAME_FIELDS = ("X", "E", "r", "C_r", "C_l", "C_e", "score", "weight")
NAMES = [f"{arm}_{n}" for arm in ("left", "right") for n in syn.LEADER_FOLLOWER_NAMES]


def _bimanual(index: int, num_frames: int) -> Episode:
    left, _, _ = syn.leader_follower(num_frames, seed=2 * index, hold_frames=20, grasp_at=60)
    right, _, _ = syn.leader_follower(num_frames, seed=2 * index + 1)
    return Episode(
        episode_index=index,
        command=np.hstack([left.command, right.command]),
        state=np.hstack([left.state, right.state]),
    )


@pytest.fixture(scope="module", params=list(VARIANTS))
def setup(request):
    cfg = CsdwConfig(**VARIANTS[request.param])
    eps = [_bimanual(i, 240) for i in range(3)]
    grippers = [n.endswith("gripper") for n in NAMES]
    return cfg, calibrate(eps, NAMES, grippers, syn.FPS, cfg), eps


def _assert_same(a, b, fields, what):
    for name in fields:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape, (what, name)
        np.testing.assert_array_equal(x, y, err_msg=f"{what}: {name}")


def _edge_episodes(eps: list[Episode]) -> list[Episode]:
    """Short episodes (T = 2 .. past the windows), a constant channel, a reversed one."""
    ep = eps[0]
    out = [
        Episode(episode_index=100 + t, command=ep.command[:t], state=ep.state[:t])
        for t in (2, 3, 4, 5, 6, 7, 9, 12, 16, 31)
    ]
    const = ep.command.copy(), ep.state.copy()
    const[0][:, 2] = const[0][0, 2]  # a constant command next to a moving state
    const[1][:, 5] = const[1][0, 5]  # a constant state under a moving command
    const[0][:, 9] = const[1][:, 9] = 0.25  # a channel that never moves at all
    out.append(Episode(episode_index=200, command=const[0], state=const[1]))
    out.append(Episode(episode_index=201, command=ep.command[::-1], state=ep.state[::-1]))
    return out


def test_compiled_engine_is_available():
    assert scoring._compiled_kernel() is not None, "numba is a dependency: the kernel must load"


def test_engines_equal_on_frames_and_channels(setup):
    cfg, cal, eps = setup
    for ep in eps + _edge_episodes(eps):
        what = f"episode {ep.episode_index} T={ep.num_frames}"
        a = score_episode(ep, cal, cfg, engine="numpy")
        b = score_episode(ep, cal, cfg, engine="numba")
        _assert_same(a, b, FRAME_FIELDS, what)
        ca = channel_scores(ep, cal, cfg, engine="numpy")
        cb = channel_scores(ep, cal, cfg, engine="numba")
        _assert_same(ca, cb, (*_CHANNEL_FIELDS, "e", "scored"), what)
    # not vacuous: the long episodes are scored and weighted
    full = score_episode(eps[1], cal, cfg, engine="numba")
    assert full.X.max() > 0.05 and full.weight.max() > 1.05


def test_engines_equal_on_random_calibrations(setup):
    """Random walks under random per-channel k_j (1..11), noise floors and inactive channels."""
    _, cal, _ = setup
    rng = np.random.default_rng(7)
    for trial in range(8):
        arrays = cal.arrays()
        arrays.k = rng.integers(1, 12, size=arrays.k.size)
        arrays.nu = rng.uniform(0.0, 0.05, size=arrays.k.size)
        arrays.active[rng.integers(0, arrays.k.size)] = False
        t_len = int(rng.integers(2, 200))
        u = np.cumsum(rng.normal(0, 0.03, (t_len, arrays.k.size)), axis=0) + 0.5
        s = np.cumsum(rng.normal(0, 0.03, (t_len, arrays.k.size)), axis=0) + 0.5
        u[:, ~arrays.active] = s[:, ~arrays.active] = 0.0
        for cfg in (CsdwConfig(episode_end="cut"), CsdwConfig(m=int(rng.integers(1, 5)))):
            _, sa, a = scoring._channel_values(u, s, arrays, cfg, _CHANNEL_FIELDS, "numpy")
            _, sb, b = scoring._channel_values(u, s, arrays, cfg, _CHANNEL_FIELDS, "numba")
            np.testing.assert_array_equal(sa, sb)
            for name in _CHANNEL_FIELDS:
                np.testing.assert_array_equal(a[name], b[name], err_msg=f"trial {trial} {name}")
            assert sa.any(), "not vacuous: some entries are scored"


def test_uncompiled_loop_equals_numpy(setup):
    """The kernel's source run as plain Python (no numba) gives the same values."""
    cfg, cal, eps = setup
    arrays = cal.arrays()
    ep = eps[2]
    u, s = calibrated_streams(ep.command[:60], ep.state[:60], arrays)
    _, scored, want = scoring._channel_values(u, s, arrays, cfg, _CHANNEL_FIELDS, "numpy")
    got = scoring._channel_values_loop(
        u.ravel(),
        s.ravel(),
        scored.ravel(),
        u.shape[1],
        arrays.k,
        arrays.nu,
        arrays.gap_scale,
        arrays.v,
        cfg.m,
        cfg.episode_end == "cut",
        cfg.unresolved == "noise_aware",
        cfg.rate_discount == "linear",
        len(_CHANNEL_FIELDS),
    )
    for i, name in enumerate(_CHANNEL_FIELDS):
        np.testing.assert_array_equal(got[i].reshape(u.shape), want[name], err_msg=name)
    assert scored.any()


def test_auto_engine_switches_after_the_threshold(monkeypatch):
    monkeypatch.setattr(scoring, "_SCORED", [0])
    monkeypatch.setattr(scoring, "COMPILE_AFTER", 1000)
    assert not scoring._use_compiled("auto", 600)
    assert not scoring._use_compiled("auto", 400)  # exactly at the threshold: still numpy
    assert scoring._use_compiled("auto", 1)
    assert scoring._use_compiled("numba", 0) and not scoring._use_compiled("numpy", 10**9)
    with pytest.raises(ValueError, match="scoring engine 'fast'"):
        scoring._use_compiled("fast", 1)


def test_moving_filters_equal_scipy_ndimage():
    """Scoring's own running max / moving average are scipy.ndimage's (mode nearest), bitwise."""
    from scipy.ndimage import maximum_filter1d, uniform_filter1d

    rng = np.random.default_rng(3)
    for trial in range(400):
        t_len, size = int(rng.integers(1, 120)), int(rng.integers(1, 40))
        x = rng.random(t_len) * (rng.random(t_len) < 0.5)  # zeros, as pooled profiles have
        if trial % 4 == 1:
            x = np.cumsum(rng.normal(0, 1e3, t_len))  # large, signed: rounding shows
        np.testing.assert_array_equal(
            scoring.moving_mean(x, size), uniform_filter1d(x, size, mode="nearest")
        )
        np.testing.assert_array_equal(
            scoring.moving_max(x, size), maximum_filter1d(x, size, mode="nearest")
        )
