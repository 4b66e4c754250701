"""``csdw`` with a SIGKILL at a chosen rename of :mod:`csdw_core.io.atomic` (fault injection).

Usage: ``python fault_driver.py NAME WHEN NTH EXCHANGE -- csdw-args...``: the process
kills itself with SIGKILL (SIGINT or SIGTERM with ``CSDW_FAULT_SIGNAL=int|term``) ``before`` or ``after`` the NTH rename onto a path named
NAME (``EXCHANGE`` 0 forces the two-rename fallback of directory overwrites, so
``between`` kills after the first of the two).
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path


def main() -> None:
    # A Ctrl-C from a terminal reaches a process with Python's own SIGINT handler; a run
    # started in the background of a non-interactive shell (as CI may be) inherits
    # SIGINT ignored, so restore the handler to simulate the terminal faithfully.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    name, when, nth, exchange = sys.argv[1:5]
    argv = sys.argv[sys.argv.index("--") + 1 :]
    import csdw_core.io.atomic as atomic

    atomic.USE_EXCHANGE = exchange == "1"
    seen = [0]
    real_replace, real_exchange = os.replace, atomic._exchange

    def die():
        sig = {"int": signal.SIGINT, "term": signal.SIGTERM}.get(
            os.environ.get("CSDW_FAULT_SIGNAL")
        )
        os.kill(os.getpid(), sig or signal.SIGKILL)

    def hit(dst) -> bool:
        if Path(dst).name != name:
            return False
        seen[0] += 1
        return seen[0] == int(nth)

    def replace(src, dst):
        if when == "between" and Path(dst).name == f"{name}.old":
            real_replace(src, dst)
            die()
        fire = hit(dst)
        if fire and when == "before":
            die()
        real_replace(src, dst)
        if fire and when == "after":
            die()

    def exchange(a, b):
        fire = hit(b)
        if fire and when == "before":
            die()
        ok = real_exchange(a, b)
        if fire and when == "after":
            die()
        return ok

    os.replace = replace
    atomic._exchange = exchange
    from csdw_core.cli import main as csdw_main

    csdw_main(argv)


if __name__ == "__main__":
    main()
