"""Inference-only Command diagnostic (issue 12): how trained policies are executed.

Rolls trained policies (e.g. a quick run's Command policies of one task, one per training
seed) out on **validation seeds** (50000.., disjoint from Table 1's evaluation seeds
10000-10049) under several execution variants, with the same weights, and prints one JSON
line per variant: the stage rates per policy, their mean, and the mean wall time per trial.

    .venv/bin/python -m benchmarks.execution_diagnostic TASK POLICY_DIR[,POLICY_DIR...] \\
        TRIALS VARIANT[,VARIANT...]

Variants: ``base`` (the policy's receding horizon), ``n<K>`` (execute K targets per chunk),
``noise0`` (initial flow noise x0), ``ens<C>`` (temporal ensembling with coefficient C,
:mod:`csdw_core.execution`), ``ens<C>s<S>`` (the same, a new chunk every S steps only),
``ens<C>f<F>`` (with F Euler steps). Two worker processes, one torch thread each.
"""

from __future__ import annotations

import json
import sys
import time
from multiprocessing import get_context
from typing import Any

import numpy as np

VALIDATION_SEED = 50_000


def _controller(policy: Any, variant: str, generator: Any) -> tuple[Any, Any]:
    """``(policy with the variant's config, controller)``."""
    from csdw_core.execution import TemporalEnsembleController
    from csdw_core.policy.modeling import RecedingHorizonController

    base = getattr(policy, "_diagnostic_base_config", policy.config)
    policy._diagnostic_base_config = base
    policy.config = base
    if variant == "base":
        return policy, RecedingHorizonController(policy, generator=generator)
    if variant == "noise0":
        policy.config = base.model_copy(update={"noise_scale": 0.0})
        return policy, RecedingHorizonController(policy, generator=generator)
    if variant.startswith("n") and variant[1:].isdigit():
        return policy, RecedingHorizonController(
            policy, n_action_steps=int(variant[1:]), generator=generator
        )
    if variant.startswith("ens"):
        body, _, flow_steps = variant[3:].partition("f")
        coeff, _, stride = body.partition("s")
        if flow_steps:
            policy.config = base.model_copy(update={"flow_steps": int(flow_steps)})
        every = int(stride or 1)
        return policy, TemporalEnsembleController(policy, float(coeff), generator, every=every)
    raise SystemExit(f"unknown variant {variant!r}")


def _job(args: tuple[str, str, str, int]) -> tuple[str, str, dict]:
    import torch

    import csdw_core.evaluate as ev
    import csdw_core.execution as execution

    task, policy_dir, variant, seed = args
    torch.set_num_threads(1)
    policy = ev._load_cached(policy_dir)
    orig = execution.make_controller

    def make(p: Any, temporal_ensemble: Any, generator: Any = None) -> Any:
        return _controller(p, variant, generator)[1]

    execution.make_controller = make
    try:
        rec = ev.rollout(policy, task, seed)
    finally:
        execution.make_controller = orig
    return policy_dir, variant, rec


def main(argv: list[str]) -> int:
    if len(argv) != 4:
        print(__doc__, file=sys.stderr)
        return 2
    task, dirs, trials, variants = argv[0], argv[1].split(","), int(argv[2]), argv[3].split(",")
    jobs = [
        (task, d, v, VALIDATION_SEED + i) for d in dirs for v in variants for i in range(trials)
    ]
    t0 = time.time()
    out: dict[tuple[str, str], list[dict]] = {}
    with get_context("spawn").Pool(2) as pool:
        for d, v, rec in pool.imap_unordered(_job, jobs, chunksize=4):
            out.setdefault((d, v), []).append(rec)
    first = next(iter(out.values()))[0]
    stages = [k for k, val in first.items() if isinstance(val, bool)]
    for v in variants:
        per = [
            {s: round(float(np.mean([r[s] for r in out[(d, v)]])), 3) for s in stages} for d in dirs
        ]
        wall = float(np.mean([r["wall_s"] for d in dirs for r in out[(d, v)]]))
        mean = {s: round(float(np.mean([p[s] for p in per])), 3) for s in stages}
        line = {"task": task, "variant": v, "trials": trials, "per_policy": per, "mean": mean}
        print(json.dumps(line | {"trial_wall_s": round(wall, 2)}))
    print(json.dumps({"wall_s": round(time.time() - t0, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
