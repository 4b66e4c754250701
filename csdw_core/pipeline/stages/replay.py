"""Stage ``replay``: open-loop Command vs State-as-Action replays at one simulator config.

One grid point of the mechanism sweep (:mod:`csdw_core.ablations`): for every
seed, the scripted operator records a demonstration under ``sim``, then its
recorded commands and its State-as-Action targets (the State setting's labels,
:func:`csdw_core.sim.replay.state_as_action`) are replayed open loop from the
same seed under the same ``sim``. ``K_ax`` is measured where the operator first
engages the part, so the quasi-static margin ``K_ax d / (F + f)`` of every trial
comes from the same controller and pose as its outcome.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import ClassVar

import pandas as pd
from pydantic import Field

from csdw_core.pipeline.stages.base import StageParams, StageResult
from csdw_core.sim.config import SimConfig

NAME = "replay"
CODE = ("sim", "labels.py", "calibration.py", "calibration_model.py", "pipeline/stages/replay.py")
RESUMABLE = False

HOLD_S = 1.0
"""Seconds the last State-as-Action target is held after the demonstration's length."""


class Params(StageParams):
    task: str
    """Insertion task (``cable_insertion`` or ``connector_mating``)."""
    seeds: tuple[int, ...] = Field(..., min_length=1)
    """Demonstration seeds (each is also its replays' reset seed)."""
    sim: SimConfig = SimConfig()
    """The simulator config of this grid point (demonstrations and replays)."""


class Result(StageResult):
    ARTIFACTS: ClassVar[tuple[str, ...]] = ("trials",)

    trials: Path
    """``replay.parquet``: per seed, demo success, Command and State outcomes, K_ax, margin."""
    command_rate: float
    """Share of seeds whose Command replay reached full insertion."""
    state_rate: float
    """Share of seeds whose State-as-Action replay reached full insertion."""
    demo_rate: float
    """Share of seeds whose operator demonstration reached full insertion."""
    k_ax: float
    """Mean ``K_ax`` (N/m) at engagement over the seeds where it was measured (NaN: none)."""
    margin: float
    """Quasi-static margin ``K_ax d / (F + f)`` at the mean ``K_ax``."""


def label(params: Params) -> str:
    return f"{params.task} seeds {params.seeds[0]}-{params.seeds[-1]}"


def margin(k_ax: float, sim: SimConfig, task: str) -> float:
    """``K_ax d / (F + f)``: the State push over what the latch and friction resist."""
    ins = _insertion(sim, task)
    return float(k_ax * ins.seat_travel / (ins.latch_force + ins.friction))


def _insertion(sim: SimConfig, task: str):
    from csdw_core.sim.registry import get_task

    cls = get_task(task).task_cls
    if not hasattr(cls, "insertion_config"):
        raise ValueError(f"task {task} has no insertion (choose an insertion task)")
    return cls.insertion_config(sim)


def run(params: Params, out: Path) -> Result:
    """Record, replay both ways and measure ``K_ax`` for every seed; write ``replay.parquet``."""
    from csdw_core.sim.replay import engaged_axial_stiffness, replay, state_as_action
    from csdw_core.sim.teleop import run_demo

    rows = []
    for seed in params.seeds:
        demo = run_demo(params.task, seed, params.sim)
        cmd = replay(params.task, seed, demo.commands, params.sim)
        saa = replay(params.task, seed, state_as_action(demo), params.sim, hold_s=HOLD_S)
        k_ax = engaged_axial_stiffness(params.task, seed, params.sim)
        rows.append(
            {
                "task": params.task,
                "seed": int(seed),
                "demo": bool(demo.success),
                "command": bool(cmd["full_insertion"]),
                "state": bool(saa["full_insertion"]),
                "command_aligned": bool(cmd["alignment"]),
                "state_aligned": bool(saa["alignment"]),
                "k_ax": k_ax,
                "margin": margin(k_ax, params.sim, params.task),
            }
        )
    table = pd.DataFrame(rows)
    path = out / "replay.parquet"
    table.to_parquet(path, index=False)
    measured = table["k_ax"].dropna()
    k_mean = float(measured.mean()) if len(measured) else math.nan
    return Result(
        trials=path,
        command_rate=float(table["command"].mean()),
        state_rate=float(table["state"].mean()),
        demo_rate=float(table["demo"].mean()),
        k_ax=k_mean,
        margin=margin(k_mean, params.sim, params.task),
    )
