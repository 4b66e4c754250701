"""PipelineConfig refuses bad values when built and, through its JSON Schema, at run creation."""

from __future__ import annotations

import pytest

from csdw_core.errors import ConfigError
from csdw_core.pipeline import load_pipeline_config
from csdw_core.pipeline.config import PipelineConfig

MCAP = {"kind": "mcap", "paths": ["logs/"], "topic_map": "topics.yaml"}

BAD = [
    ({"profile": "tiniest"}, "profile"),
    ({"scoring": {"gamma": -1}}, "scoring.gamma"),
    ({"scoring": {"gama": 2}}, "scoring.gama"),
    ({"train": {"steps": -1}}, "train.steps"),
    ({"train": {"lr": -1}}, "train.lr"),
    ({"train": {"learning_rate": 0.1}}, "train.learning_rate"),
    ({"train": {"seeds": []}}, "train.seeds"),
    ({"sim": {"latency_ms": -5}}, "sim.latency_ms"),
    ({"sim": {"stifness": 2}}, "sim.stifness"),
    ({"source": {**MCAP, "fps": 0}}, "source.mcap.fps"),
    ({"source": {**MCAP, "name": "../outside"}}, "source.mcap.name"),
    ({"source": {**MCAP, "name": "a/b"}}, "source.mcap.name"),
    ({"max_workers": 0}, "max_workers"),
    ({"evaluation": {"trials": 0}}, "evaluation.trials"),
]


@pytest.mark.parametrize(("data", "field"), BAD, ids=[f for _, f in BAD])
def test_bad_values_are_refused_naming_the_field(data, field):
    with pytest.raises(ConfigError) as info:
        load_pipeline_config(None, **data)
    assert info.value.field.startswith(field.split(".")[0])
    assert field.split(".")[-1] in str(info.value)


@pytest.mark.parametrize(
    ("data", "field"),
    [b for b in BAD if b[1] not in ("train.seeds",)],
    ids=[f for _, f in BAD if f != "train.seeds"],
)
def test_the_flow_parameter_schema_refuses_them_at_run_creation(data, field):
    """What Prefect's server checks before it creates a run (HTTP 409/422, not a failed run)."""
    from prefect.utilities.callables import parameter_schema
    from prefect.utilities.schema_tools import validate

    from flows.pipeline import full_pipeline

    schema = parameter_schema(full_pipeline.fn).model_dump_for_openapi()
    errors = validate({"config": data}, schema)
    assert errors, f"the parameter schema accepts {data}"
    assert validate({"config": {"profile": "tiny"}}, schema) == []


def test_profiles_apply_to_any_source():
    cfg = PipelineConfig(profile="small", source=MCAP)
    assert cfg.source.kind == "mcap" and cfg.train.steps == 4000  # the budget, not the sim source
    assert cfg.tasks() == ["mcap"]
    sim = PipelineConfig(profile="small")
    assert sim.source.episodes == 30


def test_training_runs_share_every_hyperparameter_but_the_seed():
    cfg = PipelineConfig(profile="quick")
    a, b = cfg.train.run_config(0), cfg.train.run_config(1)
    assert a.model_dump(exclude={"seed"}) == b.model_dump(exclude={"seed"})
    assert (a.seed, b.seed, a.steps, a.num_threads) == (0, 1, 16000, 1)
    with pytest.raises(ConfigError, match=r"train\.seeds"):
        load_pipeline_config(None, train={"seed": 3})
