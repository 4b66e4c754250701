"""Serialise matplotlib drawing across threads.

pyplot's global state and mathtext's parser are not thread-safe, and the
pipeline's default Prefect runner runs stages (training runs that plot their
loss curves, scoring that plots weight timelines) in worker threads. Every
function that draws wraps itself in :func:`serialised`.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable

_LOCK = threading.RLock()


def serialised[**P, R](fn: Callable[P, R]) -> Callable[P, R]:
    """Run ``fn`` while holding the process-wide matplotlib lock."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        with _LOCK:
            return fn(*args, **kwargs)

    return wrapper
