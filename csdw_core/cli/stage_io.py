"""Run a pipeline stage from the CLI: the same ``run()`` as the flow, its file published atomically."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from types import ModuleType

from csdw_core.io.atomic import atomic_path
from csdw_core.pipeline.stages.base import StageParams, StageResult


def run_stage_to_file(
    stage: ModuleType, params: StageParams, out: Path, *, overwrite: bool = False
) -> StageResult:
    """Run ``stage.run(params, staging)`` and move its file ``stage.FILE`` onto ``out``.

    Nothing appears at ``out`` unless the stage finishes; an existing ``out`` is
    refused before any work unless ``overwrite``. The Result's paths point into
    the (removed) staging directory: use its scalar fields.
    """
    out = Path(out)
    with atomic_path(out, overwrite=overwrite) as tmp:
        with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.stage.") as staging:
            result = stage.run(params, Path(staging))
            os.replace(Path(staging) / stage.FILE, tmp)
    return result
