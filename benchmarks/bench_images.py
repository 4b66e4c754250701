"""Training samples/s with a camera input against the state-only policy (issue 14).

The default policy (H=20, 3x256 MLP, batch 64) on the synthetic 14-joint set of
:mod:`benchmarks.bench_training`, with and without one ``observation.images.top``
camera of uint8 frames at the default ``image_size`` (64x64, the small CNN encoder).
The frames are random: throughput depends on shapes, not on pixel values. One torch
thread (the safe default on the shared 2-core machine, STACK-NOTES), best of 3
interleaved repeats; the GPU figure (bf16 autocast) only when CUDA is available.
"""

from __future__ import annotations

import json

import numpy as np
import torch

from benchmarks.bench_training import _training_set, step_throughput
from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.data import TrainingSet

CAMERA = "observation.images.top"


def _with_camera(ts: TrainingSet, size: int, seed: int = 0) -> TrainingSet:
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, size=(len(ts), 3, size, size), dtype=np.uint8)
    return TrainingSet(
        setting=ts.setting,
        chunk_size=ts.chunk_size,
        episode_index=ts.episode_index,
        index=ts.index,
        frame_index=ts.frame_index,
        observations={**ts.observations, CAMERA: frames},
        targets=ts.targets,
        weight=ts.weight,
    )


def _samples_per_s(images: bool, steps: int, device: str = "cpu", episodes: int = 20) -> float:
    policy_cfg = PolicyConfig(image_keys=(CAMERA,) if images else ())
    cfg = TrainConfig(policy=policy_cfg, steps=steps, device=device)
    ts = _training_set("csdw", episodes=episodes)
    if images:
        ts = _with_camera(ts, policy_cfg.image_size)
    return step_throughput(ts, cfg)


def main(quick: bool = False) -> dict:
    steps = 10 if quick else 60
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    best = {False: 0.0, True: 0.0}
    try:
        for _ in range(3):
            for images in (False, True):
                best[images] = max(best[images], _samples_per_s(images, steps))
    finally:
        torch.set_num_threads(old)
    size = PolicyConfig().image_size
    out: dict = {
        "cpu_train_samples_per_s": {
            "state_only": round(best[False], 1),
            "with_camera": round(best[True], 1),
            "camera_over_state_only": round(best[True] / best[False], 3),
            "steps": steps,
            "batch": TrainConfig().batch_size,
            "threads": 1,
            "repeats": "best of 3, interleaved",
            "camera": f"1 camera, uint8 {size}x{size}, CNN 3 conv layers -> 64 features",
        }
    }
    if torch.cuda.is_available():
        gpu = {im: _samples_per_s(im, steps * 4, device="cuda") for im in (False, True)}
        out["gpu_train_samples_per_s"] = {
            "state_only": round(gpu[False], 1),
            "with_camera": round(gpu[True], 1),
            "camera_over_state_only": round(gpu[True] / gpu[False], 3),
            "device": torch.cuda.get_device_name(0),
        }
    else:
        out["gpu_train_samples_per_s"] = "no GPU"
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
