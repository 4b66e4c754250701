"""The typer application and the error boundary shared by every command.

Exit codes: 0 success; 2 bad input (:class:`~csdw_core.errors.CsdwError`), a usage
error (unknown command or option, a value of the wrong type, a missing option)
or an operating-system failure on an output; 130 on Ctrl-C; 143 on SIGTERM.
Interrupts and errors print one message and no traceback; staging is removed on
the way out (:mod:`csdw_core.io.atomic`), so the message says what, if anything,
was already in place.
"""

from __future__ import annotations

import signal
import sys

import typer
from rich.console import Console
from rich.markup import escape
from typer import _click

from csdw_core.errors import CsdwError, InterruptedRun

app = typer.Typer(
    name="csdw",
    help="Command-State Discrepancy Weighting: ingest, calibrate, score, train, evaluate.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

err_console = Console(stderr=True)
console = Console()

USAGE_EXIT = 2
INTERRUPT_EXIT = 130


def _interrupted(code: int, what: str) -> int:
    from csdw_core.io.atomic import published

    done = published()
    if not done:
        err_console.print(f"{what}, nothing written")
    else:
        names = ", ".join(str(p) for p in done[-3:])
        more = f" (and {len(done) - 3} more)" if len(done) > 3 else ""
        err_console.print(
            f"{what}; no partial output left. Complete outputs already in place: "
            f"{escape(names)}{more} (a rerun reuses or resumes them)"
        )
    return code


def _on_sigterm(signum, frame):  # signal handler signature
    raise InterruptedRun()


def run_app(argv: list[str] | None = None) -> int:
    """Run the CLI and return its exit code (see the module docstring)."""
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not in the main thread (tests calling run_app from a worker)
        previous = None
    try:
        rc = app(args=argv, standalone_mode=False)
    except CsdwError as exc:
        err_console.print(f"[bold red]error[/] ({type(exc).__name__}): {escape(str(exc))}")
        return exc.exit_code
    except _click.exceptions.ClickException as exc:  # usage errors (typer's vendored click)
        exc.show(file=sys.stderr)
        return exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        return _interrupted(INTERRUPT_EXIT, "interrupted")
    except InterruptedRun:
        return _interrupted(InterruptedRun.exit_code, "terminated")
    except typer.Exit as exc:
        return exc.exit_code
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except OSError as exc:  # an OS failure no stage turned into a typed error
        where = f" [file={exc.filename}]" if exc.filename else ""
        err_console.print(f"[bold red]error[/] ({type(exc).__name__}): {escape(str(exc))}{where}")
        return USAGE_EXIT
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    if rc == INTERRUPT_EXIT:  # typer turns KeyboardInterrupt into Exit(130) and returns it
        return _interrupted(INTERRUPT_EXIT, "interrupted")
    return rc if isinstance(rc, int) else 0
