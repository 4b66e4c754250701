"""Data-parallel training of one policy across processes with ``torch.distributed``.

Reuses the trainer's pieces (:func:`~csdw_core.policy.trainer.step_generator`,
:func:`~csdw_core.policy.trainer.learning_rate`,
:func:`~csdw_core.policy.trainer.make_optimizer`, the policy and eq. 7's loss) so
that ``W`` processes with a shard each compute the same update as one process
with the whole global batch:

- every rank draws step ``k``'s ``B`` batch rows, flow noise ``(B, H, D)`` and flow
  times ``(B,)`` from the same generator, in the order the one-process
  :func:`~csdw_core.policy.trainer.training_step` draws them, and keeps rows
  ``rank::W`` (so ``B`` must be a multiple of ``W``);
- eq. 7 divides by the global ``B*H`` and is linear in the targets, so each rank's
  loss is its share of the global loss and the gradients are **summed** with one
  ``all_reduce`` (not averaged); clipping and AdamW then run on identical
  gradients on every rank, and the parameters stay identical (rank 0's initial
  parameters are broadcast first).

The result equals the one-process run up to float summation order (the test
checks 1e-5 relative on the parameters after a few steps).

Launch, one process per CPU socket / GPU (gloo on CPU, NCCL on CUDA)::

    torchrun --standalone --nproc-per-node=2 -m csdw_core.policy.distributed \\
        --dataset DATASET --labels labels.parquet --weights weights.parquet \\
        --setting csdw --config train.json --out runs/ddp
    # multi-GPU machine: --nproc-per-node=<GPUs> and "device": "cuda" in train.json;
    # each rank takes GPU LOCAL_RANK; several machines: --nnodes=N --rdzv-endpoint=HOST:PORT.

Checkpoint/resume, losses.csv and the rest of :func:`~csdw_core.policy.trainer.fit`'s
run directory are not reproduced here: rank 0 writes the final policy only.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from csdw_core.policy.configuration import TrainConfig
from csdw_core.policy.data import TrainingSet
from csdw_core.policy.loss import weighted_flow_loss
from csdw_core.policy.modeling import ACTION, ACTION_IS_PAD, ACTION_WEIGHT, FlowMatchingPolicy
from csdw_core.policy.trainer import learning_rate, make_optimizer, step_generator


@dataclass
class DistributedResult:
    """What :func:`train_data_parallel` produced on this rank."""

    policy: FlowMatchingPolicy
    losses: list[float]
    """Global loss (eq. 7 over the whole batch) of every step."""
    samples_per_s: float
    """Global examples per second (all ranks together)."""


def _world() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _all_reduce_sum(tensors: Sequence[torch.Tensor]) -> None:
    """Sum ``tensors`` over ranks in place, with one collective on a flat buffer."""
    if not tensors:
        return
    flat = torch.cat([t.reshape(-1) for t in tensors])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    offset = 0
    for t in tensors:
        n = t.numel()
        t.copy_(flat[offset : offset + n].view_as(t))
        offset += n


def data_parallel_step(
    policy: FlowMatchingPolicy,
    optimizer: torch.optim.Optimizer,
    training_set: TrainingSet,
    step: int,
    cfg: TrainConfig,
    device: torch.device,
) -> float:
    """One optimiser step on this rank's shard of the global batch; returns the global loss."""
    rank, world = _world()
    g = step_generator(cfg.seed, step)
    rows = torch.randint(0, len(training_set), (cfg.batch_size,), generator=g).numpy()
    full = training_set.get_batch(rows)
    b, h, d = full[ACTION].shape
    noise = torch.randn((b, h, d), generator=g)  # the draws compute_loss would make
    tau = torch.rand((b,), generator=g)
    mine = np.arange(rank, b, world)
    batch = {k: v[mine].to(device) for k, v in full.items()}
    lr = learning_rate(step, cfg)
    for group in optimizer.param_groups:
        group["lr"] = lr
    use_bf16 = cfg.bf16 and device.type == "cuda"
    with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=use_bf16):
        per_target = policy.compute_loss(
            batch, noise=noise[mine].to(device), tau=tau[mine].to(device)
        )
    weights = batch[ACTION_WEIGHT] if training_set.setting == "csdw" else None
    # Eq. 7 over the global batch: this shard's sum divided by the global B*H.
    loss = weighted_flow_loss(per_target.float(), weights, batch[ACTION_IS_PAD]) * (
        per_target.shape[0] / b
    )
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    params = [p for p in policy.parameters() if p.requires_grad]
    for p in params:
        if p.grad is None:
            p.grad = torch.zeros_like(p)
    total = loss.detach().reshape(1).clone()
    if world > 1:
        _all_reduce_sum([*(p.grad for p in params), total])
    if cfg.grad_clip_norm > 0:
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip_norm)
    optimizer.step()
    return float(total)


def train_data_parallel(
    training_set: TrainingSet, cfg: TrainConfig, device: torch.device | None = None
) -> DistributedResult:
    """``cfg.steps`` data-parallel steps on this rank (initialise the process group first)."""
    _, world = _world()
    if cfg.batch_size % world:
        raise ValueError(f"batch_size {cfg.batch_size} is not a multiple of {world} processes")
    device = device or torch.device("cpu")
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    policy = FlowMatchingPolicy(cfg.policy, training_set.norm_stats(cfg.policy.std_floor)).to(
        device
    )
    if world > 1:
        for t in [*policy.parameters(), *policy.buffers()]:
            dist.broadcast(t.data, src=0)
    optimizer = make_optimizer(policy, cfg)
    losses = []
    t0 = time.perf_counter()
    for step in range(cfg.steps):
        losses.append(data_parallel_step(policy, optimizer, training_set, step, cfg, device))
    elapsed = max(time.perf_counter() - t0, 1e-9)
    return DistributedResult(policy, losses, cfg.steps * cfg.batch_size / elapsed)


def _spawned(
    rank: int, world: int, init_file: str, ts: TrainingSet, cfg: TrainConfig, out: str
) -> None:
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        result = train_data_parallel(ts, cfg)
        if rank == 0:
            from safetensors.torch import save_file

            state = {k: v.detach().contiguous() for k, v in result.policy.state_dict().items()}
            save_file(state, str(Path(out) / "params.safetensors"))
            (Path(out) / "losses.json").write_text(json.dumps(result.losses))
            (Path(out) / "samples_per_s.json").write_text(json.dumps(result.samples_per_s))
    finally:
        dist.destroy_process_group()


def run_local(
    training_set: TrainingSet, cfg: TrainConfig, world: int, workdir: str | Path
) -> tuple[dict[str, torch.Tensor], list[float], float]:
    """``world`` gloo processes on this machine (CPU); rank 0's parameters, losses, samples/s."""
    import torch.multiprocessing as mp
    from safetensors.torch import load_file

    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    init = work / "rendezvous"
    init.unlink(missing_ok=True)
    mp.spawn(_spawned, args=(world, str(init), training_set, cfg, str(work)), nprocs=world)
    params = load_file(str(work / "params.safetensors"))
    losses = json.loads((work / "losses.json").read_text())
    return params, losses, float(json.loads((work / "samples_per_s.json").read_text()))


def _device_for_rank(cfg: TrainConfig) -> torch.device:
    if cfg.device in ("cuda", "auto") and torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return torch.device("cuda", local)
    return torch.device("cpu")


def main(argv: list[str] | None = None) -> int:
    """Entry point for ``torchrun ... -m csdw_core.policy.distributed``."""
    from csdw_core.io.configs import load_model
    from csdw_core.policy.checkpoint import save_policy
    from csdw_core.policy.data import load_training_set

    parser = argparse.ArgumentParser(prog="csdw_core.policy.distributed", description=__doc__)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--labels", required=True)
    parser.add_argument("--weights")
    parser.add_argument("--setting", required=True)
    parser.add_argument("--config", help="TrainConfig JSON/YAML")
    parser.add_argument("--out", required=True, type=Path)
    args = parser.parse_args(argv)
    cfg = load_model(TrainConfig, args.config) if args.config else TrainConfig()
    device = _device_for_rank(cfg)
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        ts = load_training_set(
            args.dataset, args.labels, args.weights, args.setting, cfg.policy.chunk_size
        )
        result = train_data_parallel(ts, cfg, device)
        if dist.get_rank() == 0:
            save_policy(args.out / "policy", result.policy)
            print(
                f"{cfg.steps} steps on {dist.get_world_size()} processes: final loss "
                f"{result.losses[-1]:.5f}, {result.samples_per_s:.0f} samples/s"
            )
    finally:
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
