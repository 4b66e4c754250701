"""SimConfig validation: errors name the field; files load through load_model."""

from __future__ import annotations

import pydantic
import pytest

from csdw_core.errors import ConfigError
from csdw_core.io.configs import load_model
from csdw_core.sim.config import SimConfig


def test_defaults_are_consistent():
    cfg = SimConfig()
    assert cfg.substeps * 30 == cfg.physics_hz
    assert cfg.physics_hz >= 500
    for ins in (cfg.cable, cfg.connector):
        assert ins.seat_depth > ins.detent_depth
        assert ins.overshoot[0] > ins.seat_travel  # c > d (DESIGN.md section 5)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"physics_hz": 550}, "physics_hz"),
        ({"latency_ms": -1}, "latency_ms"),
        ({"arm": {"stiffness": [1, 2, 3]}}, "arm.stiffness"),
        ({"arm": {"damping": [1, 1, 1, 1, 1, -1]}}, "arm.damping"),
        ({"cable": {"overshoot": [0.03, 0.01]}}, "cable.overshoot"),
        ({"gripper": {"grasp_margin": 0.02, "release_margin": 0.01}}, "gripper"),
        ({"time_limit_s": {"cable_insertion": 10}}, "time_limit_s"),
        ({"no_such_knob": 1}, "no_such_knob"),
    ],
)
def test_bad_values_name_the_field(overrides, field):
    with pytest.raises(ConfigError) as info:
        load_model(SimConfig, None, **overrides)
    assert info.value.field == field


def test_yaml_file_loads_and_errors_name_file(tmp_path):
    good = tmp_path / "ctrl.yaml"
    good.write_text(
        "latency_ms: 80\ncable:\n  latch_force: 20\narm:\n  stiffness: [1, 2, 3, 4, 5, 6]\n"
    )
    cfg = load_model(SimConfig, good)
    assert cfg.latency_ms == 80 and cfg.cable.latch_force == 20 and cfg.arm.stiffness[5] == 6
    bad = tmp_path / "bad.yaml"
    bad.write_text("cable:\n  latch_force: -3\n")
    with pytest.raises(ConfigError) as info:
        load_model(SimConfig, bad)
    assert info.value.field == "cable.latch_force" and info.value.file == str(bad)


def test_every_field_is_documented():
    def walk(model: type[pydantic.BaseModel]):
        for name, f in model.model_fields.items():
            assert f.description, f"{model.__name__}.{name} has no docstring"
            ann = f.annotation
            if isinstance(ann, type) and issubclass(ann, pydantic.BaseModel):
                walk(ann)

    walk(SimConfig)
