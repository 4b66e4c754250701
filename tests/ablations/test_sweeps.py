"""The ablation sweeps (issue 13): known answers of the mechanism, and a tiny sweep through the flow."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from csdw_core import ablations, ablations_stats
from csdw_core.config import CsdwConfig
from csdw_core.pipeline.stages import replay
from csdw_core.sim.config import ArmConfig, SimConfig


@pytest.mark.parametrize("task", ["connector_mating", "cable_insertion"])
def test_replay_extremes_stiff_state_seats_soft_does_not(task, tmp_path):
    """Very stiff controller: the State target's push K_ax d beats latch + friction; very soft: not."""
    out = {}
    for scale in (8.0, 0.5):
        sim = SimConfig(arm=ArmConfig(stiffness_scale=scale))
        d = tmp_path / f"k{scale}"
        d.mkdir()
        res = replay.run(replay.Params(task=task, seeds=(0,), sim=sim), d)
        out[scale] = (res, pd.read_parquet(res.trials).iloc[0])
    stiff, soft = out[8.0][1], out[0.5][1]
    assert stiff["demo"] and stiff["command"] and stiff["state"]
    assert soft["demo"] and soft["command"] and not soft["state"]
    # the quasi-static margin is on the matching side of 1 at both extremes
    assert out[8.0][0].margin > 1 > out[0.5][0].margin
    # K_ax scales with the joint stiffness (same pose up to the operator's closed loop)
    assert 10 < out[8.0][0].k_ax / out[0.5][0].k_ax < 22


def test_default_stiffness_scale_leaves_the_controller_unchanged():
    arm = ArmConfig()
    assert arm.joint_stiffness == arm.stiffness and arm.joint_damping == arm.damping
    scaled = ArmConfig(stiffness_scale=4.0)
    assert scaled.joint_stiffness == tuple(4.0 * k for k in arm.stiffness)
    assert scaled.joint_damping == tuple(2.0 * d for d in arm.damping)
    with pytest.raises(ValueError, match="stiffness_scale"):
        ArmConfig(stiffness_scale=0.0)


def test_sim_at_sets_one_knob_on_the_task_latch():
    base = SimConfig()
    sim = ablations.sim_at(base, "connector_mating", "latch_force", 0.5)
    assert sim.connector.latch_force == 0.5 and sim.cable == base.cable
    sim = ablations.sim_at(base, "cable_insertion", "seat_travel", 0.024)
    assert sim.cable.seat_travel == 0.024 and sim.connector == base.connector
    assert ablations.sim_at(base, "cable_insertion", "latency_ms", 120.0).latency_ms == 120.0
    with pytest.raises(ValueError, match="unknown axis"):
        ablations.sim_at(base, "cable_insertion", "gravity", 1.0)


def test_closing_margin_fit_recovers_a_known_threshold():
    rng = np.random.default_rng(0)
    m = np.exp(rng.uniform(np.log(0.1), np.log(5.0), size=400))
    p = 1 / (1 + np.exp(-6 * np.log(m / 1.5)))  # true m50 = 1.5
    fit = ablations_stats.fit_closing_margin(m, rng.random(400) < p)
    assert 1.3 < fit["m50"] < 1.7 and fit["slope"] > 0
    step = ablations_stats.fit_closing_margin(
        np.array([0.2, 0.5, 0.9, 1.2, 2.0]), np.array([0, 0, 0, 1, 1])
    )
    assert step["below_all_fail"] == 0.9 and step["above_all_seat"] == 1.2
    assert 0.9 < step["m50"] < 1.2


def test_weighting_arms_change_only_their_fields():
    base = CsdwConfig()
    assert ablations_stats.ARMS["gamma=2"].config(base).gamma == 2.0
    without = ablations_stats.ARMS["without C_r"].config(base).profile_weights
    assert without[0] == 0 and abs(sum(without) - 1) < 1e-12
    literal = ablations_stats.ARMS["literal"].config(base)
    assert literal.unresolved == "literal" and literal.gamma == base.gamma
    assert ablations_stats.ARMS["gamma=0"].setting == "command"
    # a variant switch added at its default leaves every published config hash unchanged
    assert CsdwConfig(channel_group="all").config_hash() == base.config_hash()
    assert CsdwConfig(channel_group="arms").config_hash() != base.config_hash()


def test_channel_group_pools_only_that_group():
    from csdw_core.scoring import _in_group

    gripper = np.array([False, True, False, True])
    assert _in_group(gripper, "arms").tolist() == [True, False, True, False]
    assert _in_group(gripper, "grippers").tolist() == gripper.tolist()
    assert _in_group(gripper, "all").all()


# --------------------------------------------------------------------------- the flow


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    from prefect.testing.utilities import prefect_test_harness

    home = tmp_path_factory.mktemp("prefect-home")
    old = os.environ.get("PREFECT_HOME")
    os.environ["PREFECT_HOME"] = str(home)
    with prefect_test_harness(server_startup_timeout=120):
        yield
    if old is None:
        os.environ.pop("PREFECT_HOME", None)
    else:
        os.environ["PREFECT_HOME"] = old


def _runs(client, experiment: str):
    exp = client.get_experiment_by_name(experiment)
    assert exp is not None, f"no MLflow experiment {experiment}"
    return client.search_runs([exp.experiment_id], max_results=100)


@pytest.mark.slow
def test_tiny_sweep_through_the_flow_logs_one_run_per_point(harness, tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    from flows.ablations import ablations_flow

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    plan = ablations.AblationPlan(
        profile="custom",
        base={
            "profile": "tiny",
            "source": {"tasks": ["cable_insertion"], "episodes": 2},
            "train": {"settings": ["csdw"], "steps": 4, "batch_size": 8},
            "evaluation": {"trials": 1, "videos": 0, "chunk": 1},
            "work_dir": str(tmp_path / "work"),
        },
        replay={
            "tasks": ["connector_mating"],
            "seeds": 1,
            "stiffness_scale": [0.5, 8.0],
            "latency_ms": [],
            "seat_travel": [],
            "latch_force": [],
        },
        weighting={
            "arms": ["gamma=2"],
            "tasks": ["cable_insertion"],
            "learned_arms": ["gamma=2"],
            "learned_tasks": ["cable_insertion"],
        },
        report_dir=str(tmp_path / "report"),
    )
    result = ablations_flow(plan)
    client = MlflowClient(uri)

    replays = _runs(client, "csdw-ablations/replay")
    assert len(replays) == 2
    by_scale = {r.data.params["stiffness_scale"]: r for r in replays}
    assert set(by_scale) == {"0.5", "8.0"}
    for r in replays:
        assert (
            r.data.params["axis"] == "stiffness_scale"
            and r.data.params["task"] == "connector_mating"
        )
        assert {"command_rate", "state_rate", "gap", "margin", "k_ax"} <= set(r.data.metrics)
    assert by_scale["8.0"].data.metrics["state_rate"] == 1.0
    assert by_scale["0.5"].data.metrics["state_rate"] == 0.0

    weighting = {r.info.run_name: r for r in _runs(client, "csdw-ablations/weighting")}
    assert set(weighting) == {"default", "gamma=2"}
    assert weighting["gamma=2"].data.params["gamma"] == "2.0"
    assert weighting["default"].data.params["gamma"] == "1.0"
    for r in weighting.values():
        assert "cable_insertion/constrained_contact/auroc" in r.data.metrics
        assert "cable_insertion/full_insertion/rate" in r.data.metrics
    assert "cable_insertion/full_insertion/diff_vs_default" in weighting["gamma=2"].data.metrics

    (parent,) = _runs(client, "csdw-ablations")
    assert parent.info.run_id == result["parent_run_id"] and parent.info.status == "FINISHED"
    artifacts = {f.path for f in client.list_artifacts(parent.info.run_id, "report")}
    assert {"report/ablations.md", "report/gap_vs_margin.png"} <= artifacts
    report = (Path(plan.report_dir) / "ablations.md").read_text()
    assert "connector_mating | stiffness_scale | 8 " in report
    assert (Path(plan.report_dir) / "localisation_cable_insertion.png").stat().st_size > 0
