"""CsdwConfig validation and hashing; Calibration save/load."""

from __future__ import annotations

import json

import pydantic
import pytest
import synthetic as syn

from csdw_core.calibration import calibrate
from csdw_core.config import CsdwConfig
from csdw_core.errors import ConfigError, OutputExistsError
from csdw_core.io.calibration_io import load_calibration, save_calibration
from csdw_core.io.configs import load_model


def test_defaults_follow_design():
    cfg = CsdwConfig()
    assert (cfg.hybrid_percentile, cfg.gamma, cfg.m, cfg.K_max_s, cfg.pool) == (
        60,
        1,
        3,
        1.0,
        "max",
    )
    assert (cfg.cue_percentile, cfg.cue_fallback_percentile) == (99, 95)
    assert cfg.profile_weights == (0.5, 0.25, 0.25)
    assert cfg.episode_end == "unscored" and cfg.k_max_frames(30.0) == 30


def test_every_field_is_documented():
    for name, info in CsdwConfig.model_fields.items():
        assert info.description and len(info.description) > 10, name


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"gamma": -1}, "gamma"),
        ({"m": 0}, "m"),
        ({"pool": "median"}, "pool"),
        ({"bogus": 1}, "bogus"),
        ({"k_bar": 0}, "k_bar"),
        ({"episode_end": "drop"}, "episode_end"),
        ({"profile_weights": (0.5, -0.1, 0.2)}, None),
    ],
)
def test_bad_values_raise_naming_the_field(kwargs, field, tmp_path):
    with pytest.raises(pydantic.ValidationError) as info:
        CsdwConfig(**kwargs)
    if field:
        assert field in str(info.value)
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(kwargs))
    with pytest.raises(ConfigError) as cerr:
        load_model(CsdwConfig, path)
    assert cerr.value.file == str(path)
    if field:
        assert cerr.value.field == field


def test_frozen_and_hash():
    cfg = CsdwConfig()
    with pytest.raises(pydantic.ValidationError):
        cfg.gamma = 2.0
    assert cfg.config_hash() == CsdwConfig().config_hash()
    assert len(cfg.config_hash()) == 12
    assert CsdwConfig(gamma=2.0).config_hash() != cfg.config_hash()


def test_calibration_roundtrip_and_atomic_save(tmp_path):
    eps = syn.tracking_episodes(2, 100, 2, k=2)
    cfg = CsdwConfig()
    cal = calibrate(eps, ["a", "b"], [False, False], 30.0, cfg)
    assert cal.config_hash == cfg.config_hash() and cal.episodes == [0, 1]
    path = tmp_path / "calibration.json"
    save_calibration(cal, path)
    assert load_calibration(path) == cal
    with pytest.raises(OutputExistsError):
        save_calibration(cal, path)
    save_calibration(cal, path, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.json"]


@pytest.mark.parametrize(
    ("text", "match"),
    [("{not json", "cannot parse"), ('{"channels": []}', "invalid"), ("[]", "invalid")],
)
def test_bad_calibration_file_is_config_error(tmp_path, text, match):
    path = tmp_path / "calibration.json"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        load_calibration(path)
    assert info.value.file == str(path)
    with pytest.raises(ConfigError, match="does not exist"):
        load_calibration(tmp_path / "missing.json")
