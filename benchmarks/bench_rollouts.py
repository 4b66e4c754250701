"""Rollouts: trials one at a time vs in lockstep (one policy call per step for all of them).

Baseline and variant in the same run, on the same trial seeds, one process, one torch
thread: ``csdw_core.evaluate.rollout`` per seed (the baseline) against
``csdw_core.evaluate.rollout_many`` over all seeds, under both executions (receding horizon
and temporal ensembling at 0.01). The policy has the quick profile's architecture (3 x 256
MLP, H = 20, 10 Euler steps, state delta) and is untrained, centred on the home pose, so
every trial runs to the env's time limit: the cost per env step is what is compared, and
the records (steps, stages) of both forms must agree. ``$CSDW_BENCH_POLICY`` = a policy or
run directory benchmarks a trained policy instead (e.g. a quick run's Command policy).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

TASK = "cable_insertion"


def _policy(tmp: Path) -> Any:
    import torch

    import csdw_core.sim as sim
    from csdw_core.evaluate import policy_dir_of
    from csdw_core.policy.checkpoint import load_policy
    from csdw_core.policy.configuration import PolicyConfig
    from csdw_core.policy.modeling import FlowMatchingPolicy, NormStats

    given = os.environ.get("CSDW_BENCH_POLICY")
    if given:
        return load_policy(policy_dir_of(Path(given)))
    env = sim.make_env(TASK)
    obs, _ = env.reset(seed=0)
    home = env.home_action()
    env.close()
    rng = np.random.default_rng(0)
    d_s, d_e = len(obs["agent_pos"]), len(obs["environment_state"])
    stats = NormStats.compute(
        {
            "observation.state": obs["agent_pos"] + 0.01 * rng.normal(size=(64, d_s)),
            "observation.state_delta": 1e-3 * rng.normal(size=(64, d_s)),
            "observation.environment_state": obs["environment_state"]
            + 0.01 * rng.normal(size=(64, d_e)),
            "action": home + 1e-3 * rng.normal(size=(64, len(home))),
        }
    )
    torch.manual_seed(0)
    return FlowMatchingPolicy(PolicyConfig(state_delta=True), stats).eval()


def _same(a: dict, b: dict) -> bool:
    """Equal records (NaN equal to NaN; the wall time left out)."""
    keys = (set(a) | set(b)) - {"wall_s"}
    return all(
        a.get(k) == b.get(k)
        or (
            isinstance(a.get(k), float)
            and isinstance(b.get(k), float)
            and np.isnan(a[k])
            and np.isnan(b[k])
        )
        for k in keys
    )


def main(quick: bool = False) -> dict[str, Any]:
    import tempfile

    import torch

    from csdw_core.evaluate import rollout, rollout_many

    torch.set_num_threads(1)
    n = 4 if quick else 10
    seeds = list(range(50_000, 50_000 + n))
    out: dict[str, Any] = {"task": TASK, "trials": n, "torch_threads": 1}
    with tempfile.TemporaryDirectory() as tmp:
        policy = _policy(Path(tmp))
        for name, coeff in (("receding_horizon", None), ("temporal_ensemble_0.01", 0.01)):
            t = time.perf_counter()
            alone = [rollout(policy, TASK, s, temporal_ensemble=coeff) for s in seeds]
            t_alone = time.perf_counter() - t
            t = time.perf_counter()
            many = rollout_many(policy, TASK, seeds, temporal_ensemble=coeff)
            t_many = time.perf_counter() - t
            steps = sum(r["steps"] for r in alone)
            same = sum(_same(a, b) for a, b in zip(alone, many, strict=True))
            out[name] = {
                "one_at_a_time_s": round(t_alone, 2),
                "lockstep_s": round(t_many, 2),
                "speedup": round(t_alone / t_many, 2),
                "env_steps": steps,
                "us_per_step_one_at_a_time": round(1e6 * t_alone / steps, 1),
                "us_per_step_lockstep": round(1e6 * t_many / steps, 1),
                "identical_records": f"{same}/{n}",
            }
    return out
