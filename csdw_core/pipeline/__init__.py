"""The pipeline: one config, one stage module per step, one driver.

* :mod:`csdw_core.pipeline.config`: :class:`PipelineConfig` (the stage configs
  themselves as fields) and the profiles ``tiny`` / ``small`` / ``quick`` / ``full``.
* :mod:`csdw_core.pipeline.store`: fingerprints, stage keys, atomic and locked
  stage directories.
* :mod:`csdw_core.pipeline.stages`: ``simulate``, ``ingest``, ``calibrate``,
  ``score``, ``weights``, ``diagnostics``, ``labels``, ``train``, ``evaluate``,
  ``summary``, ``report``; each has typed ``Params`` / ``Result`` and one ``run()``,
  called by the CLI, the driver and the Prefect flow alike.
* :mod:`csdw_core.pipeline.driver`: the stage registry, :func:`drive` and
  :func:`run_direct`.

Nothing here imports Prefect or MLflow (``flows/`` does). The names below load
:mod:`csdw_core.pipeline.config` on first use only, so a CLI command that runs
one stage does not import the simulator or the trainer's config.
"""

from typing import Any

__all__ = ["PROFILES", "PipelineConfig", "deep_merge", "load_pipeline_config"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from csdw_core.pipeline import config

        return getattr(config, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
