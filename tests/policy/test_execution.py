"""Temporal ensembling (ACT): the executed target is the weighted mean of the covering chunks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from csdw_core.errors import ConfigError
from csdw_core.evaluate import evaluate
from csdw_core.execution import TemporalEnsembleController, make_controller
from csdw_core.policy.configuration import PolicyConfig
from csdw_core.policy.modeling import RecedingHorizonController, step_all


class _ClockPolicy(torch.nn.Module):
    """Chunk predicted at call k: target ``j`` of it is ``100 * k + j`` in every coordinate."""

    def __init__(self, horizon: int, dim: int = 2) -> None:
        super().__init__()
        self.config = PolicyConfig(chunk_size=horizon, n_action_steps=1)
        self.dim = dim
        self.action_dim = dim
        self.calls = 0
        self._p = torch.nn.Parameter(torch.zeros(1))
        self.seen_deltas: list[np.ndarray] = []

    def sample_actions(self, batch, generator=None, noise=None):
        self.seen_deltas.append(batch.get("observation.state_delta"))
        k = self.calls
        self.calls += 1
        h = self.config.chunk_size
        chunk = 100.0 * k + torch.arange(h, dtype=torch.float64)[:, None].repeat(1, self.dim)
        return chunk[None]


def _obs(x: float = 0.0) -> dict:
    return {"agent_pos": np.full(2, x, dtype=np.float32)}


def _expected(t: int, horizon: int, coeff: float, every: int = 1) -> float:
    """Hand-written ACT rule: chunks predicted at steps t0 = 0, every, 2 every, ... (call
    t0 // every) within t-H+1..t, target t - t0 of each, oldest first."""
    t0s = [t0 for t0 in range(0, t + 1, every) if t - t0 < horizon]
    vals = [100.0 * (t0 // every) + (t - t0) for t0 in t0s]
    w = [math.exp(-coeff * i) for i in range(len(t0s))]
    return sum(wi * v for wi, v in zip(w, vals, strict=True)) / sum(w)


@pytest.mark.parametrize("coeff", [0.0, 0.01, 0.5])
def test_temporal_ensemble_is_the_weighted_mean_of_covering_chunks(coeff):
    horizon = 4
    policy = _ClockPolicy(horizon)
    ctl = TemporalEnsembleController(policy, coeff)
    for t in range(10):
        got = ctl.act(_obs())
        assert got.shape == (2,) and got.dtype == np.float32
        assert got == pytest.approx(np.full(2, _expected(t, horizon, coeff)), rel=1e-6)
    assert ctl.replans == 10 == policy.calls
    # coeff 0 over a full window is the plain mean; a step's first target is the newest chunk
    assert _expected(5, 4, 0.0) == np.mean([100 * k + 5 - k for k in (2, 3, 4, 5)])
    ctl.reset()
    assert ctl.act(_obs()) == pytest.approx(np.full(2, 100.0 * policy.calls - 100.0))


@pytest.mark.parametrize("every", [2, 3])
def test_temporal_ensemble_every_k_steps_ensembles_the_chunks_in_between(every):
    horizon = 4
    policy = _ClockPolicy(horizon)
    ctl = TemporalEnsembleController(policy, 0.5, every=every)
    for t in range(11):
        got = ctl.act(_obs())
        assert got == pytest.approx(np.full(2, _expected(t, horizon, 0.5, every)), rel=1e-6)
    assert ctl.replans == policy.calls == len(range(0, 11, every))
    with pytest.raises(ValueError, match="needs a chunk"):
        TemporalEnsembleController(policy, 0.5, every=every).step(_obs(), None)
    with pytest.raises(ValueError, match="every"):
        TemporalEnsembleController(policy, 0.5, every=horizon + 1)


def test_temporal_ensemble_passes_the_state_delta():
    policy = _ClockPolicy(3)
    policy.config = PolicyConfig(chunk_size=3, n_action_steps=1, state_delta=True)
    ctl = TemporalEnsembleController(policy, 0.01)
    ctl.act(_obs(1.0))
    ctl.act(_obs(1.5))
    assert policy.seen_deltas[0].tolist() == [[0.0, 0.0]]  # first frame: no motion
    assert policy.seen_deltas[1].tolist() == [[0.5, 0.5]]


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_temporal_ensemble_refuses_a_bad_coefficient(bad):
    with pytest.raises(ValueError, match="coefficient"):
        TemporalEnsembleController(_ClockPolicy(3), bad)


def test_make_controller_defaults_to_the_receding_horizon():
    policy = _ClockPolicy(3)
    assert isinstance(make_controller(policy, None), RecedingHorizonController)
    assert isinstance(make_controller(policy, 0.01), TemporalEnsembleController)


def test_eval_plan_validates_the_coefficient():
    from pydantic import ValidationError

    from csdw_core.pipeline.config import EvalPlan, PipelineConfig

    assert EvalPlan(temporal_ensemble=0.01).temporal_ensemble == 0.01
    for bad in (-1.0, float("nan"), 11.0):
        with pytest.raises(ValidationError):
            EvalPlan(temporal_ensemble=bad)
    # every shipped profile executes every setting the same way
    for name in ("small", "quick", "full", "gpu"):
        cfg = PipelineConfig.model_validate({"profile": name})
        assert cfg.evaluation.temporal_ensemble == 0.01, name


def test_evaluate_refuses_a_bad_coefficient(tmp_path):
    with pytest.raises(ConfigError) as err:
        evaluate(tmp_path, "cable_insertion", trials=1, temporal_ensemble=float("nan"))
    assert err.value.field == "temporal_ensemble"


def test_cli_refuses_a_negative_coefficient(tmp_path):
    from csdw_core.cli.app import app

    res = CliRunner().invoke(
        app,
        [
            "evaluate",
            str(tmp_path),
            "--task",
            "cable_insertion",
            "--trials",
            "1",
            "--temporal-ensemble",
            "-1",
        ],
    )
    assert res.exit_code == 2
    assert "--temporal-ensemble" in res.output


def _real_policy(temporal: bool):
    from csdw_core.policy.modeling import FlowMatchingPolicy, NormStats

    rng = np.random.default_rng(0)
    stats = NormStats.compute(
        {
            "observation.state": rng.normal(size=(50, 4)),
            "observation.state_delta": 0.01 * rng.normal(size=(50, 4)),
            "action": rng.normal(size=(50, 4)),
        }
    )
    torch.manual_seed(0)
    cfg = PolicyConfig(chunk_size=5, n_action_steps=2, hidden_dim=16, state_delta=True)
    return FlowMatchingPolicy(cfg, stats).eval()


@pytest.mark.parametrize("coeff", [None, 0.01])
def test_batched_protocol_gives_each_trial_its_own_targets(coeff):
    """Three trials sharing one policy call per step get the targets each would get alone."""
    policy = _real_policy(coeff is not None)
    rng = np.random.default_rng(1)
    seeds = [3, 4, 5]
    alone = [make_controller(policy, coeff, torch.Generator().manual_seed(s)) for s in seeds]
    together = [make_controller(policy, coeff, torch.Generator().manual_seed(s)) for s in seeds]
    for _ in range(7):
        obs = [{"agent_pos": rng.normal(size=4).astype(np.float32)} for _ in seeds]
        want = [c.act(o) for c, o in zip(alone, obs, strict=True)]
        got = step_all(policy, together, obs)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6)
    assert [c.replans for c in together] == [c.replans for c in alone]
    # the seeds matter: the three trials did not get the same targets
    assert not np.allclose(got[0], got[1])
