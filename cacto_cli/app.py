"""The ``cacto`` Typer application: one shared app, one module per command.

Each command module registers a thin wrapper that parses options and calls a plain function. Errors
derived from :class:`cacto_cli.errors.CactoError` become one Rich line on stderr and their exit code
(2 for bad input, 1 for internal failures); nothing reaches the user as a traceback.
"""

from __future__ import annotations

import signal
import sys
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from cacto_cli import __version__
from cacto_cli.errors import CactoError, Terminated

app = typer.Typer(
    name="cacto",
    help=(
        "CACTO-SL: train an actor-critic whose exploration is guided by trajectory optimization "
        "(with Sobolev learning of the value gradient), evaluate it as a warm start for TO, and export it."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

err_console = Console(stderr=True, highlight=False, soft_wrap=True)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"cacto {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """CACTO-SL command-line tool."""


def report_error(exc: CactoError) -> None:
    """Print a CactoError as one line on stderr."""
    label = "error" if exc.exit_code == 2 else "internal error"
    # Escaped: a message may hold square brackets, e.g. pip install 'cacto[robots]', that Rich
    # would otherwise take for markup and drop.
    message = escape(" ".join(str(exc).split()))
    err_console.print(f"[bold red]{label}:[/] {message}", markup=True, highlight=False)


def run_command(fn, *args, **kwargs):
    """Call ``fn``; a CactoError becomes one line on stderr and ``typer.Exit(code)``."""
    try:
        return fn(*args, **kwargs)
    except CactoError as exc:
        report_error(exc)
        raise typer.Exit(exc.exit_code) from None


# Command modules register themselves on ``app`` when imported.
from cacto_cli.commands import evaluate, export, grid_eval, solve, systems, train  # noqa: E402,F401


def _raise_terminated(_signum: int, _frame: Any) -> None:
    raise Terminated


def main() -> None:
    """Console-script entry point.

    SIGTERM unwinds like Ctrl-C (TO workers are ended on the way out) and exits 143; ``cacto train``
    installs its own handlers that first write a checkpoint.
    """
    signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        app()
    except CactoError as exc:  # raised outside run_command, e.g. while building the registry
        report_error(exc)
        sys.exit(exc.exit_code)
    except Terminated:
        err_console.print("terminated")
        sys.exit(143)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)
