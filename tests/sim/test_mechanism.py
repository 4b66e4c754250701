"""The paper's mechanism in the simulator, and the operator's own success.

Command replay of a demonstration reaches the final stage; State-as-Action
replay (future measured positions as targets) fails full insertion on the
insertion tasks but still places the package. The latch is sized so that
``K_ax * d < F < K_ax * (d + c)`` at the operator's insertion pose.
"""

from __future__ import annotations

import numpy as np
import pytest

from csdw_core.constants import TASK_STAGES
from csdw_core.sim import make_env, replay, response_lags, state_as_action
from csdw_core.sim.config import SimConfig
from csdw_core.sim.teleop import SCRIPTS, Operator, run_demo

pytestmark = pytest.mark.slow


def _engaged_env(task: str, seed: int):
    """Drive the operator until the plug engages; return the env at that pose."""
    env = make_env(task, terminate_on_success=False)
    env.reset(seed=seed)
    op = Operator(env, np.random.default_rng([seed, 1]))
    script = SCRIPTS[task](op)
    for _ in range(1500):
        next(script)
        env.step(op.action())
        if env.engaged:
            return env
    raise AssertionError("operator never engaged the plug")


@pytest.mark.parametrize("task", ["cable_insertion", "connector_mating"])
def test_latch_sized_between_state_and_command_push(task):
    env = _engaged_env(task, seed=0)
    k_ax = env.axial_stiffness()
    ins = env.ins_cfg
    state_push = k_ax * ins.seat_travel + ins.friction
    command_push = k_ax * (ins.seat_travel + ins.overshoot[0]) - ins.friction
    assert state_push < ins.latch_force < command_push, (k_ax, state_push, command_push)


@pytest.mark.parametrize("task", ["cable_insertion", "connector_mating"])
def test_state_as_action_fails_insertion_command_succeeds(task):
    cfg = SimConfig()
    seeds = range(4)
    saa_full = 0
    for seed in seeds:
        demo = run_demo(task, seed, cfg)
        assert demo.success, f"operator failed seed {seed}"
        assert demo.stage_frames["alignment"] < demo.stage_frames["full_insertion"]
        cmd = replay(task, seed, demo.commands, cfg)
        assert cmd["full_insertion"], f"command replay failed seed {seed}"
        lags = response_lags(demo.commands, demo.states)
        assert 2 <= int(np.median(lags)) <= 8  # response time of a compliant, delayed arm
        saa = replay(task, seed, state_as_action(demo), cfg, hold_s=1.0)
        saa_full += saa["full_insertion"]
    assert saa_full <= 1, f"State-as-Action seated the part in {saa_full} of {len(seeds)} seeds"


def test_state_as_action_still_places_the_package():
    cfg = SimConfig()
    placed = 0
    for seed in range(3):
        demo = run_demo("package_transfer", seed, cfg)
        assert demo.success
        assert replay("package_transfer", seed, demo.commands, cfg)["placement"]
        placed += replay("package_transfer", seed, state_as_action(demo), cfg, hold_s=1.0)[
            "placement"
        ]
    assert placed >= 2


def test_command_overshoot_below_latch_fails_demo():
    """Ablation direction: an operator who does not push past K*c < F cannot seat the plug."""
    from csdw_core.sim.config import InsertionConfig

    weak = SimConfig(cable=InsertionConfig(overshoot=(0.0, 0.0), overshoot_step=0.0))
    demo = run_demo("cable_insertion", 0, weak)
    assert demo.stages[:, 0].any() and not demo.success


@pytest.mark.parametrize("task", list(TASK_STAGES))
def test_operator_success_rate(task):
    results = [run_demo(task, seed).success for seed in range(100, 110)]
    assert sum(results) >= 9, results


@pytest.mark.parametrize("task", list(TASK_STAGES))
def test_demo_streams_and_phases(task):
    demo = run_demo(task, 1)
    t = demo.num_frames
    assert demo.commands.shape == (t, 14) and demo.states.shape == (t, 14)
    assert demo.env_state.shape[0] == t and demo.phases.shape == (t,)
    # 100 Hz state samples spanning the demonstration
    dt = np.diff(demo.state_times)
    assert np.allclose(dt, 0.01, atol=1e-9)
    assert demo.state_times[-1] >= (t - 1) / 30
    # gripper: command in [0, 1], state is an opening in metres
    assert demo.commands[:, 6].min() >= 0 and demo.commands[:, 6].max() <= 1
    assert 0 <= demo.states[:, 6].min() and demo.states[:, 6].max() <= 0.08
    # held grippers: command closed while the fingers stay open on the object (unmet request)
    held = demo.commands[:, 6] > 0.99
    assert held.any() and demo.states[held, 6].min() > 0.015
    names = {"free", "grasping", "holding", "constrained_contact"}
    if task != "connector_mating":  # there the left hand keeps holding the mated pair
        names.add("released")
    from csdw_core.constants import PHASES

    seen = {PHASES[p] for p in np.unique(demo.phases)}
    assert names <= seen, seen
