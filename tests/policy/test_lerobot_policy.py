"""The project's flow-matching policy as the LeRobot policy ``csdw_flow``.

Checks: the LeRobot config mirrors PolicyConfig; a converted run computes the same chunks as
the project policy when loaded through LeRobot's factory; forward's reductions; the
``csdw_eq7`` weighter makes lerobot's own ``update_policy`` take exactly the eq. 7 step;
``lerobot-eval`` runs a trained policy on the csdw env; ``lerobot-train`` trains csdw_flow.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import synth_episodes

from csdw_core.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.data import build_training_set
from csdw_core.policy.loss import weighted_flow_loss
from csdw_core.policy.modeling import ACTION_IS_PAD, ACTION_WEIGHT
from csdw_core.policy.trainer import fit

H = 6
PLUGIN = "csdw_core.policy.lerobot_policy"


def _train(tmp_path, d_s=4, d_e=3, setting="csdw", steps=4):
    obs, labels, weights = synth_episodes(d_s=d_s, d_e=d_e)
    ts = build_training_set(obs, labels, weights, setting, H)
    cfg = TrainConfig(
        policy=PolicyConfig(chunk_size=H, n_action_steps=3, hidden_dim=32, num_layers=2),
        steps=steps,
        batch_size=8,
        warmup_steps=1,
        device="cpu",
        checkpoint_every=steps,
    )
    return fit(ts, tmp_path / "run", cfg, progress=False), ts


def test_config_mirrors_policy_config_and_validates():
    from csdw_core.policy.lerobot_policy import CsdwFlowConfig

    cfg = CsdwFlowConfig(device="cpu")
    assert cfg.type == "csdw_flow"
    for name, field in PolicyConfig.model_fields.items():
        if name == "image_keys":
            continue
        assert getattr(cfg, name) == field.default, name
    assert cfg.policy_config() == PolicyConfig()
    with pytest.raises(ValueError, match="n_action_steps"):
        CsdwFlowConfig(device="cpu", chunk_size=4, n_action_steps=8)
    with pytest.raises(ValueError, match="time_embed_dim"):
        CsdwFlowConfig(device="cpu", time_embed_dim=7)


@pytest.mark.slow
def test_converted_run_loads_through_lerobot_factory_and_matches(tmp_path):
    """make_policy(pretrained) + the saved processors give the project policy's chunk."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from csdw_core.policy.checkpoint import load_policy
    from csdw_core.policy.lerobot_policy.convert import main as convert_main
    from csdw_core.sim.lerobot_env import CsdwEnvConfig

    result, ts = _train(tmp_path, d_s=14, d_e=14)
    assert convert_main([str(result.out_dir)]) == 0
    out = result.out_dir / "lerobot_policy"
    saved = json.loads((out / "config.json").read_text())
    assert saved["type"] == "csdw_flow" and saved["chunk_size"] == H
    cfg = PreTrainedConfig.from_pretrained(out)
    cfg.pretrained_path = out
    policy = make_policy(cfg, env_cfg=CsdwEnvConfig(task="CableInsertion-v0"))
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(out))

    project = load_policy(result.policy_dir)
    batch = ts.get_batch([0, 7, 40])
    obs = {k: batch[k] for k in (OBS_STATE, OBS_ENV_STATE)}
    want = project.sample_actions(obs, generator=torch.Generator().manual_seed(5))
    chunk = policy.predict_action_chunk(pre(dict(obs)), generator=torch.Generator().manual_seed(5))
    got = post(chunk)
    assert got.shape == (3, H, 14)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    # receding horizon: n_action_steps actions from one chunk, then a re-plan
    policy.reset()
    one = {k: v[:1] for k, v in pre(dict(obs)).items() if isinstance(v, torch.Tensor)}
    torch.manual_seed(0)
    first = [policy.select_action(one) for _ in range(3)]
    assert all(a.shape == (1, 14) for a in first) and len(policy._queue) == 0
    # a second conversion into the same place is refused, --overwrite replaces it
    assert convert_main([str(result.out_dir)]) == 2
    assert convert_main([str(result.out_dir), "--overwrite"]) == 0


def test_convert_refuses_a_directory_without_a_policy(tmp_path, capsys):
    from csdw_core.policy.lerobot_policy.convert import main as convert_main

    (tmp_path / "run").mkdir()
    assert convert_main([str(tmp_path / "run")]) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "run" / "lerobot_policy").exists()


def test_processor_stats_get_the_std_floor():
    from lerobot.configs import FeatureType, PolicyFeature

    from csdw_core.policy.lerobot_policy import CsdwFlowConfig
    from csdw_core.policy.lerobot_policy.processor_csdw_flow import floor_stats

    cfg = CsdwFlowConfig(
        device="cpu",
        input_features={OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(2,))},
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(2,))},
    )
    stats = {
        OBS_STATE: {"mean": np.zeros(2), "std": np.array([0.0, 2.0])},
        ACTION: {"mean": np.zeros(2), "std": np.array([1e-9, 0.5])},
    }
    out = floor_stats(cfg, stats)
    torch.testing.assert_close(out[OBS_STATE]["std"], torch.tensor([cfg.std_floor, 2.0]))
    torch.testing.assert_close(out[ACTION]["std"], torch.tensor([cfg.std_floor, 0.5]))


def _lerobot_policy(tmp_path):
    from csdw_core.policy.lerobot_policy.convert import to_lerobot

    result, ts = _train(tmp_path)
    from csdw_core.policy.checkpoint import load_policy

    policy, _ = to_lerobot(load_policy(result.policy_dir))
    return policy, ts


def test_forward_reductions(tmp_path):
    policy, ts = _lerobot_policy(tmp_path)
    batch = ts.get_batch(np.arange(len(ts) - 10, len(ts)))  # chunks run past the episode end
    assert batch[ACTION_IS_PAD].any()
    plain = {k: v for k, v in batch.items() if k != ACTION_WEIGHT}
    torch.manual_seed(1)
    per_target = policy.model.compute_loss(plain)
    torch.manual_seed(1)
    mean, info = policy.forward(plain)
    torch.testing.assert_close(mean, weighted_flow_loss(per_target, None, batch[ACTION_IS_PAD]))
    torch.manual_seed(1)
    none, _ = policy.forward(plain, reduction="none")
    assert none.shape == (10, H) and (none[batch[ACTION_IS_PAD]] == 0).all()
    torch.testing.assert_close(none, per_target * ~batch[ACTION_IS_PAD])
    torch.manual_seed(1)
    eq7, _ = policy.forward(batch, reduction="none")
    want = weighted_flow_loss(per_target, batch[ACTION_WEIGHT], batch[ACTION_IS_PAD])
    assert eq7.shape == (1,)
    torch.testing.assert_close(eq7[0], want)
    assert 0 < info["pad_fraction"] < 1
    with pytest.raises(ValueError, match="reduction"):
        policy.forward(plain, reduction="sum")


@pytest.mark.parametrize("loss", ["eq7", "lerobot"])
def test_lerobot_update_policy_takes_the_chosen_loss(tmp_path, loss):
    """lerobot_train.update_policy with the CSDW weighter: eq. 7 exactly, or sum(w l)/sum(w)."""
    import copy

    from accelerate import Accelerator
    from lerobot.scripts.lerobot_train import update_policy
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    from csdw_core.policy.lerobot_weighter import CSDWSampleWeighter

    policy, ts = _lerobot_policy(tmp_path)
    _, _, weights = synth_episodes()
    weighter = CSDWSampleWeighter(weights, chunk_size=H, loss=loss)
    rows = np.arange(len(ts) - 12, len(ts))
    full = ts.get_batch(rows)
    target = full[ACTION_WEIGHT]  # the per-target weights the weighter must look up
    batch = {k: v for k, v in full.items() if k != ACTION_WEIGHT}

    reference = copy.deepcopy(policy)
    opt_ref = torch.optim.SGD(reference.parameters(), lr=0.1)
    torch.manual_seed(3)
    per_target = reference.model.compute_loss(batch)
    if loss == "eq7":
        want = weighted_flow_loss(per_target, target, batch[ACTION_IS_PAD])
    else:
        want = (per_target * ~batch[ACTION_IS_PAD] * target).sum() / (target.sum() + 1e-6)
    want.backward()
    opt_ref.step()
    want = float(want.detach())

    optimizer = torch.optim.SGD(policy.parameters(), lr=0.1)
    metrics = MetricsTracker(
        8,
        1,
        1,
        {
            "loss": AverageMeter("loss"),
            "grad_norm": AverageMeter("gn"),
            "lr": AverageMeter("lr"),
            "update_s": AverageMeter("s"),
        },
    )
    torch.manual_seed(3)
    metrics, _ = update_policy(
        metrics,
        policy,
        dict(batch),
        optimizer,
        0.0,
        Accelerator(cpu=True),
        sample_weighter=weighter,
    )
    assert metrics.loss.val == pytest.approx(want, rel=1e-6)
    if loss == "eq7":
        assert metrics.loss.val == want  # bit-exact: 1024 / (1024 + 1e-6) == 1 in float32
    for p, q in zip(policy.parameters(), reference.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-6, atol=1e-7)


def test_eq7_weighting_refused_for_other_policies():
    from types import SimpleNamespace

    import lerobot.utils.sample_weighting as sw
    from lerobot.utils.sample_weighting import SampleWeightingConfig

    import csdw_core.policy.lerobot_policy  # noqa: F401  (patches make_sample_weighter)

    act = SimpleNamespace(name="act", config=SimpleNamespace(chunk_size=H))
    with pytest.raises(ValueError, match="csdw_flow"):
        sw.make_sample_weighter(
            SampleWeightingConfig(type="csdw_eq7", progress_path="w.parquet"), act, "cpu"
        )


def _weights_file(tmp_path, frame):
    from csdw_core.io.weights_io import WEIGHT_COLUMNS, write_weights

    frame = frame.copy()
    for col in WEIGHT_COLUMNS:
        if col not in frame:
            frame[col] = 0.0
    frame["hybrid"] = False
    path = tmp_path / "weights.parquet"
    write_weights(path, frame, threshold=0.5, gamma=1.0, percentile=60.0, config_hash="test")
    return path


@pytest.mark.slow
def test_lerobot_eval_runs_a_trained_policy_on_the_csdw_env(tmp_path):
    """Train a few steps, convert, ``lerobot-eval`` one episode (sync env, batch 1)."""
    from csdw_core.policy.lerobot_policy.convert import export_lerobot_policy

    result, _ = _train(tmp_path, d_s=14, d_e=14, setting="command")
    policy_dir = export_lerobot_policy(result.policy_dir, tmp_path / "lerobot_policy")
    out = tmp_path / "eval"
    cmd = [
        str(Path(sys.executable).parent / "lerobot-eval"),
        f"--plugin.discover_packages_path={PLUGIN}",
        f"--policy.path={policy_dir}",
        "--policy.device=cpu",
        "--env.type=csdw",
        "--env.discover_packages_path=csdw_core.sim",
        "--env.task=CableInsertion-v0",
        "--env.episode_length=25",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--eval.use_async_envs=false",
        f"--output_dir={out}",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    assert info["per_task"][0]["task_group"] == "csdw"
    assert len(info["per_task"][0]["metrics"]["successes"]) == 1


@pytest.mark.slow
def test_lerobot_train_trains_csdw_flow_with_camera_and_eq7_weights(tmp_path):
    """Plain ``lerobot-train --policy.type=csdw_flow`` on a rendered dataset with CSDW weights."""
    import re

    from policy_fixtures import CAMERA, make_rendered_dataset

    from csdw_core.policy.lerobot_policy.convert import load_lerobot_policy

    root, _, weights, _ = make_rendered_dataset(tmp_path / "ds", episodes=2, steps=10)
    weights_file = _weights_file(tmp_path, weights)
    out = tmp_path / "train"
    cmd = [
        str(Path(sys.executable).parent / "lerobot-train"),
        f"--policy.discover_packages_path={PLUGIN}",
        "--policy.type=csdw_flow",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        f"--policy.chunk_size={H}",
        "--policy.n_action_steps=2",
        "--policy.hidden_dim=32",
        "--policy.image_size=24",
        "--dataset.repo_id=local/ds",
        f"--dataset.root={root}",
        "--sample_weighting.type=csdw_eq7",
        f"--sample_weighting.progress_path={weights_file}",
        f"--output_dir={out}",
        "--steps=3",
        "--batch_size=4",
        "--num_workers=0",
        "--log_freq=1",
        "--save_freq=3",
        "--wandb.enable=false",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    assert "Creating sample weighter: csdw_eq7" in log
    means = [float(m) for m in re.findall(r"sample_weight_mean_weight:([0-9.]+)", log)]
    assert len(means) == 3 and all(m > 1.0 for m in means)  # weights are 1 + score
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    policy, pre, post = load_lerobot_policy(ckpt)
    assert policy.config.type == "csdw_flow" and list(policy.config.image_features) == [CAMERA]
    obs = {
        "observation.state": torch.zeros(1, 14),
        "observation.environment_state": torch.zeros(1, 14),
        CAMERA: torch.full((1, 3, 48, 64), 0.5),
    }
    chunk = post(policy.predict_action_chunk(pre(obs)))
    assert chunk.shape == (1, H, 14) and torch.isfinite(chunk).all()


def test_lerobot_select_action_temporal_ensembling_matches_the_project_controller(tmp_path):
    """``temporal_ensemble_coeff`` gives LeRobot's ``select_action`` the rollouts' execution."""
    from csdw_core.execution import TemporalEnsembleController
    from csdw_core.policy.checkpoint import load_policy
    from csdw_core.policy.lerobot_policy import CsdwFlowConfig
    from csdw_core.policy.lerobot_policy.convert import export_lerobot_policy, load_lerobot_policy

    with pytest.raises(ValueError, match="temporal_ensemble_coeff"):
        CsdwFlowConfig(device="cpu", temporal_ensemble_coeff=float("nan"))
    result, ts = _train(tmp_path, d_s=14, d_e=14)
    out = export_lerobot_policy(result.policy_dir, tmp_path / "lr", temporal_ensemble=0.5)
    policy, pre, post = load_lerobot_policy(out)
    assert policy.config.temporal_ensemble_coeff == 0.5
    project = load_policy(result.policy_dir)
    ctl = TemporalEnsembleController(project, 0.5, generator=torch.Generator().manual_seed(1))
    gen = torch.Generator().manual_seed(1)
    policy.reset()
    batch = ts.get_batch(np.arange(H + 3))
    for t in range(H + 3):  # past a full window of H chunks
        state = batch[OBS_STATE][t].numpy()
        obs = {"agent_pos": state, "environment_state": batch[OBS_ENV_STATE][t].numpy()}
        want = ctl.act(obs)
        one = {
            OBS_STATE: batch[OBS_STATE][t : t + 1],
            OBS_ENV_STATE: batch[OBS_ENV_STATE][t : t + 1],
        }
        got = post(policy.select_action(pre(one), generator=gen))
        np.testing.assert_allclose(got[0].numpy(), want, rtol=1e-4, atol=1e-4)
    assert ctl.replans == H + 3
