"""Two-process gloo data-parallel training on CPU equals one process with the same global batch.

The reference is the trainer's own one-process loop (``trainer.training_step``), not the
distributed code run with one process. Tolerance: 1e-5 relative (+1e-6 absolute) on every
parameter after 5 AdamW steps, 1e-5 relative on every step's loss; the only difference
allowed is float summation order (two half-batch sums and an all_reduce vs one sum).
"""

from __future__ import annotations

import torch

from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.data import build_training_set
from csdw_core.policy.distributed import run_local
from csdw_core.policy.modeling import FlowMatchingPolicy
from csdw_core.policy.trainer import make_optimizer, training_step

H = 8


def _one_process(ts, cfg):
    torch.manual_seed(cfg.seed)
    policy = FlowMatchingPolicy(cfg.policy, ts.norm_stats(cfg.policy.std_floor))
    optimizer = make_optimizer(policy, cfg)
    losses = [
        training_step(policy, optimizer, ts, k, cfg, torch.device("cpu"))["loss"]
        for k in range(cfg.steps)
    ]
    return policy.state_dict(), losses


def test_two_gloo_processes_match_one_process(synth, tmp_path):
    obs, lab, w = synth
    ts = build_training_set(obs, lab, w, "csdw", H)
    cfg = TrainConfig(
        steps=5,
        batch_size=16,
        warmup_steps=1,
        lr=3e-3,
        num_threads=1,
        policy=PolicyConfig(chunk_size=H, n_action_steps=4, hidden_dim=32, num_layers=2),
    )
    assert cfg.grad_clip_norm > 0  # the clipped path is the one exercised
    torch.set_num_threads(1)
    ref_params, ref_losses = _one_process(ts, cfg)
    params, losses, _ = run_local(ts, cfg, world=2, workdir=tmp_path / "ddp")

    torch.testing.assert_close(torch.tensor(losses), torch.tensor(ref_losses), rtol=1e-5, atol=1e-7)
    assert set(params) == set(ref_params)
    moved = 0
    torch.manual_seed(cfg.seed)
    init = FlowMatchingPolicy(cfg.policy, ts.norm_stats(cfg.policy.std_floor)).state_dict()
    for name, ref in ref_params.items():
        torch.testing.assert_close(params[name], ref, rtol=1e-5, atol=1e-6, msg=name)
        moved += int(not torch.equal(ref, init[name]))
    assert moved > 0  # training changed the parameters, so the comparison means something
