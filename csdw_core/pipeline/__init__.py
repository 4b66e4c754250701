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

Nothing here imports Prefect or MLflow (``flows/`` does).
"""

from csdw_core.pipeline.config import PROFILES, PipelineConfig, deep_merge, load_pipeline_config

__all__ = ["PROFILES", "PipelineConfig", "deep_merge", "load_pipeline_config"]
