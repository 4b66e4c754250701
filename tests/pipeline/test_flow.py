"""The whole flow on a tiny profile: Prefect's test harness, a real sqlite MLflow store.

Covers issue 6's acceptance tests: parent and child runs with params, metrics
and artifacts; a real Prefect server + serving process triggered through
``prefect deployment run``; and a kill during training followed by a rerun that
recomputes nothing finished and ends equal to an uninterrupted run.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]

# Small enough for CI, large enough that every stage, setting and map runs.
TINY = {
    "profile": "tiny",
    "source": {"kind": "sim", "tasks": ["cable_insertion", "package_transfer"], "episodes": 2},
    "train": {"steps": 12, "batch_size": 16},
    "evaluation": {"trials": 2, "videos": 0, "chunk": 1},
}


def _config(tmp: Path, **extra):
    from csdw_core.pipeline import PipelineConfig, deep_merge

    data = deep_merge(TINY, {"work_dir": str(tmp / "work"), "report_dir": str(tmp / "report")})
    return PipelineConfig(**deep_merge(data, extra))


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


@pytest.fixture
def mlflow_uri(tmp_path, monkeypatch):
    uri = f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    (tmp_path / "mlruns").mkdir()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri


@pytest.fixture
def scored_dataset(tmp_path: Path) -> tuple[str, str, dict]:
    """(dataset root, calibration.json, scoring config) of three tracking episodes."""
    from lerobot_builders import make_lerobot_dataset, tracking_episode

    from csdw_core.config import CsdwConfig
    from csdw_core.pipeline.stages import calibrate

    root = make_lerobot_dataset(
        tmp_path / "ds", [tracking_episode(90, 3, seed=s) for s in range(3)], fps=30
    )
    scoring = CsdwConfig()
    out = tmp_path / "calib"
    out.mkdir()
    result = calibrate.run(calibrate.Params(dataset=root, scoring=scoring), out)
    return str(root), str(result.calibration), scoring


def _runs(client: MlflowClient, experiment: str):
    exp = client.get_experiment_by_name(experiment)
    assert exp is not None, f"no MLflow experiment {experiment}"
    return client.search_runs([exp.experiment_id], max_results=1000)


def _artifact_paths(client: MlflowClient, run_id: str, path: str | None = None) -> set[str]:
    out = set()
    for f in client.list_artifacts(run_id, path):
        if f.is_dir:
            out |= _artifact_paths(client, run_id, f.path)
        else:
            out.add(f.path)
    return out


def test_flow_logs_parent_and_child_runs(harness, mlflow_uri, tmp_path):
    from flows.pipeline import full_pipeline

    config = _config(tmp_path)
    result = full_pipeline(config)
    client = MlflowClient(mlflow_uri)

    (parent,) = _runs(client, "csdw")
    assert parent.info.status == "FINISHED"
    assert parent.data.params["train.steps"] == "12"
    assert parent.data.params["source.kind"] == "sim"
    assert {"report/table.md", "report/table.csv", "report/gains.png"} <= _artifact_paths(
        client, parent.info.run_id
    )
    assert (tmp_path / "report" / "table.md").read_text() == result["markdown"]

    for task in ("cable_insertion", "package_transfer"):
        runs = _runs(client, f"csdw/{task}")
        by_name = {r.info.run_name: r for r in runs}
        short = task.split("_")[0]
        (task_run,) = [r for r in runs if r.info.run_name.startswith(f"{short} · pipeline · ")]
        assert task_run.data.tags["csdw.pipeline_run"] == parent.info.run_id
        for stage in ("simulate", "ingest", "calibrate", "score", "diagnostics", "labels"):
            run = by_name[f"{stage} · {short}"]
            assert run.data.tags["mlflow.parentRunId"] == task_run.info.run_id
        assert "sim.latency_ms" in by_name[f"simulate · {short}"].data.params
        assert "calibration.json" in _artifact_paths(
            client, by_name[f"calibrate · {short}"].info.run_id
        )
        score_artifacts = _artifact_paths(client, by_name[f"score · {short}"].info.run_id)
        assert "weights.parquet" in score_artifacts
        figures = _artifact_paths(client, by_name[f"diagnostics · {short}"].info.run_id)
        assert any(p.startswith("figures/") and p.endswith(".png") for p in figures)
        assert "labels.parquet" in _artifact_paths(client, by_name[f"labels · {short}"].info.run_id)
        for setting in ("state", "command", "hybrid", "csdw"):
            run = by_name[f"{setting} · {short} · s0"]
            assert run.data.tags["mlflow.parentRunId"] == task_run.info.run_id
            assert run.data.params["setting"] == setting
            # The full resolved configs, not only what the profile overrode.
            assert run.data.params["train.steps"] == "12"
            assert "train.policy.chunk_size" in run.data.params
            assert run.data.params["scoring.gamma"] == "1.0"
            history = client.get_metric_history(run.info.run_id, "train/loss")
            assert len(history) >= 2 and all(m.value > 0 for m in history)
            final = [
                s for s in ("full_insertion", "placement") if f"eval/{s}/rate" in run.data.metrics
            ]
            assert final, f"no final-stage success metric in {sorted(run.data.metrics)}"
            rate = run.data.metrics[f"eval/{final[0]}/rate"]
            assert (
                run.data.metrics[f"eval/{final[0]}/ci_low"]
                <= rate
                <= run.data.metrics[f"eval/{final[0]}/ci_high"]
            )
            artifacts = _artifact_paths(client, run.info.run_id)
            assert "eval/trials.parquet" in artifacts and "eval/summary.json" in artifacts
            assert "checkpoint/policy/model.safetensors" in artifacts
            # the resume state (model + AdamW moments per kept step) stays in the work dir
            assert not any(p.startswith("checkpoint/checkpoints/") for p in artifacts)
            assert (Path(run.data.tags["csdw.train_dir"]) / "checkpoints").is_dir()
            assert run.inputs.dataset_inputs, "dataset not logged as a run input"
            assert run.data.metrics["train/wall_time_s"] > 0
            assert (
                run.data.tags["csdw.prefect_flow_run_id"]
                == parent.data.tags["csdw.prefect_flow_run_id"]
            )

    # every run is tagged with the commit and the top Prefect flow run, which holds the artifacts
    assert parent.data.tags["csdw.git_commit"] != "unknown"
    top = parent.data.tags["csdw.prefect_flow_run_id"]
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterKey

    with get_client(sync_client=True) as pc:
        assert (
            pc.read_flow_run(top).name
            and pc.read_flow(pc.read_flow_run(top).flow_id).name == "csdw"
        )
        (table,) = pc.read_artifacts(
            artifact_filter=ArtifactFilter(key=ArtifactFilterKey(any_=["csdw-table"]))
        )
        assert str(table.flow_run_id) == top
        assert "MLflow pipeline run" in table.data
        names = {r.name for r in pc.read_task_runs(limit=200)}
    assert "train cable_insertion csdw seed 0" in names
    assert any(n.startswith("evaluate package_transfer ") for n in names)
    # one summary run per setting: its whole Table 1 row as metrics
    summary = {r.data.params["setting"]: r for r in _runs(client, "csdw/summary")}
    assert set(summary) == {"state", "command", "hybrid", "csdw"}
    assert "cable_insertion/full_insertion/rate" in summary["csdw"].data.metrics
    assert "package_transfer/placement/ci_high" in summary["state"].data.metrics
    # every policy is an MLflow model; the best setting per task is registered (alias "best")
    for task in ("cable_insertion", "package_transfer"):
        for run in _runs(client, f"csdw/{task}"):
            if "csdw.setting" in run.data.tags:
                assert run.data.tags["csdw.model_uri"] == f"runs:/{run.info.run_id}/policy_model"
        best = client.get_model_version_by_alias(f"csdw-{task}", "best")
        assert best.tags["setting"] in {"state", "command", "hybrid", "csdw"}


def test_bad_parameters_are_rejected_naming_the_field(harness):
    from prefect.exceptions import ParameterTypeError

    from flows.pipeline import full_pipeline

    with pytest.raises(ParameterTypeError) as info:
        full_pipeline(config={"profile": "tiny", "train": {"settings": ["telepathy"]}})
    assert "config.train.settings" in str(info.value)
    assert "telepathy" in str(info.value)


def test_mapped_scoring_on_a_local_dask_cluster(harness, scored_dataset, tmp_path):
    """The score stage mapped on prefect-dask's local cluster equals the thread runner's."""
    from prefect import flow

    from csdw_core.pipeline import PipelineConfig
    from csdw_core.pipeline.stages import score
    from flows.pipeline import PrefectExecutor, make_task_runner

    dataset, calibration, scoring = scored_dataset
    params = [
        score.Params(dataset=dataset, calibration=calibration, scoring=scoring, episodes=(e,))
        for e in range(3)
    ]

    def run(runner: str, work: Path) -> pd.DataFrame:
        cfg = PipelineConfig(profile="tiny", runner=runner, max_workers=2)

        @flow(task_runner=make_task_runner(cfg))
        def mapped() -> list:
            return PrefectExecutor().map("score", str(work), "t", params)

        results = mapped()
        assert [r.cached for r in results] == [False] * 3
        return pd.concat([pd.read_parquet(r.scores) for r in results], ignore_index=True)

    dask = run("dask", tmp_path / "dask")
    threads = run("thread", tmp_path / "threads")
    assert len(dask) == len(threads) == 270
    pd.testing.assert_frame_equal(dask, threads)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_deployment_run_through_real_servers(tmp_path):
    """make serve's servers, then `prefect deployment run csdw/full-pipeline`, then MLflow runs."""
    from flows.services import Ports, down, up

    state = tmp_path / "serve"
    ports = Ports(prefect=_free_port(), mlflow=_free_port())
    try:
        info = up(state, ports, timeout=180)
        env = dict(os.environ, **{k: v for k, v in info.items() if k != "state"})
        config = json.loads(_config(tmp_path).model_dump_json())
        config["source"]["tasks"] = ["package_transfer"]
        config["train"]["settings"] = ["command", "csdw"]
        proc = subprocess.run(
            [
                str(Path(sys.executable).parent / "prefect"),
                "deployment",
                "run",
                "csdw/full-pipeline",
                "--params",
                json.dumps({"config": config}),
                "--watch",
                "--watch-timeout",
                "600",
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=660,
            cwd=REPO,
        )
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        client = MlflowClient(info["MLFLOW_TRACKING_URI"])
        names = {r.info.run_name for r in _runs(client, "csdw/package_transfer")}
        assert {"command · package · s0", "csdw · package · s0"} <= names
        (parent,) = _runs(client, "csdw")
        assert parent.info.status == "FINISHED"
    finally:
        stopped = down(state)
    assert set(stopped) == {"prefect", "mlflow", "deployment"}


def _flow_cmd(config_path: Path) -> list[str]:
    return [sys.executable, "-m", "flows.run", "--config", str(config_path)]


def test_kill_during_training_then_rerun_resumes(tmp_path):
    """Kill the flow while a policy trains; the rerun repeats nothing finished and equals a clean run."""
    env = dict(
        os.environ,
        MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'mlflow.db'}",
        PREFECT_HOME=str(tmp_path / "prefect-home"),
        PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="120",
    )
    extra = {
        "source": {"tasks": ["package_transfer"]},
        "train": {"settings": ["csdw"], "steps": 400, "checkpoint_every": 50},
    }
    killed_cfg = _config(tmp_path / "killed", **extra)
    clean_cfg = _config(tmp_path / "clean", **extra)
    for name, cfg in (("killed", killed_cfg), ("clean", clean_cfg)):
        (tmp_path / f"{name}.json").write_text(cfg.model_dump_json())

    proc = subprocess.Popen(
        _flow_cmd(tmp_path / "killed.json"),
        env=env,
        cwd=REPO,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    work = Path(killed_cfg.work_dir)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        if list(work.glob("package_transfer/.train-*.partial/**/*.safetensors")):
            break
        if proc.poll() is not None:
            pytest.fail("flow finished before it could be killed during training")
        time.sleep(0.5)
    else:
        pytest.fail("training never wrote a checkpoint")
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {
        p.name: p.stat().st_mtime_ns
        for p in (work / "package_transfer").iterdir()
        if not p.name.startswith(".")
    }
    assert any(k.startswith("labels-") for k in before), (
        "labels stage had not finished before the kill"
    )

    rerun = subprocess.run(
        _flow_cmd(tmp_path / "killed.json"), env=env, cwd=REPO, capture_output=True, text=True
    )
    assert rerun.returncode == 0, rerun.stdout[-3000:] + rerun.stderr[-3000:]
    after = {
        p.name: p.stat().st_mtime_ns
        for p in (work / "package_transfer").iterdir()
        if not p.name.startswith(".")
    }
    for name, mtime in before.items():
        assert after[name] == mtime, f"finished stage {name} was recomputed"

    clean = subprocess.run(
        _flow_cmd(tmp_path / "clean.json"), env=env, cwd=REPO, capture_output=True, text=True
    )
    assert clean.returncode == 0, clean.stdout[-3000:] + clean.stderr[-3000:]
    a = pd.read_parquet(Path(killed_cfg.report_dir) / "trials.parquet")
    b = pd.read_parquet(Path(clean_cfg.report_dir) / "trials.parquet")
    pd.testing.assert_frame_equal(a, b)
    # The trained weights are identical too, not only the rollout outcomes, and the
    # killed run really resumed from a checkpoint rather than starting over.
    (ka,) = work.glob("package_transfer/train-*/policy/model.safetensors")
    (kb,) = Path(clean_cfg.work_dir).glob("package_transfer/train-*/policy/model.safetensors")
    assert ka.read_bytes() == kb.read_bytes()
    result = json.loads((ka.parent.parent / "train_result.json").read_text())
    assert result["resumed_from"] is not None and 0 < result["resumed_from"] < 400
