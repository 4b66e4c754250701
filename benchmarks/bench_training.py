"""Training throughput and rollout speed (issue 5).

* training samples/s of the default policy (H=20, 3x256 MLP, batch 64) on a
  synthetic 14-joint dataset: the CSDW step (eq. 7 with per-target weights)
  against the same model's unweighted Command step (baseline, same run), and
  the CSDW step with 1 vs 2 torch threads;
* rollout trials per minute in ``cable_insertion`` with an untrained policy
  (the cost of the env plus inference, not of success), 1 worker vs 2 workers
  (spawn pool, start-up included);
* under a concurrent CPU load (a busy loop in another process, issue 16): the
  thread policy's default (:func:`csdw_core.threads.resolve_threads`) against
  the previous default (torch's own thread count) and against 1 thread;
* the same through the real ``csdw train`` CLI (:func:`cli_under_load`, ``python -m
  benchmarks.bench_training --cli-under-load``): a small LeRobot dataset made here,
  ``csdw calibrate`` + ``csdw score``, then ``csdw train`` for 2,000 steps per
  variant (default settings, ``--threads 2``, ``--threads 1``) while a busy loop
  runs, samples/s read from each run's ``train_result.json``;
* GPU training throughput (bf16 autocast) only when CUDA is available.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from csdw_core.policy.configuration import PolicyConfig, TrainConfig
from csdw_core.policy.data import TrainingSet
from csdw_core.policy.modeling import FlowMatchingPolicy
from csdw_core.policy.trainer import make_optimizer, training_step
from csdw_core.threads import resolve_threads

TORCH_DEFAULT_THREADS = torch.get_num_threads()
"""torch's own intra-op thread count in this process: the previous default."""


def _training_set(
    setting: str, episodes: int = 20, length: int = 300, seed: int = 0
) -> TrainingSet:
    rng = np.random.default_rng(seed)
    n = episodes * length
    u = np.cumsum(rng.normal(0, 0.02, (n, 14)), axis=0).astype(np.float32)
    return TrainingSet(
        setting=setting,
        chunk_size=PolicyConfig().chunk_size,
        episode_index=np.repeat(np.arange(episodes), length),
        index=np.arange(n),
        frame_index=np.tile(np.arange(length), episodes),
        observations={
            "observation.state": (0.9 * u).astype(np.float32),
            "observation.environment_state": rng.normal(0, 1, (n, 14)).astype(np.float32),
        },
        targets=u,
        weight=(1 + rng.uniform(0, 1, n)).astype(np.float32),
    )


def step_throughput(ts: TrainingSet, cfg: TrainConfig) -> float:
    """Training samples/s of ``cfg.steps`` optimiser steps on ``ts`` (after 3 warm-up steps)."""
    torch.manual_seed(0)
    dev = torch.device(cfg.device)
    policy = FlowMatchingPolicy(cfg.policy, ts.norm_stats()).to(dev)
    opt = make_optimizer(policy, cfg)
    for k in range(3):  # warm-up
        training_step(policy, opt, ts, k, cfg, dev)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for k in range(cfg.steps):
        training_step(policy, opt, ts, k, cfg, dev)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    return cfg.steps * cfg.batch_size / (time.perf_counter() - t0)


def _samples_per_s(setting: str, steps: int, threads: int, device: str = "cpu") -> float:
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return step_throughput(_training_set(setting), TrainConfig(steps=steps, device=device))
    finally:
        torch.set_num_threads(old)


def under_load(steps: int, repeats: int = 3) -> dict:
    """CSDW-step samples/s while a busy loop occupies a core (best of ``repeats``, interleaved)."""
    import subprocess
    import sys

    policy_threads = resolve_threads()
    variants = {
        "policy_default": policy_threads,
        "previous_default": TORCH_DEFAULT_THREADS,
        "one_thread": 1,
    }
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        best: dict[str, float] = {}
        for _ in range(repeats):
            for name, threads in variants.items():
                rate = _samples_per_s("csdw", steps, threads=threads)
                best[name] = max(best.get(name, 0.0), rate)
    finally:
        busy.kill()
        busy.wait()
    return {
        "threads": variants,
        "samples_per_s": {k: round(v, 1) for k, v in best.items()},
        "policy_over_previous": round(best["policy_default"] / best["previous_default"], 3),
        "policy_over_one_thread": round(best["policy_default"] / best["one_thread"], 3),
        "steps": steps,
        "repeats": f"best of {repeats}, interleaved",
        "load": "one `while True: pass` process",
        "target_policy_over_one_thread_ge_0.5": best["policy_default"] / best["one_thread"] >= 0.5,
    }


def cli_under_load(
    steps: int = 2000, episodes: int = 8, repeats: int = 1, previous_steps: int | None = None
) -> dict:
    """``csdw train`` (the console script) under a busy loop: default vs ``--threads``.

    Variants, interleaved ``repeats`` times (best kept): default settings (no
    ``--threads``, ``$CSDW_TORCH_THREADS`` unset: the thread policy decides), the
    previous default (``--threads`` = torch's own count here), and ``--threads 1``.
    The dataset: ``episodes`` x 1,500 frames x 14 channels of the scoring benchmark's
    bimanual arms (v2.1, ``benchmarks.bench_calibrate_score.build_dataset``), calibrated
    and scored with the CLI; the labels are built by ``csdw train --calibration``.
    ``previous_steps`` (default ``steps``) shortens the previous default's run only:
    samples/s is a rate, and under load that variant can run 20x slower.
    """
    import os
    import shutil
    import subprocess
    import sys

    from benchmarks.bench_calibrate_score import build_dataset

    csdw = str(Path(sys.executable).parent / "csdw")
    env = {k: v for k, v in os.environ.items() if k != "CSDW_TORCH_THREADS"}
    variants = {
        "default_settings": [],
        "previous_default": ["--threads", str(TORCH_DEFAULT_THREADS)],
        "one_thread": ["--threads", "1"],
    }
    tmp = Path(tempfile.mkdtemp(prefix="csdw_bench_train_"))
    try:
        root = build_dataset(tmp / "ds", episodes)
        cal, weights = tmp / "calibration.json", tmp / "weights.parquet"
        quiet = {"env": env, "check": True, "stdout": subprocess.DEVNULL}
        subprocess.run([csdw, "calibrate", str(root), "--out", str(cal)], **quiet)
        subprocess.run(
            [csdw, "score", str(root), "--calibration", str(cal), "--out", str(weights)], **quiet
        )
        base = [csdw, "train", str(root), "--weights", str(weights), "--calibration", str(cal)]
        base += ["--setting", "csdw"]
        run_steps = {name: steps for name in variants}
        run_steps["previous_default"] = previous_steps or steps
        best: dict[str, dict] = {}
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            time.sleep(0.5)
            for rep in range(repeats):
                for name, extra in variants.items():
                    run = tmp / f"run_{name}_{rep}"
                    t0 = time.perf_counter()
                    cmd = [*base, "--steps", str(run_steps[name]), "--out", str(run), *extra]
                    subprocess.run(cmd, **quiet)
                    wall = time.perf_counter() - t0
                    result = json.loads((run / "train_result.json").read_text())
                    rate = float(result["samples_per_s"])
                    if rate > best.get(name, {}).get("samples_per_s", 0.0):
                        best[name] = {
                            "samples_per_s": round(rate, 1),
                            "steps": int(result["steps"]),
                            "wall_s": round(wall, 1),
                        }
                    shutil.rmtree(run)
        finally:
            busy.kill()
            busy.wait()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rate = {name: r["samples_per_s"] for name, r in best.items()}
    return {
        "command": "csdw train DS --weights weights.parquet --calibration calibration.json "
        "--setting csdw --steps STEPS --out RUN [--threads N]",
        "variants": {name: " ".join(extra) or "(none)" for name, extra in variants.items()},
        "policy_threads": resolve_threads(),
        "runs": best,
        "default_over_previous": round(rate["default_settings"] / rate["previous_default"], 3),
        "default_over_one_thread": round(rate["default_settings"] / rate["one_thread"], 3),
        "dataset": f"{episodes} episodes x 1500 frames x 14 channels (v2.1)",
        "repeats": f"best of {repeats}, interleaved" if repeats > 1 else "1",
        "load": "one `while True: pass` process",
        "target_default_over_one_thread_ge_0.5": rate["default_settings"] / rate["one_thread"]
        >= 0.5,
    }


def _policy_run(tmp: Path) -> Path:
    import csdw_core.sim as sim
    from csdw_core.policy.checkpoint import save_policy
    from csdw_core.policy.modeling import NormStats

    env = sim.make_env("cable_insertion")
    obs, _ = env.reset(seed=0)
    home = env.home_action()
    env.close()
    rng = np.random.default_rng(0)
    d_e = len(obs["environment_state"])
    stats = NormStats.compute(
        {
            "observation.state": obs["agent_pos"] + 0.01 * rng.normal(size=(64, 14)),
            "observation.environment_state": obs["environment_state"]
            + 0.01 * rng.normal(size=(64, d_e)),
            "action": home + 0.01 * rng.normal(size=(64, 14)),
        }
    )
    torch.manual_seed(0)
    run = tmp / "run"
    save_policy(run / "policy", FlowMatchingPolicy(PolicyConfig(), stats))
    (run / "train_config.json").write_text(json.dumps({"setting": "bench"}))
    return run


def main(quick: bool = False) -> dict:
    from csdw_core.evaluate import evaluate

    steps = 20 if quick else 150
    out: dict = {"machine": f"{torch.get_num_threads()} torch threads, CPU"}
    # interleaved repeats, best of each: the 2 shared cores are noisy (other processes)
    best: dict[tuple[str, int], float] = {}
    for _ in range(3):
        for setting, threads in (("command", 2), ("csdw", 2), ("csdw", 1), ("command", 1)):
            r = _samples_per_s(setting, steps, threads=threads)
            best[setting, threads] = max(best.get((setting, threads), 0.0), r)
    cmd, csdw, csdw_1t = best["command", 2], best["csdw", 2], best["csdw", 1]
    out["train_samples_per_s"] = {
        "csdw_2_threads": round(csdw, 1),
        "command_2_threads_baseline": round(cmd, 1),
        "csdw_over_command": round(csdw / cmd, 3),
        "csdw_1_thread": round(csdw_1t, 1),
        "command_1_thread": round(best["command", 1], 1),
        "csdw_over_command_1_thread": round(csdw_1t / best["command", 1], 3),
        "2_threads_over_1": round(csdw / csdw_1t, 3),
        "steps": steps,
        "repeats": "best of 3, interleaved",
        "batch": TrainConfig().batch_size,
        "policy": "H=20, 3x256 MLP, 14-D state + 14-D env state, 14-D actions",
    }
    out["train_under_load"] = under_load(steps * 2)
    trials = 2 if quick else 8
    max_steps = 150 if quick else 900
    with tempfile.TemporaryDirectory() as tmp:
        run = _policy_run(Path(tmp))
        rates = {}
        for w in (1, 2):
            s = evaluate(
                run,
                "cable_insertion",
                trials=trials,
                workers=w,
                max_steps=max_steps,
                out_dir=Path(tmp) / f"eval{w}",
                progress=False,
            )
            rates[w] = s.trials_per_min
    out["rollout_trials_per_min"] = {
        "1_worker": round(rates[1], 2),
        "2_workers": round(rates[2], 2),
        "2_over_1": round(rates[2] / rates[1], 3),
        "trials": trials,
        "steps_per_trial": max_steps,
        "note": "untrained policy, cable_insertion, spawn start-up included in the 2-worker figure",
    }
    out["gpu_train_samples_per_s"] = gpu_samples_per_s(steps, csdw)
    return out


def gpu_samples_per_s(steps: int, cpu_default: float) -> dict | str:
    """CUDA training samples/s beside CPU: the default policy, and the ``gpu`` profile's policy.

    ``cpu_default``: the default policy's CPU samples/s (2 threads) measured in this run.
    The ``gpu`` profile's policy (its ``train`` fields: width, depth, batch, state delta)
    is timed on CUDA and, for the same few steps, on one CPU thread.
    """
    if not torch.cuda.is_available():
        return "no GPU"
    from csdw_core.pipeline.config import PipelineConfig

    gpu_default = _samples_per_s("csdw", steps * 4, threads=2, device="cuda")
    plan = PipelineConfig(profile="gpu").train
    big = plan.run_config(0).model_copy(update={"steps": steps})
    ts = _training_set("csdw")
    on_gpu = step_throughput(ts, big)
    torch.set_num_threads(1)
    on_cpu = step_throughput(ts, big.model_copy(update={"device": "cpu", "steps": 5}))
    return {
        "default_policy_bf16": round(gpu_default, 1),
        "default_over_cpu_2_threads": round(gpu_default / cpu_default, 2),
        "gpu_profile_policy_bf16": round(on_gpu, 1),
        "gpu_profile_policy_cpu_1_thread": round(on_cpu, 1),
        "gpu_profile_policy": f"{plan.policy.num_layers}x{plan.policy.hidden_dim} MLP, "
        f"batch {plan.batch_size}, state delta {plan.policy.state_delta}",
        "device": torch.cuda.get_device_name(0),
    }


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--cli-under-load",
        action="store_true",
        help="only `csdw train` under a busy loop: default vs --threads 2 vs --threads 1",
    )
    parser.add_argument("--steps", type=int, default=2000, help="--cli-under-load: train steps")
    parser.add_argument("--repeats", type=int, default=1, help="--cli-under-load: repeats")
    parser.add_argument(
        "--previous-steps", type=int, default=None, help="--cli-under-load: steps of --threads 2"
    )
    args = parser.parse_args()
    if args.cli_under_load:
        result = cli_under_load(
            args.steps, repeats=args.repeats, previous_steps=args.previous_steps
        )
        print(json.dumps(result, indent=2))
    else:
        print(json.dumps(main(), indent=2))
