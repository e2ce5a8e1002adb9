"""The shared Typer application of the commands, and how an error becomes one line and an exit code.

A leaf of the CLI layer: every command module imports ``app`` from here and registers itself on it;
:mod:`cacto_cli.app` imports the command modules and runs the app. Errors derived from
:class:`cacto_cli.errors.CactoError` become one Rich line on stderr and their exit code (2 for bad
input, 1 for internal failures); an :class:`~cacto_cli.errors.InvalidArgument` of the library is
reported under the option its value came from. Nothing reaches the user as a traceback.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from cacto_cli import __version__
from cacto_cli.errors import CactoError, InvalidArgument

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

# The option of each library argument that a command passes on as it is.
OPTION_OF = {
    "checkpoint": "--checkpoint",
    "fix": "--fix",
    "format": "--format",
    "mesh": "--mesh",
    "only": "--only",
    "out_dir": "--out",
    "plot": "--plot",
    "region": "--region",
    "t0": "--t0",
    "warm_start": "--warm-start",
    "what": "--what",
    "workers": "--workers",
    "x0": "--x0",
}

Result = TypeVar("Result")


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


def message_of(exc: CactoError) -> str:
    """The error's message, with a library argument named by its command-line option."""
    if isinstance(exc, InvalidArgument):
        return exc.render(OPTION_OF.get(exc.argument, exc.argument))
    return str(exc)


def report_error(exc: CactoError) -> None:
    """Print a CactoError as one line on stderr."""
    label = "error" if exc.exit_code == 2 else "internal error"
    # Escaped: a message may hold square brackets, e.g. pip install 'cacto[robots]', that Rich
    # would otherwise take for markup and drop.
    message = escape(" ".join(message_of(exc).split()))
    err_console.print(f"[bold red]{label}:[/] {message}", markup=True, highlight=False)


def run_command(fn: Callable[..., Result], *args: Any, **kwargs: Any) -> Result:
    """Call ``fn``; a CactoError becomes one line on stderr and ``typer.Exit(code)``."""
    try:
        return fn(*args, **kwargs)
    except CactoError as exc:
        report_error(exc)
        raise typer.Exit(exc.exit_code) from None
