"""Simulation speed and operator success (issue 3).

Per task: simulated seconds per wall second of ``env.step`` replaying a
recorded demonstration (no pixels, one process = one core), the same for bare
``mj_step`` on the same model and state trajectory (the baseline; the ratio is
the Python overhead of the env), and the scripted operator's success rate over
seeded episodes (100 per task; ``quick``: 10).
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from csdw_core.constants import TASKS
from csdw_core.sim import make_env
from csdw_core.sim.config import COMMAND_HZ
from csdw_core.sim.teleop import run_demo


def _env_rate(task: str, actions: np.ndarray, seed: int) -> tuple[float, int]:
    env = make_env(task, terminate_on_success=False)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    wall = time.perf_counter() - t0
    return len(actions) / COMMAND_HZ / wall, len(actions)


def _bare_rate(task: str, seed: int, n_frames: int) -> float:
    env = make_env(task, terminate_on_success=False)
    env.reset(seed=seed)
    m, d = env.model, env.data
    steps = n_frames * env.substeps
    t0 = time.perf_counter()
    mujoco.mj_step(m, d, steps)
    wall = time.perf_counter() - t0
    return steps * m.opt.timestep / wall


def main(quick: bool = False) -> dict:
    n_seeds = 10 if quick else 100
    out: dict = {"seeds_per_task": n_seeds}
    for task in TASKS:
        demo = run_demo(task, 0)
        rtf_env, frames = _env_rate(task, demo.commands, 0)
        rtf_bare = _bare_rate(task, 0, frames)
        t0 = time.perf_counter()
        ok = [run_demo(task, 1000 + s).success for s in range(n_seeds)]
        wall = time.perf_counter() - t0
        out[task] = {
            "env_realtime_factor": round(rtf_env, 1),
            "env_steps_per_s": round(rtf_env * COMMAND_HZ, 1),
            "bare_mj_step_realtime_factor": round(rtf_bare, 1),
            "env_over_bare_ratio": round(rtf_env / rtf_bare, 3),
            "operator_success": f"{sum(ok)}/{n_seeds}",
            "operator_success_rate": sum(ok) / n_seeds,
            "demo_wall_s_mean": round(wall / n_seeds, 3),
        }
        print(task, out[task], flush=True)
    return out


if __name__ == "__main__":  # pragma: no cover
    import json

    print(json.dumps(main(quick=True), indent=2))
