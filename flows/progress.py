"""How far a pipeline run is: stages done against the plan, with an ETA (Prefect log, rich bar).

The driver reports each finished stage to the MLflow hooks; they tell a
:class:`RunProgress`, which logs ``[7/31] calibrate cable_insertion (12.1 s; ETA 4 min)``
to the flow run's log and calls every listener (``make run`` draws one rich bar).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from csdw_core.pipeline.config import PipelineConfig, SimSource

Listener = Callable[[int, int, str], None]
"""``listener(done, total, label)`` after each finished stage."""

LISTENERS: list[Listener] = []
"""Listeners in this process (``flows.run`` adds a rich progress bar)."""

DATA_STAGES = ("ingest", "calibrate", "score", "diagnostics", "labels")
"""Stages reported once per task (plus ``simulate`` for simulated sources)."""


def planned_steps(config: PipelineConfig) -> int:
    """How many reports a run of ``config`` makes: data stages per task, then one per policy."""
    per_task = len(DATA_STAGES) + (1 if isinstance(config.source, SimSource) else 0)
    policies = len(config.train.settings) * len(config.train.seeds)
    return len(config.tasks()) * (per_task + policies)


def _eta(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class RunProgress:
    """Counts finished stages; the ETA assumes the remaining ones take the mean time so far."""

    def __init__(self, config: PipelineConfig, log: Callable[[str], None] | None = None) -> None:
        self.total = planned_steps(config)
        self.done = 0
        self.started = time.monotonic()
        self.log = log

    def advance(self, label: str, seconds: float | None = None) -> str:
        self.done += 1
        elapsed = time.monotonic() - self.started
        left = max(self.total - self.done, 0)
        eta = _eta(elapsed / self.done * left) if left else "done"
        took = f"{seconds:.1f} s; " if seconds is not None else ""
        message = f"[{self.done}/{self.total}] {label} ({took}ETA {eta})"
        if self.log is not None:
            self.log(message)
        for listener in list(LISTENERS):
            listener(self.done, self.total, label)
        return message
