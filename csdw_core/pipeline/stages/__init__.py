"""The pipeline's stages, one module each (see :mod:`csdw_core.pipeline.stages.base`).

Timeline of one task::

    simulate (mapped over seed chunks) -> ingest -> calibrate -> score (mapped over
    episode chunks) -> weights -> diagnostics -> labels -> train (mapped over
    setting x seed) -> evaluate (mapped over trial chunks) -> summary -> report
"""
