"""The one thread policy of every entry point (CLI, flows, direct runner, evaluation workers, benchmarks).

torch's intra-op pool defaults to one thread per core. On a machine with two
cores per process that pool collapses as soon as anything else runs (issue 16:
``csdw train`` fell from 11.9 k samples/s with one thread to 0.68-2.1 k with
torch's default under a concurrent load). So, unless told otherwise, a process
gets **one** torch thread when it has at most :data:`SMALL_MACHINE_CORES` cores
to itself, and its share of the cores otherwise.

Precedence: an explicit ``requested`` value (``TrainConfig.num_threads``, a
``--threads`` option) > the environment variable :data:`THREADS_ENV` > the
default above. Pure Python: importing this module does not import torch.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from csdw_core.errors import ConfigError

THREADS_ENV = "CSDW_TORCH_THREADS"
"""Environment variable that overrides the default thread count (a positive integer)."""
SMALL_MACHINE_CORES = 2
"""At or below this many cores per worker process, the default is one torch thread."""


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity; ``os.cpu_count()`` elsewhere)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


def _env_threads() -> int | None:
    raw = os.environ.get(THREADS_ENV)
    if raw is None or raw.strip() == "":
        return None
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        raise ConfigError(f"{THREADS_ENV}={raw!r} must be a positive integer", field=THREADS_ENV)
    return value


def resolve_threads(requested: int | None = None, *, workers: int = 1) -> int:
    """torch intra-op threads for one of ``workers`` processes sharing this machine.

    Args:
        requested: an explicit thread count (wins when given).
        workers: processes that run at once (evaluation pool size; 1 otherwise).

    Returns:
        ``requested``; else ``$CSDW_TORCH_THREADS``; else 1 when each worker has at
        most :data:`SMALL_MACHINE_CORES` cores, else ``cores // workers``.
    """
    if requested is not None:
        if int(requested) < 1:
            raise ConfigError(f"threads must be >= 1, got {requested}", field="num_threads")
        return int(requested)
    env = _env_threads()
    if env is not None:
        return env
    per_worker = available_cores() // max(1, int(workers))
    return 1 if per_worker <= SMALL_MACHINE_CORES else per_worker


@contextlib.contextmanager
def torch_threads(requested: int | None = None, *, workers: int = 1) -> Iterator[int]:
    """Set torch's intra-op threads by :func:`resolve_threads` for the block; restore after.

    Yields the thread count in force. Callers that share a process with other
    torch users hold ``csdw_core.policy.trainer.TORCH_LOCK`` around this.
    """
    import torch

    n = resolve_threads(requested, workers=workers)
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield n
    finally:
        torch.set_num_threads(old)
