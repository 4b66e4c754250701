"""Calibration in bounded memory (issue 16) and a calibration that checks itself (issues 10, 11).

* the streaming calibration equals the one that held every value (the previous
  implementation, ``calibration_reference.py``) exactly while its sketches are
  exact, and within the sketch's guaranteed rank error once they compact;
* :class:`QuantileSketch` never exceeds its stated rank-error bound or memory;
* ``exact_percentile`` and :class:`WeightsWriter` reproduce ``np.percentile`` and
  ``write_weights`` bit for bit;
* every field of ``calibration.json`` is validated, and a calibration is checked
  against the dataset it is applied to.
"""

from __future__ import annotations

import json
import math

import calibration_reference as ref
import numpy as np
import pandas as pd
import pytest
import synthetic as syn

from csdw_core.calibration import (
    NoActiveChannelError,
    QuantileSketch,
    calibrate,
    weighted_percentile,
)
from csdw_core.calibration_model import check_calibration_applies
from csdw_core.config import CsdwConfig
from csdw_core.constants import EPISODE_INDEX, FRAME_INDEX, INDEX, WEIGHT_COLUMNS
from csdw_core.episodes import Episode, EpisodeFingerprint
from csdw_core.errors import ChannelMapError, ConfigError, DatasetError
from csdw_core.io.calibration_io import load_calibration, save_calibration
from csdw_core.io.weights_io import WeightsWriter, exact_percentile, read_weights, write_weights
from csdw_core.labels import hybrid_mask, hybrid_threshold
from csdw_core.scoring import score_episode, short_episode_reason

NAMES = syn.LEADER_FOLLOWER_NAMES
GRIP = [False] * 6 + [True]
CONFIGS = {
    "default": CsdwConfig(),
    "literal": CsdwConfig(
        unresolved="literal",
        rate_discount="rational",
        cue_scale_values="positive",
        noise_floor="jitter",
        response_time="change_xcorr",
        response_lag="argmax",
    ),
    "per_stream": CsdwConfig(range_mode="per_stream", pool="mean"),
}
NUMERIC = (
    "lo_command hi_command lo_state hi_state noise_floor noise_jitter noise_quantum "
    "noise_residual response_rate gap_scale response_corr"
).split()


def _dataset(num: int = 6, frames: int = 400) -> list[Episode]:
    return [
        syn.leader_follower(frames, seed=s, hold_frames=30, grasp_at=120)[0] for s in range(num)
    ]


@pytest.fixture(scope="module")
def dataset():
    return _dataset()


@pytest.mark.parametrize("name", list(CONFIGS))
def test_streaming_calibration_equals_holding_every_value(dataset, name):
    cfg = CONFIGS[name]
    got = calibrate(dataset, NAMES, GRIP, syn.FPS, cfg)
    want = ref.calibrate(dataset, NAMES, GRIP, syn.FPS, cfg)
    assert got.quantile_rank_error == 0.0
    assert got.cue_scales == want.cue_scales and got.k_bar == want.k_bar
    for g, w in zip(got.channels, want.channels, strict=True):
        for field in (*NUMERIC, "response_frames", "polarity", "shared_range", "active"):
            assert getattr(g, field) == getattr(w, field), (g.name, field)
    for ep in dataset:
        np.testing.assert_array_equal(
            score_episode(ep, got, cfg).weight, score_episode(ep, want, cfg).weight
        )


def _rank_within(values: np.ndarray, v: float, q: float, err: float) -> bool:
    """``v`` is ``np.percentile(values, q)`` up to a relative rank error ``err``."""
    target = math.floor(q / 100 * (values.size - 1)) + 1
    slack = err * values.size + 1
    return (values < v).sum() <= target + slack and (values <= v).sum() >= target - slack


@pytest.fixture(scope="module")
def large():
    return _dataset(num=24, frames=2000)  # 48,000 frames per stream


def test_compacting_sketches_keep_every_percentile_within_the_recorded_bound(large):
    """Tiny sketches (exact for 512 values, then 256 per level): ranks within the bound."""
    cfg = CsdwConfig()
    got = calibrate(large, NAMES, GRIP, syn.FPS, cfg, exact_capacity=512, sketch_capacity=256)
    err = got.quantile_rank_error
    assert 0 < err < 0.03  # it compacted, and the bound it records is small
    u = np.concatenate([e.command for e in large])
    s = np.concatenate([e.state for e in large])
    for j, c in enumerate(got.channels):
        vals_u = np.concatenate([u[:, j], s[:, j]]) if c.shared_range else u[:, j]
        vals_s = vals_u if c.shared_range else s[:, j]
        assert _rank_within(vals_u, c.lo_command, 1.0, err)
        assert _rank_within(vals_u, c.hi_command, 99.0, err)
        assert _rank_within(vals_s, c.lo_state, 1.0, err)
        assert _rank_within(vals_s, c.hi_state, 99.0, err)
    # pass 3 against the profiles of this very calibration
    from csdw_core.scoring import raw_profiles

    prof = {
        k: np.concatenate([raw_profiles(ep, got, cfg)[k] for ep in large]) for k in "r E dE".split()
    }
    for key, values in prof.items():
        assert _rank_within(values, got.cue_scales[key], cfg.cue_percentile, err), key


def test_moderate_sketches_keep_tail_percentiles_exact(large):
    """Sketches exact for 8,192 values, 4,096 per level and in each tail (16x below the defaults).

    The ranges (1st/99th percentiles) and cue scales (99th) fall among the exactly
    kept tail values, so they equal holding everything although the middle
    compacted; the medians (noise terms) are within the rank bound, checked here
    as 5 % of the value.
    """
    cfg = CsdwConfig()
    got = calibrate(large, NAMES, GRIP, syn.FPS, cfg, exact_capacity=8192, sketch_capacity=4096)
    want = ref.calibrate(large, NAMES, GRIP, syn.FPS, cfg)
    assert 0 < got.quantile_rank_error < 2e-3
    for g, w in zip(got.channels, want.channels, strict=True):
        assert g.response_frames == w.response_frames and g.polarity == w.polarity
        for field in ("lo_command", "hi_command", "lo_state", "hi_state", "gap_scale"):
            assert getattr(g, field) == getattr(w, field), (g.name, field)
        for field in ("noise_floor", "response_rate"):
            a, b = getattr(g, field), getattr(w, field)
            assert abs(a - b) <= 0.05 * abs(b) + 1e-9, (g.name, field, a, b)
    assert got.cue_scales == want.cue_scales
    diffs = [
        np.abs(score_episode(ep, got, cfg).weight - score_episode(ep, want, cfg).weight).max()
        for ep in large[:6]
    ]
    assert max(diffs) < 0.05


@pytest.mark.parametrize("dist", ["normal", "quantised", "ties", "sorted"])
def test_sketch_rank_error_never_exceeds_its_bound(dist):
    rng = np.random.default_rng(7)
    n = 200_000
    x = {
        "normal": rng.normal(size=n),
        "quantised": np.round(rng.normal(size=n) * 20) / 20,
        "ties": np.where(rng.random(n) < 0.7, 0.0, rng.exponential(size=n)),
        "sorted": np.sort(rng.random(n)),
    }[dist]
    sk = QuantileSketch(np.float64, exact_capacity=1024, capacity=512)
    for part in np.array_split(x, 317):
        sk.add(part)
    assert sk.n == n and sk.rank_error > 0
    bound = 1 / 1024 + math.log2(n / 512) / 512 + 1 / n
    assert sk.relative_rank_error <= bound
    assert sk.stored <= 1024 + 4 * 512 + 512 * (2 + math.log2(n / 512))
    vals, w = sk.weighted()
    qs = [0.5, 1, 5, 25, 50, 60, 75, 90, 95, 99, 99.5]
    got = weighted_percentile(vals, w, qs)
    for q, v in zip(qs, got, strict=True):
        target = q / 100 * (n - 1)
        assert (x < v).sum() <= math.floor(target) + 1 + sk.rank_error
        assert (x <= v).sum() >= math.floor(target) + 1 - sk.rank_error


def test_exact_sketch_is_numpy_percentile():
    x = np.random.default_rng(3).normal(size=5000)
    sk = QuantileSketch()
    sk.add(x[:1000])
    sk.add(x[1000:])
    vals, w = sk.weighted()
    assert w is None and sk.exact
    assert weighted_percentile(vals, w, 37.5) == np.percentile(x, 37.5)


@pytest.mark.parametrize("q", [0.0, 1.0, 33.3, 60.0, 99.0, 100.0])
@pytest.mark.parametrize("kind", ["normal", "mostly_zero"])
def test_exact_percentile_is_bit_identical_in_bounded_memory(q, kind):
    rng = np.random.default_rng(int(q * 10))
    n = 50_001
    x = rng.random(n) if kind == "normal" else np.where(rng.random(n) < 0.8, 0.0, rng.random(n))
    parts = np.array_split(x, 41)
    got = exact_percentile(lambda: iter(parts), q, exact_capacity=256)
    assert got == np.percentile(x, q)


def _weights_frame(rng, episodes=(0, 1, 2, 3), frames=250):
    rows, start = [], 0
    for ep in episodes:
        t = frames
        part = {
            INDEX: np.arange(start, start + t),
            EPISODE_INDEX: np.full(t, ep),
            FRAME_INDEX: np.arange(t),
        }
        for col in WEIGHT_COLUMNS:
            part[col] = np.where(rng.random(t) < 0.5, 0.0, rng.random(t))
        rows.append(part)
        start += t
    return rows


@pytest.mark.parametrize("shuffle", [False, True])
def test_weights_writer_equals_write_weights(tmp_path, shuffle):
    rng = np.random.default_rng(0)
    parts = _weights_frame(rng)
    if shuffle:
        parts = parts[::-1]
    with WeightsWriter(
        tmp_path / "w.parquet",
        gamma=1.0,
        percentile=60.0,
        config_hash="abc",
        train_episodes=[0, 2],
        row_group_rows=300,
    ) as out:
        for p in parts:
            out.write(p[INDEX], p[EPISODE_INDEX][0], p[FRAME_INDEX], p)
    table = pd.DataFrame({k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
    train = table[EPISODE_INDEX].isin([0, 2]).to_numpy()
    threshold = hybrid_threshold([table["score"].to_numpy()[train]], 60.0)
    table["hybrid"] = hybrid_mask(table["score"].to_numpy(), threshold)
    write_weights(
        tmp_path / "ref.parquet",
        table,
        threshold=threshold,
        gamma=1.0,
        percentile=60.0,
        config_hash="abc",
    )
    got, meta = read_weights(tmp_path / "w.parquet")
    want, meta_ref = read_weights(tmp_path / "ref.parquet")
    assert out.threshold == threshold and meta == meta_ref
    pd.testing.assert_frame_equal(got, want)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref.parquet", "w.parquet"]


def test_weights_writer_refuses_nan_and_leaves_nothing(tmp_path):
    rng = np.random.default_rng(1)
    parts = _weights_frame(rng)
    parts[1]["weight"][5] = np.nan
    with pytest.raises(DatasetError, match="non-finite weight") as info:
        with WeightsWriter(
            tmp_path / "w.parquet", gamma=1, percentile=60, config_hash="x", train_episodes=[0]
        ) as out:
            for p in parts:
                out.write(p[INDEX], p[EPISODE_INDEX][0], p[FRAME_INDEX], p)
    assert info.value.episode == 1
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------
# inactive channels and their reasons (issue 10 item 3)


def test_inactive_reasons_listed_and_saved(tmp_path, dataset):
    eps = []
    for ep in dataset[:4]:
        u, s = ep.command.copy(), ep.state.copy()
        u[:, 1] = 0.25  # constant command
        s[:, 2] = -1.0  # constant state
        s[:, 3] = u[:, 3]  # state is a copy of the command
        eps.append(Episode(episode_index=ep.episode_index, command=u, state=s))
    cal = calibrate(eps, NAMES, GRIP, syn.FPS, CsdwConfig())
    reasons = cal.inactive_reasons
    assert sorted(reasons) == sorted([NAMES[1], NAMES[2], NAMES[3]])
    assert reasons[NAMES[1]].startswith("constant command")
    assert reasons[NAMES[2]].startswith("constant state")
    assert reasons[NAMES[3]].startswith("command identical to state on every frame")
    save_calibration(cal, tmp_path / "c.json")
    saved = json.loads((tmp_path / "c.json").read_text())
    assert saved["inactive_reasons"] == reasons
    assert load_calibration(tmp_path / "c.json") == cal


def test_all_copies_of_the_state_are_refused():
    eps = syn.tracking_episodes(3, 200, 2, k=1)
    copies = [Episode(episode_index=e.episode_index, command=e.state, state=e.state) for e in eps]
    with pytest.raises(NoActiveChannelError, match="identical to state") as info:
        calibrate(copies, ["a", "b"], [False, False], syn.FPS, CsdwConfig())
    assert all("identical" in r for r in info.value.reasons.values())


# ---------------------------------------------------------------------------------------
# validators of every field (issue 11 item 5)


@pytest.fixture(scope="module")
def saved(tmp_path_factory, dataset):
    cal = calibrate(dataset, NAMES, GRIP, syn.FPS, CsdwConfig())
    return cal, json.loads(cal.model_dump_json())


def _set(data, path, value):
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        (("channels", 0, "hi_command"), "lo", "above lo_command"),
        (("channels", 0, "lo_command"), float("nan"), "finite"),
        (("channels", 0, "hi_state"), float("inf"), "finite"),
        (("channels", 1, "lo_state"), "hi", "above lo_state"),
        (("channels", 0, "noise_floor"), -0.1, "greater than or equal"),
        (("channels", 0, "gap_scale"), 0.0, "greater than"),
        (("channels", 0, "response_rate"), float("nan"), "finite"),
        (("channels", 0, "response_corr"), 3.0, "less than or equal"),
        (("channels", 0, "response_frames"), 10_000, "response_frames"),
        (("channels", 0, "polarity"), 0, "polarity"),
        (("channels", 0, "name"), "", "at least 1"),
        (("channels", 1, "name"), "copy0", "repeat"),
        (("k_bar",), 100_000, "k_bar"),
        (("fps",), 0.0, "greater than"),
        (("fps",), float("nan"), "finite"),
        (("cue_scales", "r"), float("nan"), "finite"),
        (("cue_scales", "x"), 1.0, "unknown keys"),
        (("version",), 2, "version"),
        (("episodes",), [0, 0], "repeat"),
        (("inactive",), ["nope"], "does not match"),
        (("config_hash",), "../etc", "pattern"),
        (("quantile_rank_error",), 2.0, "less than or equal"),
    ],
)
def test_every_calibration_field_is_validated(tmp_path, saved, path, value, match):
    _, data = saved
    data = json.loads(json.dumps(data))
    if value == "lo":
        value = data["channels"][path[1]]["lo_command"]
    if value == "hi":
        value = data["channels"][path[1]]["hi_state"] + 1.0
    if value == "copy0":
        value = data["channels"][0]["name"]
    _set(data, path, value)
    file = tmp_path / "calibration.json"
    file.write_text(json.dumps(data))  # json writes NaN / Infinity literally
    with pytest.raises(ConfigError, match=match) as info:
        load_calibration(file)
    assert info.value.file == str(file)


def test_a_calibration_without_an_active_channel_cannot_be_loaded(tmp_path, saved):
    _, data = saved
    data = json.loads(json.dumps(data))
    for c in data["channels"]:
        c.update(active=False, inactive_reason="constant command")
    data["inactive"] = [c["name"] for c in data["channels"]]
    data["inactive_reasons"] = {c["name"]: "constant command" for c in data["channels"]}
    file = tmp_path / "calibration.json"
    file.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="no channel is active"):
        load_calibration(file)


def test_calibration_is_checked_against_the_dataset(saved, dataset):
    cal, _ = saved
    fp = EpisodeFingerprint()
    for ep in dataset:
        fp.add(ep)
    check_calibration_applies(cal, NAMES, syn.FPS, fingerprint=fp.hexdigest())
    with pytest.raises(ChannelMapError, match="7 channels, the dataset 6"):
        check_calibration_applies(cal, NAMES[:6], syn.FPS)
    with pytest.raises(ChannelMapError, match="not the dataset's"):
        check_calibration_applies(cal, NAMES[::-1], syn.FPS)
    with pytest.raises(DatasetError, match=r"1000\.0 fps") as info:
        check_calibration_applies(cal.model_copy(update={"fps": 1000.0}), NAMES, syn.FPS)
    assert info.value.field == "fps"
    changed = EpisodeFingerprint()
    for ep in dataset[::-1]:  # order does not matter ...
        changed.add(ep)
    assert changed.hexdigest() == fp.hexdigest()
    ep = dataset[0]
    changed.add(Episode(episode_index=ep.episode_index, command=ep.command + 1e-9, state=ep.state))
    with pytest.raises(DatasetError, match="calibrating episodes") as info:  # ... values do
        check_calibration_applies(cal, NAMES, syn.FPS, fingerprint=changed.hexdigest())
    assert info.value.field == "episodes"


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_scoring_never_returns_a_nan_weight(saved, dataset):
    cal, _ = saved
    c0 = cal.channels[0]
    # model_copy skips validation: the hi == lo that loading refuses, as if built in memory
    broken = cal.model_copy(
        update={
            "channels": [c0.model_copy(update={"hi_command": c0.lo_command}), *cal.channels[1:]]
        }
    )
    with pytest.raises(DatasetError, match="non-finite weight") as info:
        score_episode(dataset[0], broken, CsdwConfig())
    assert info.value.field == "weight" and info.value.episode == dataset[0].episode_index


def test_short_episode_reason(saved):
    cal, _ = saved
    k = min(c.response_frames for c in cal.channels if c.active)
    assert short_episode_reason(1, cal, CsdwConfig()).startswith("1 frame")
    assert "no frame can be scored" in short_episode_reason(k, cal, CsdwConfig())
    assert short_episode_reason(k + 1, cal, CsdwConfig()) is None
    assert short_episode_reason(k, cal, CsdwConfig(episode_end="cut")) is None


def test_k_bar_longer_than_every_episode_is_a_config_error(dataset):
    with pytest.raises(ConfigError, match="k_bar 5000") as info:
        calibrate(dataset, NAMES, GRIP, syn.FPS, CsdwConfig(k_bar=5000))
    assert info.value.field == "k_bar"
