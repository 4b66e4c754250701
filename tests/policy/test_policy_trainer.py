"""Trainer: determinism, exact resume, checkpoints without pickle, config validation."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pandas as pd
import pytest
import torch
from safetensors.torch import load_file

from csdw_core.errors import ConfigError, OutputExistsError
from csdw_core.io.configs import load_model
from csdw_core.policy.checkpoint import CheckpointError, load_policy, save_policy
from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.data import build_training_set
from csdw_core.policy.modeling import (
    FlowMatchingPolicy,
    RecedingHorizonController,
    time_embedding,
)
from csdw_core.policy.trainer import fit, learning_rate

H = 8


def _cfg(**kw):
    base = dict(
        steps=6,
        batch_size=8,
        warmup_steps=2,
        checkpoint_every=3,
        log_every=1,
        policy=PolicyConfig(chunk_size=H, n_action_steps=4, hidden_dim=32, num_layers=2),
    )
    base.update(kw)
    return TrainConfig(**base)


def _params(run_dir):
    return load_file(str(run_dir / "policy" / "model.safetensors"))


def _same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture
def ts(synth):
    obs, lab, w = synth
    return build_training_set(obs, lab, w, "csdw", H)


def test_two_cpu_runs_with_one_seed_give_identical_parameters(ts, tmp_path):
    seen = []
    r1 = fit(ts, tmp_path / "a", _cfg(), callback=lambda s, m: seen.append((s, m)), progress=False)
    r2 = fit(ts, tmp_path / "b", _cfg(), progress=False)
    assert _same(_params(r1.out_dir), _params(r2.out_dir))
    r3 = fit(ts, tmp_path / "c", _cfg(seed=1), progress=False)
    assert not _same(_params(r1.out_dir), _params(r3.out_dir))
    assert [s for s, _ in seen] == [1, 2, 3, 4, 5, 6]
    assert {"train/loss", "train/weight_mean", "train/lr"} <= set(seen[0][1])
    assert seen[0][1]["train/weight_mean"] > 1.0  # csdw weights are in [1, 2] here
    curve = pd.read_csv(r1.losses_csv)
    assert curve["step"].tolist() == [1, 2, 3, 4, 5, 6]
    assert r1.loss_png.stat().st_size > 1000


def test_resume_from_last_checkpoint_equals_uninterrupted(ts, tmp_path):
    full = fit(ts, tmp_path / "full", _cfg(), progress=False)

    def crash(step, metrics):
        if step == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit(ts, tmp_path / "cut", _cfg(), callback=crash, progress=False)
    assert not (tmp_path / "cut" / "policy").exists()  # nothing final written
    resumed = fit(ts, tmp_path / "cut", _cfg(), progress=False)
    assert resumed.resumed_from == 3
    assert _same(_params(full.out_dir), _params(resumed.out_dir))
    pd.testing.assert_frame_equal(pd.read_csv(full.losses_csv), pd.read_csv(resumed.losses_csv))
    # a finished run is not retrained
    again = fit(ts, tmp_path / "cut", _cfg(), progress=False)
    assert again.steps == 6 and again.final_loss == resumed.final_loss


def test_train_result_paths_stay_right_after_the_run_directory_moves(ts, tmp_path):
    # a pipeline stage trains in a staging directory and renames it when done
    r = fit(ts, tmp_path / ".stage.partial", _cfg(steps=3), progress=False)
    moved = tmp_path / "stage"
    r.out_dir.rename(moved)
    stored = json.loads((moved / "train_result.json").read_text())
    assert stored["out_dir"] == "." and stored["policy_dir"] == "policy"
    for key in ("policy_dir", "losses_csv", "loss_png"):
        assert (moved / stored[key]).exists(), key
    assert ".partial" not in json.dumps(stored)


def test_run_dir_of_another_config_or_foreign_dir_is_refused(ts, tmp_path):
    fit(ts, tmp_path / "run", _cfg(steps=3), progress=False)
    with pytest.raises(ConfigError):
        fit(ts, tmp_path / "run", _cfg(steps=3, lr=1e-2), progress=False)
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "x.txt").write_text("mine")
    with pytest.raises(OutputExistsError):
        fit(ts, tmp_path / "foreign", _cfg(steps=3), progress=False)
    r = fit(ts, tmp_path / "run", _cfg(steps=3, lr=1e-2), overwrite=True, progress=False)
    assert json.loads((r.out_dir / "train_config.json").read_text())["train_config"]["lr"] == 1e-2


def test_checkpoint_round_trip_never_unpickles(ts, tmp_path, monkeypatch):
    torch.manual_seed(0)
    policy = FlowMatchingPolicy(
        PolicyConfig(chunk_size=H, n_action_steps=4, hidden_dim=32), ts.norm_stats()
    )
    save_policy(tmp_path / "p", policy)

    def forbidden(*a, **k):
        raise AssertionError("unpickling during checkpoint load")

    monkeypatch.setattr(pickle, "load", forbidden)
    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(torch, "load", forbidden)
    loaded = load_policy(tmp_path / "p")
    assert loaded.config == policy.config and loaded.stats.features == policy.stats.features
    sd1, sd2 = policy.state_dict(), loaded.state_dict()
    assert _same(sd1, sd2)
    batch = ts.get_batch([0, 4])
    a1 = policy.eval().sample_actions(batch, generator=torch.Generator().manual_seed(3))
    a2 = loaded.sample_actions(batch, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a1, a2) and a1.shape == (2, H, ts.action_dim)
    files = sorted(p.name for p in (tmp_path / "p").iterdir())
    assert files == ["config.json", "model.safetensors", "stats.json"]


def test_malformed_checkpoint_raises_checkpoint_error(ts, tmp_path):
    torch.manual_seed(0)
    save_policy(
        tmp_path / "p",
        FlowMatchingPolicy(PolicyConfig(chunk_size=H, n_action_steps=4), ts.norm_stats()),
    )
    (tmp_path / "p" / "model.safetensors").write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError) as e:
        load_policy(tmp_path / "p")
    assert e.value.file.endswith("model.safetensors")
    with pytest.raises(CheckpointError):
        load_policy(tmp_path / "missing")


def test_receding_horizon_replans_every_n_steps(ts):
    torch.manual_seed(0)
    policy = FlowMatchingPolicy(
        PolicyConfig(chunk_size=H, n_action_steps=3, hidden_dim=32), ts.norm_stats()
    )
    ctl = RecedingHorizonController(policy.eval(), generator=torch.Generator().manual_seed(0))
    obs = {"agent_pos": np.zeros(4, np.float32), "environment_state": np.zeros(3, np.float32)}
    actions = [ctl.act(obs) for _ in range(7)]
    assert ctl.replans == 3 and all(a.shape == (4,) for a in actions)


def test_configs_validate_with_the_field_named(tmp_path):
    with pytest.raises(ValueError, match="n_action_steps"):
        PolicyConfig(chunk_size=4, n_action_steps=8)
    bad = tmp_path / "train.yaml"
    bad.write_text("steps: 10\npolicy:\n  hidden_dim: -3\n")
    with pytest.raises(ConfigError) as e:
        load_model(TrainConfig, bad)
    assert e.value.field == "policy.hidden_dim"
    (tmp_path / "typo.yaml").write_text("stepz: 10\n")
    with pytest.raises(ConfigError) as e:
        load_model(TrainConfig, tmp_path / "typo.yaml")
    assert e.value.field == "stepz"
    cfg = load_model(TrainConfig, None, steps=7)
    assert cfg.steps == 7 and cfg.policy.chunk_size == 20


def test_learning_rate_schedule():
    cfg = TrainConfig(steps=100, lr=1e-3, warmup_steps=10, lr_min_ratio=0.1)
    assert learning_rate(0, cfg) == pytest.approx(1e-4)
    assert learning_rate(9, cfg) == pytest.approx(1e-3)
    assert learning_rate(10, cfg) == pytest.approx(1e-3)
    assert learning_rate(100, cfg) == pytest.approx(1e-4)
    assert learning_rate(
        50, TrainConfig(steps=100, warmup_steps=0, lr_schedule="constant")
    ) == pytest.approx(1e-3)


def test_training_reduces_the_flow_matching_loss(synth, tmp_path):
    obs, lab, _w = synth
    ts = build_training_set(obs, lab, None, "command", H)
    r = fit(
        ts, tmp_path / "r", _cfg(steps=150, batch_size=32, lr=3e-3, log_every=10), progress=False
    )
    curve = pd.read_csv(r.losses_csv)["loss"].to_numpy()
    assert curve[-20:].mean() < 0.8 * curve[:10].mean()


def test_sample_parameterization_is_the_optimal_velocity_form(ts):
    """``v = (A1_hat - A_tau) / max(1 - tau, eps)``: the last Euler step lands on the MLP's sample."""
    torch.manual_seed(0)
    cfg = PolicyConfig(chunk_size=H, n_action_steps=4, hidden_dim=32, flow_steps=4)
    assert cfg.parameterization == "sample"
    policy = FlowMatchingPolicy(cfg, ts.norm_stats()).eval()
    batch = ts.get_batch(np.arange(5))
    obs = policy.encode_observation(batch)
    a_tau = torch.randn(5, H, policy.action_dim)
    for t in (0.0, 0.5, 0.99):
        tau = torch.full((5,), t)
        x = torch.cat(
            [obs, a_tau.reshape(5, -1), time_embedding(tau, cfg.time_embed_dim)],
            dim=-1,
        )
        sample = policy.velocity(x).reshape(5, H, -1)
        expected = (sample - a_tau) / max(1.0 - t, cfg.tau_eps)
        torch.testing.assert_close(policy.velocity_field(a_tau, tau, obs), expected)
    # a velocity policy's MLP output is the velocity itself
    vcfg = cfg.model_copy(update={"parameterization": "velocity"})
    torch.manual_seed(0)
    vpol = FlowMatchingPolicy(vcfg, ts.norm_stats()).eval()
    tau = torch.full((5,), 0.5)
    x = torch.cat(
        [obs, a_tau.reshape(5, -1), time_embedding(tau, cfg.time_embed_dim)],
        dim=-1,
    )
    torch.testing.assert_close(
        vpol.velocity_field(a_tau, tau, obs), vpol.velocity(x).reshape(5, H, -1)
    )


def test_policy_saved_without_parameterization_loads_as_velocity(ts, tmp_path):
    torch.manual_seed(0)
    cfg = PolicyConfig(chunk_size=H, n_action_steps=4, hidden_dim=32, parameterization="velocity")
    d = save_policy(tmp_path / "p", FlowMatchingPolicy(cfg, ts.norm_stats()))
    meta = json.loads((d / "config.json").read_text())
    del meta["policy"]["parameterization"]
    (d / "config.json").write_text(json.dumps(meta))
    assert load_policy(d).config.parameterization == "velocity"


def _stepwise(policy, batch, generator):
    """The reference integration: :meth:`velocity_field` called at every Euler step."""
    obs_feat = policy.encode_observation(batch)
    b = obs_feat.shape[0]
    a = torch.randn((b, policy.config.chunk_size, policy.action_dim), generator=generator)
    a = a * policy.config.noise_scale
    dt = 1.0 / policy.config.flow_steps
    for k in range(policy.config.flow_steps):
        a = a + dt * policy.velocity_field(a, torch.full((b,), k * dt), obs_feat).float()
    return policy._unnorm("action", a)


@pytest.mark.parametrize("parameterization", ["sample", "velocity"])
@pytest.mark.parametrize("noise_scale", [1.0, 0.3])
def test_sample_actions_equals_the_stepwise_integration(ts, parameterization, noise_scale):
    """The split first layer of ``sample_actions`` is the per-step ``velocity_field`` integration."""
    torch.manual_seed(0)
    cfg = PolicyConfig(
        chunk_size=H,
        n_action_steps=4,
        hidden_dim=32,
        flow_steps=7,
        parameterization=parameterization,
        noise_scale=noise_scale,
    )
    policy = FlowMatchingPolicy(cfg, ts.norm_stats()).eval()
    batch = ts.get_batch(np.arange(6))
    fast = policy.sample_actions(batch, generator=torch.Generator().manual_seed(3))
    ref = _stepwise(policy, batch, torch.Generator().manual_seed(3))
    assert fast.shape == (6, H, policy.action_dim)
    torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5)
    # and it is not the same chunk for another noise draw (the noise is used)
    other = policy.sample_actions(batch, generator=torch.Generator().manual_seed(4))
    assert not torch.allclose(fast, other)
