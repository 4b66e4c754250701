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
        mechanism={"task": "cable_insertion", "stiffness_scale": [1.0, 8.0]},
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

    mechanism = {
        r.data.params["stiffness_scale"]: r for r in _runs(client, "csdw-ablations/mechanism")
    }
    assert set(mechanism) == {"1.0", "8.0"}
    for r in mechanism.values():
        assert r.data.params["train_seeds"] == "1" and r.data.params["steps"] == "4"
        assert {"state_rate", "command_rate", "gap", "p", "margin"} <= set(r.data.metrics)
    assert mechanism["8.0"].data.metrics["k_ax"] > 4 * mechanism["1.0"].data.metrics["k_ax"]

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
    assert "| cable_insertion | 8 |" in report  # the learned mechanism row at stiffness x8
    assert (Path(plan.report_dir) / "localisation_cable_insertion.png").stat().st_size > 0


class _Recording(ablations.InlineExecutor):
    """Runs every stage inline and records each map call's stage and params."""

    def __init__(self) -> None:
        self.maps: list[tuple[str, list]] = []

    def map(self, stage, work, group, params):
        self.maps.append((stage, list(params)))
        return super().map(stage, work, group, params)


def test_learn_many_maps_every_training_at_once_and_keeps_each_jobs_trials(tmp_path):
    from csdw_core.pipeline.config import PipelineConfig

    config = PipelineConfig(
        profile="tiny",
        source={"tasks": ["cable_insertion"], "episodes": 2},
        train={"settings": ["state", "command"], "seeds": [0, 1], "steps": 4, "batch_size": 8},
        evaluation={"trials": 2, "videos": 0, "chunk": 1},
        work_dir=str(tmp_path / "work"),
    )
    ex = _Recording()
    data = ablations.prepare(config, "cable_insertion", ex)
    jobs = [ablations.LearnJob(config, "cable_insertion", s, data) for s in ("state", "command")]
    other = ablations.LearnJob(config, "connector_mating", "state", data)
    with pytest.raises(ValueError, match="share one work directory and task"):
        ablations.learn_many([jobs[0], other], ex)
    ex.maps.clear()
    batched = ablations.learn_many(jobs, ex)

    (train_stage, trains), (eval_stage, evals) = ex.maps
    assert (train_stage, eval_stage) == ("train", "evaluate")
    assert [(p.setting, p.config.seed) for p in trains] == [
        ("state", 0),
        ("state", 1),
        ("command", 0),
        ("command", 1),
    ]
    assert len(evals) == 4 * 2  # four policies x two trials in chunks of one
    run_dirs = {p.run_dir for p in evals}
    assert len(run_dirs) == 4

    for k, (job, frame) in enumerate(zip(jobs, batched, strict=True)):
        assert sorted(frame.train_seed.unique()) == [0, 1] and len(frame) == 4
        ex.maps.clear()
        alone = ablations.learn_many([job], ex)[0]  # the cache: the same stage directories
        pd.testing.assert_frame_equal(frame, alone)
        # and this job's trials came from its own policies, not a neighbour's
        assert {p.run_dir for p in ex.maps[1][1]} == {p.run_dir for p in evals[4 * k : 4 * k + 4]}


def test_learned_mechanism_report_checks_the_quasi_static_prediction():
    from csdw_core import ablations_report

    def lines(gap_low, gap_high):
        res = ablations_stats.Results()
        res.mechanism = pd.DataFrame(
            {
                "task": ["cable_insertion"] * 3,
                "stiffness_scale": [1.0, 4.0, 8.0],
                "margin": [0.22, 0.88, 1.75],
                "state_rate": [0.0, 0.2, 0.9],
                "command_rate": [0.6, 0.6, 0.9],
                "gap": [0.6, 0.4, 0.0],
                "gap_low": gap_low,
                "gap_high": gap_high,
                "p": [0.001, 0.01, 1.0],
                "trials": [50] * 3,
                "episodes": [80] * 3,
                "steps": [32000] * 3,
                "train_seeds": [1] * 3,
            }
        )
        return "\n".join(ablations_report._learned_mechanism_lines(res))

    agree = lines([0.4, 0.2, -0.1], [0.8, 0.6, 0.1])
    assert "3 of 3 points agree." in agree and "| 32000 | 1 |" in agree
    # a gap that stays open above margin 1 and one that closes below it both disagree
    disagree = lines([0.4, -0.1, 0.1], [0.8, 0.5, 0.3])
    assert "1 of 3 points agree; disagreeing: x4 (margin 0.88), x8 (margin 1.75)." in disagree
