"""lerobot-train's weighted reduction against the paper's eq. 7 over a few steps (issue 14).

LeRobot's ``update_policy`` reduces per-target losses with ``sum(w*l) / sum(w)``; eq. 7 is
``sum(w*l) / (B*H)``. Per batch they differ by the factor ``B*H / sum(w)`` (padding counts
as weight 0). Both runs here are lerobot's own ``update_policy`` on the ``csdw_flow``
policy (AdamW and grad-norm clip 1.0 from its preset), from the same initial weights,
with the same batches, flow noise and flow times, for ``steps`` steps; weights are
``1 + U(0, 1)`` (the bench_training set) and a heavier-tailed ``1 + 4 U^4``.
Each pair runs with the preset's grad-norm clip (1.0) and without clipping. Reported: the
factor over the batches, how many steps' eq. 7 gradient norm exceeded 1 (then clipping
removes any constant scale), the relative difference of the final parameters
``|p_lerobot - p_eq7| / |p_eq7 - p_init|``, and both runs' eq. 7 loss on a fixed
evaluation batch at the end.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pandas as pd
import torch

from benchmarks.bench_training import _training_set
from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.modeling import ACTION_IS_PAD, ACTION_WEIGHT, FlowMatchingPolicy


def _weights_frame(ts, weight: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame({"index": ts.index, "episode_index": ts.episode_index, "weight": weight})


def _run(policy, ts, weighter, steps: int, batch_size: int, clip: float):
    from accelerate import Accelerator
    from lerobot.scripts.lerobot_train import update_policy
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    cfg = policy.config
    optimizer = cfg.get_optimizer_preset().build(policy.parameters())
    meters = {k: AverageMeter(k) for k in ("loss", "grad_norm", "lr", "update_s")}
    metrics = MetricsTracker(batch_size, len(ts), 1, meters)
    acc = Accelerator(cpu=True)
    factors, grad_norms = [], []
    for k in range(steps):
        g = np.random.default_rng(k)
        rows = g.integers(0, len(ts), batch_size)
        batch = {kk: v for kk, v in ts.get_batch(rows).items() if kk != ACTION_WEIGHT}
        w = ts.get_batch(rows)[ACTION_WEIGHT]
        factors.append(float(w.numel() / w.sum()))
        torch.manual_seed(k)
        metrics, _ = update_policy(
            metrics,
            policy,
            batch,
            optimizer,
            clip,
            acc,
            sample_weighter=weighter,
        )
        grad_norms.append(float(metrics.grad_norm.val))
    return policy, factors, grad_norms


def _eq7_loss(policy, ts) -> float:
    from csdw_core.policy.loss import weighted_flow_loss

    rows = np.arange(0, len(ts), max(1, len(ts) // 256))
    batch = ts.get_batch(rows)
    torch.manual_seed(12345)
    with torch.no_grad():
        per_target = policy.model.compute_loss(batch)
    return float(weighted_flow_loss(per_target, batch[ACTION_WEIGHT], batch[ACTION_IS_PAD]))


def main(quick: bool = False) -> dict:
    from csdw_core.policy.lerobot_policy.convert import to_lerobot
    from csdw_core.policy.lerobot_weighter import CSDWSampleWeighter

    steps = 10 if quick else 50
    batch_size = TrainConfig().batch_size
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    out: dict = {"steps": steps, "batch": batch_size, "policy": "default csdw_flow (H=20, 3x256)"}
    try:
        base = _training_set("csdw", episodes=10)
        rng = np.random.default_rng(1)
        weightings = {
            "1+U": 1 + rng.uniform(0, 1, len(base)),
            "1+4U^4": 1 + 4 * rng.uniform(0, 1, len(base)) ** 4,
        }
        for name, weight in weightings.items():
            base.weight = weight.astype(np.float32)
            torch.manual_seed(0)
            init, _ = to_lerobot(FlowMatchingPolicy(PolicyConfig(), base.norm_stats()))
            frame = _weights_frame(base, base.weight)
            out[name] = {"weight_mean": round(float(weight.mean()), 3)}
            for clip_name, clip in (
                ("clip_1.0", init.config.optimizer_grad_clip_norm),
                ("no_clip", 0.0),
            ):
                runs, norms = {}, {}
                for mode in ("lerobot", "eq7"):
                    weighter = CSDWSampleWeighter(frame, chunk_size=base.chunk_size, loss=mode)
                    runs[mode], factors, norms[mode] = _run(
                        copy.deepcopy(init), base, weighter, steps, batch_size, clip
                    )
                a = torch.cat([p.detach().flatten() for p in runs["lerobot"].parameters()])
                b = torch.cat([p.detach().flatten() for p in runs["eq7"].parameters()])
                a0 = torch.cat([p.detach().flatten() for p in init.parameters()])
                out[name]["factor_BH_over_sum_w"] = {
                    "mean": round(float(np.mean(factors)), 4),
                    "min": round(float(np.min(factors)), 4),
                    "max": round(float(np.max(factors)), 4),
                }
                out[name][clip_name] = {
                    "steps_with_eq7_grad_norm_above_1": int(np.sum(np.array(norms["eq7"]) > 1.0)),
                    "param_diff_over_update": float(
                        f"{float((a - b).norm() / (b - a0).norm().clamp_min(1e-12)):.3g}"
                    ),
                    "eq7_loss_after_lerobot_run": round(_eq7_loss(runs["lerobot"], base), 5),
                    "eq7_loss_after_eq7_run": round(_eq7_loss(runs["eq7"], base), 5),
                }
            out[name]["eq7_loss_at_init"] = round(_eq7_loss(init, base), 5)
    finally:
        torch.set_num_threads(old)
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
