"""The CSDW sample weighter inside lerobot 0.6.1's own update step (ACT, tiny dataset)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from csdw_core.errors import DatasetError
from csdw_core.policy.lerobot_weighter import CSDWSampleWeighter

H = 6
LENGTHS = (14, 9)


def _weights_frame() -> pd.DataFrame:
    rows, start = [], 0
    for ep, t in enumerate(LENGTHS):
        for f in range(t):
            rows.append(
                {
                    "index": start + f,
                    "episode_index": ep,
                    "frame_index": f,
                    "weight": 1.0 + 0.05 * (start + f),
                }
            )
        start += t
    return pd.DataFrame(rows)


def test_weights_are_per_target_clipped_at_episode_end_and_zero_on_padding():
    wf = _weights_frame()
    weighter = CSDWSampleWeighter(wf, chunk_size=H)
    batch = {"index": torch.tensor([0, 10, 13, 14, 20])}
    w, stats = weighter.compute_batch_weights(batch)
    assert w.shape == (5, H)
    by_index = dict(zip(wf["index"], wf["weight"], strict=True))
    np.testing.assert_allclose(w[0].numpy(), [by_index[i] for i in range(6)], rtol=1e-6)
    np.testing.assert_allclose(
        w[1].numpy(), [by_index[i] for i in (10, 11, 12, 13)] + [0, 0], rtol=1e-6
    )
    np.testing.assert_allclose(
        w[2].numpy(), [by_index[13], 0, 0, 0, 0, 0], rtol=1e-6
    )  # last frame of ep 0
    np.testing.assert_allclose(
        w[3].numpy(), [by_index[i] for i in range(14, 20)], rtol=1e-6
    )  # ep 1 start
    np.testing.assert_allclose(
        w[4].numpy(), [by_index[i] for i in (20, 21, 22)] + [0, 0, 0], rtol=1e-6
    )
    # a frame keeps its weight in every chunk: frame 12 is target n = 4..0 of the chunks at 8..12
    w2, _ = weighter.compute_batch_weights({"index": torch.tensor([8, 9, 10, 11, 12])})
    np.testing.assert_allclose(
        w2[[0, 1, 2, 3, 4], [4, 3, 2, 1, 0]].numpy(), by_index[12], rtol=1e-6
    )
    # the batch's own padding is honoured too
    pad = torch.zeros(1, H, dtype=torch.bool)
    pad[0, 4:] = True
    w3, _ = weighter.compute_batch_weights({"index": torch.tensor([0]), "action_is_pad": pad})
    assert (w3[0, 4:] == 0).all() and (w3[0, :4] > 0).all()
    assert stats["mean_weight"] > 1 and 0 < stats["pad_fraction"] < 1
    with pytest.raises(DatasetError) as e:
        weighter.compute_batch_weights({"index": torch.tensor([99])})
    assert e.value.field == "index"


@pytest.mark.slow
def test_lerobot_update_policy_runs_act_with_csdw_weights(tmp_path, lerobot_dataset):
    from accelerate import Accelerator
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.scripts.lerobot_train import update_policy
    from lerobot.utils.feature_utils import dataset_to_policy_features
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    from csdw_core.policy.lerobot_weighter import patch_act_policy

    rng = np.random.default_rng(0)
    episodes = []
    for t in LENGTHS:
        u = np.cumsum(rng.normal(0, 0.1, (t, 4)), axis=0).astype(np.float32)
        episodes.append(
            {
                "action": u,
                "observation.state": (0.9 * u).astype(np.float32),
                "observation.environment_state": rng.normal(0, 1, (t, 3)).astype(np.float32),
            }
        )
    root = lerobot_dataset(tmp_path / "ds", episodes, fps=30)
    ds = LeRobotDataset(
        "test/ds", root=root, delta_timestamps={"action": [i / 30 for i in range(H)]}
    )
    features = dataset_to_policy_features(ds.meta.features)
    cfg = ACTConfig(
        chunk_size=H,
        n_action_steps=H,
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_decoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=8,
        device="cpu",
        push_to_hub=False,
        input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION},
        output_features={k: f for k, f in features.items() if f.type is FeatureType.ACTION},
    )
    patch_act_policy()
    torch.manual_seed(0)
    policy = ACTPolicy(cfg)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    weighter = CSDWSampleWeighter(_weights_frame(), chunk_size=H)
    loader = torch.utils.data.DataLoader(
        ds, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(0)
    )
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    # lerobot-train's own accelerator, one CPU process (what update_policy is called with)
    accelerator = Accelerator(cpu=True)
    policy, optimizer = accelerator.prepare(policy, optimizer)
    meters = {k: AverageMeter(k, ":.3f") for k in ("loss", "grad_norm", "lr", "update_s")}
    tracker = MetricsTracker(8, ds.num_frames, ds.num_episodes, meters)
    before = [p.detach().clone() for p in policy.parameters()]
    losses = []
    for step, raw in enumerate(loader):
        batch = pre(raw)
        assert "index" in batch  # the preprocessor keeps the key the weights are looked up by
        w, _ = weighter.compute_batch_weights(batch)
        assert w.shape == (batch["index"].shape[0], H)
        assert (w[batch["action_is_pad"]] == 0).all()
        # what update_policy will compute: lerobot normalises by the weights' sum (eq. 7 does not)
        torch.manual_seed(100 + step)
        policy.train()
        per_target, _ = policy.forward(batch, reduction="none")
        per_target = per_target.detach()
        expected = float((per_target * w).sum() / (w.sum() + 1e-6))
        paper = float((per_target * w).sum() / per_target.numel())
        torch.manual_seed(100 + step)
        tracker, out = update_policy(
            tracker,
            policy,
            batch,
            optimizer,
            1.0,
            accelerator,
            sample_weighter=weighter,
        )
        assert tracker.loss.val == pytest.approx(expected, rel=1e-5)
        assert expected != pytest.approx(paper, rel=1e-3)
        assert out["sample_weight_mean_weight"] > 1.0
        losses.append(tracker.loss.val)
        if step == 2:
            break
    assert len(losses) == 3 and np.isfinite(losses).all()
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.parameters(), strict=True))
    # with unit weights the per-target mode gives back ACT's own L1 loss
    batch = pre(next(iter(loader)))
    policy.eval()  # no VAE sampling, no dropout: both forwards see the same network
    cfg.use_vae = False
    per_target, _ = policy.forward(batch, reduction="none")
    valid = ~batch["action_is_pad"]
    mean_loss, _ = policy.forward(batch)
    torch.testing.assert_close(per_target.sum() / valid.sum(), mean_loss)


@pytest.mark.slow
def test_lerobot_train_entry_point_trains_act_with_csdw_weights(tmp_path, lerobot_dataset):
    """``python -m csdw_core.policy.lerobot_weighter`` is lerobot-train with the CSDW weighter."""
    import re
    import subprocess
    import sys

    from csdw_core.io.weights_io import WEIGHT_COLUMNS, write_weights

    rng = np.random.default_rng(0)
    episodes = []
    for t in LENGTHS:
        u = np.cumsum(rng.normal(0, 0.1, (t, 4)), axis=0).astype(np.float32)
        episodes.append(
            {
                "action": u,
                "observation.state": (0.9 * u).astype(np.float32),
                "observation.environment_state": rng.normal(0, 1, (t, 3)).astype(np.float32),
            }
        )
    root = lerobot_dataset(tmp_path / "ds", episodes, fps=30)
    weights = tmp_path / "weights.parquet"
    frame = _weights_frame()
    for col in WEIGHT_COLUMNS:
        if col not in frame:
            frame[col] = 0.0
    frame["hybrid"] = False
    write_weights(weights, frame, threshold=0.5, gamma=1.0, percentile=60.0, config_hash="test")
    out = tmp_path / "act_csdw"
    cmd = [
        sys.executable,
        "-m",
        "csdw_core.policy.lerobot_weighter",
        "--dataset.repo_id=local/ds",
        f"--dataset.root={root}",
        "--policy.type=act",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        f"--policy.chunk_size={H}",
        f"--policy.n_action_steps={H}",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--sample_weighting.type=csdw",
        f"--sample_weighting.progress_path={weights}",
        f"--output_dir={out}",
        "--steps=4",
        "--batch_size=4",
        "--num_workers=0",
        "--log_freq=1",
        "--save_freq=4",
        "--wandb.enable=false",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    assert "Creating sample weighter: csdw" in log
    # lerobot logs the weighter's batch statistics with every step
    means = [float(m) for m in re.findall(r"sample_weight_mean_weight:([0-9.]+)", log)]
    assert len(means) == 4 and all(m > 1.0 for m in means)
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").exists()
