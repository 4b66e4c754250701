"""The typer application and the error boundary shared by every command."""

from __future__ import annotations

import sys

import typer
from rich.console import Console
from rich.markup import escape

from csdw_core.errors import CsdwError

app = typer.Typer(
    name="csdw",
    help="Command-State Discrepancy Weighting: ingest, calibrate, score, train, evaluate.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

err_console = Console(stderr=True)
console = Console()


def run_app(argv: list[str] | None = None) -> int:
    """Run the CLI; map ``CsdwError`` to exit code 2 with a readable message."""
    try:
        app(args=argv, standalone_mode=False)
    except CsdwError as exc:
        err_console.print(f"[bold red]error[/] ({type(exc).__name__}): {escape(str(exc))}")
        return exc.exit_code
    except SystemExit as exc:  # typer/click exits (--help, usage errors)
        return int(exc.code or 0)
    except typer.Exit as exc:
        return exc.exit_code
    except Exception as exc:  # click usage errors raised in non-standalone mode
        import click

        if isinstance(exc, click.exceptions.Abort):
            err_console.print("aborted")
            return 130
        if isinstance(exc, click.ClickException):
            exc.show(file=sys.stderr)
            return exc.exit_code
        raise
    return 0
