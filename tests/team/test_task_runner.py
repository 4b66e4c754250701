"""``CSDW_DASK_SCHEDULER`` points the Dask task runner at an existing scheduler."""

from __future__ import annotations


def test_dask_runner_uses_an_existing_scheduler_when_given(monkeypatch):
    from prefect_dask import DaskTaskRunner

    from csdw_core.pipeline import PipelineConfig
    from flows.pipeline import make_task_runner

    cfg = PipelineConfig(profile="tiny", runner="dask", max_workers=3)
    monkeypatch.delenv("CSDW_DASK_SCHEDULER", raising=False)
    local = make_task_runner(cfg)
    assert isinstance(local, DaskTaskRunner) and local.address is None
    assert local.cluster_kwargs["n_workers"] == 3
    monkeypatch.setenv("CSDW_DASK_SCHEDULER", "tcp://127.0.0.1:8786")
    shared = make_task_runner(cfg)
    assert shared.address == "tcp://127.0.0.1:8786"
