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
    assert (a.seed, b.seed, a.steps, a.num_threads) == (0, 1, 32000, 1)
    # Table 1's budget: >= 3 training seeds, >= 50 trials per seed on every task
    assert len(cfg.train.seeds) >= 3
    assert all(len(cfg.evaluation.seeds_for(t)) >= 50 for t in cfg.tasks())


@pytest.mark.parametrize("profile", ["tiny", "small", "quick", "full", "gpu"])
def test_validation_seeds_are_neither_evaluation_nor_demonstration_seeds(profile):
    cfg = PipelineConfig(profile=profile)
    validation = set(cfg.evaluation.validation_seeds())
    assert len(validation) == cfg.evaluation.validation_trials
    for task in cfg.tasks():
        assert not validation & set(cfg.evaluation.seeds_for(task))
        assert not validation & set(cfg.source.seeds_for(task))


def test_overlapping_validation_seeds_are_refused():
    with pytest.raises(ConfigError, match=r"validation seeds 10010\.\.10029 overlap"):
        load_pipeline_config(None, evaluation={"trials": 30, "validation_seed": 10_010})
    with pytest.raises(ConfigError, match=r"validation seeds 5\.\.24 of cable_insertion overlap"):
        load_pipeline_config(
            None, source={"kind": "sim", "episodes": 30}, evaluation={"validation_seed": 5}
        )


def test_the_gpu_profile_trains_a_larger_policy_on_cuda_only():
    from csdw_core.policy.trainer import resolve_device

    gpu, quick = PipelineConfig(profile="gpu"), PipelineConfig(profile="quick")
    assert gpu.train.device == "cuda" and quick.train.device == "auto"
    assert gpu.train.policy.hidden_dim > quick.train.policy.hidden_dim
    assert gpu.train.policy.state_delta == quick.train.policy.state_delta
    import torch

    # "auto" (every other profile, tests and CI) takes CUDA only when there is one
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="CUDA is not available"):
            resolve_device(gpu.train.device)
    with pytest.raises(ConfigError, match=r"train\.seeds"):
        load_pipeline_config(None, train={"seed": 3})
