"""What every stage module shares: typed ``Params`` and ``Result`` bases.

A stage module (``csdw_core/pipeline/stages/<name>.py``) defines::

    NAME: str                      # the stage's name (directory prefix, Prefect task name)
    CODE: tuple[str, ...]          # sources its output depends on (paths in csdw_core)
    RESUMABLE: bool                # a killed run resumes inside its staging dir (training)
    class Params(StageParams)      # its inputs; Path fields are inputs keyed by identity
    class Result(StageResult)      # what it produced; Path fields are its files
    def run(params, out) -> Result # writes into directory ``out``, nowhere else
    def label(params) -> str       # what one run does, for task-run names

The CLI, the driver (inline) and the Prefect flow all call ``run``.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from pydantic import BaseModel, ConfigDict


class StageParams(BaseModel):
    """Inputs of one stage run; every field except ``UNKEYED`` ones is part of the stage key."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    UNKEYED: ClassVar[frozenset[str]] = frozenset({"progress"})
    """Fields that do not change the output (kept out of the key)."""

    progress: bool = False
    """Show progress bars on stderr (the CLI does; pipeline stages do not)."""


class StageResult(BaseModel):
    """What one stage run produced: files (``Path`` fields) and scalar metrics."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    ARTIFACTS: ClassVar[tuple[str, ...]] = ()
    """Fields naming files worth logging as MLflow artifacts."""

    cached: bool = False
    """True when an earlier run's finished directory was reused."""
    seconds: float = 0.0
    """Wall time of the stage body (of the run that made it, when cached)."""

    def metrics(self) -> dict[str, float]:
        """Every int/float field (bools as 0/1), for MLflow."""
        out: dict[str, float] = {}
        for name in type(self).model_fields:
            v = getattr(self, name)
            if isinstance(v, bool):
                out[name] = float(v)
            elif isinstance(v, int | float):
                out[name] = float(v)
        return out

    def artifacts(self) -> list[Path]:
        """The files named by :attr:`ARTIFACTS` (lists flattened)."""
        files: list[Path] = []
        for name in self.ARTIFACTS:
            v = getattr(self, name)
            files += [Path(p) for p in v] if isinstance(v, list | tuple) else [Path(v)]
        return files
