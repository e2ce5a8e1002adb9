"""The shared Typer application of the commands, and how an error becomes one line and an exit code.

A leaf of the CLI layer: every command module imports ``app`` from here and registers itself on it;
:mod:`cacto_cli.app` imports the command modules and runs the app. Errors derived from
:class:`cacto_cli.errors.CactoError` become one Rich line on stderr and their exit code (2 for bad
input, 1 for internal failures); an :class:`~cacto_cli.errors.InvalidArgument` of the library is
reported under the option its value came from. Nothing reaches the user as a traceback.
"""

from __future__ import annotations

import errno
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.text import Text
from typer._click import exceptions as click_errors  # Typer's own copy of Click's errors
from typer.core import TyperGroup

from cacto_cli import __version__
from cacto_cli.errors import CactoError, InvalidArgument, Terminated

# The exit codes of a shell for a process ended by SIGINT and by SIGTERM (128 + the signal).
INTERRUPTED_EXIT = 130
TERMINATED_EXIT = 143

# The longest error line printed; a longer message is cut (it names file and key first).
MESSAGE_LIMIT = 600


def plain_console(**options: Any) -> Console:
    """A Rich console that prints user text as it is: no markup, no highlighting.

    Keys, values, file names and labels come from the user; with markup on, ``[/]`` in any of them
    would raise and ``[link=...]`` would render as a link.
    """
    return Console(markup=False, highlight=False, **options)


def table_console() -> Console:
    """A markup-free console at least 120 columns wide, for the commands' tables."""
    return plain_console(width=max(120, Console().width))


class CactoGroup(TyperGroup):
    """The command group: a command-line parsing error is one line and a hint to ``--help``."""

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        """Click's ``main`` without its multi-line usage box; exit 2 for bad options."""
        try:
            result = super().main(*args, standalone_mode=False, **kwargs)  # type: ignore[misc]  # mypy: kwargs cannot hold it, it is named here
        except click_errors.NoArgsIsHelpError as exc:
            exc.show()  # `cacto` alone prints the help, as before
            result = exc.exit_code
        except click_errors.ClickException as exc:
            command = (
                exc.ctx.command_path if isinstance(exc, click_errors.UsageError) and exc.ctx else "cacto"
            )
            print_error_line("error", f"{exc.format_message()} (see '{command} --help')")
            result = 2 if isinstance(exc, click_errors.UsageError) else exc.exit_code
        except typer.Abort:
            print_error_line("error", "aborted")
            result = 1
        if not standalone_mode:
            return result
        sys.exit(result if isinstance(result, int) else 0)

    def invoke(self, ctx: Any) -> Any:
        """Run the command; Ctrl-C is one line and exit 130, SIGTERM one line and exit 143.

        Typer would turn every KeyboardInterrupt, :class:`~cacto_cli.errors.Terminated` included,
        into a silent 130, so both are handled here, inside its handler.
        """
        try:
            return super().invoke(ctx)
        except Terminated:
            err_console.print("terminated")
            raise typer.Exit(TERMINATED_EXIT) from None
        except KeyboardInterrupt:
            err_console.print("interrupted")
            raise typer.Exit(INTERRUPTED_EXIT) from None


app = typer.Typer(
    name="cacto",
    help=(
        "CACTO-SL: train an actor-critic whose exploration is guided by trajectory optimization "
        "(with Sobolev learning of the value gradient), evaluate it as a warm start for TO, and export it."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=CactoGroup,
    context_settings={"help_option_names": ["-h", "--help"]},
)

err_console = plain_console(stderr=True, soft_wrap=True)

# The option of each library argument that a command passes on as it is.
OPTION_OF = {
    "checkpoint": "--checkpoint",
    "count": "--count",
    "fix": "--fix",
    "format": "--format",
    "fps": "--fps",
    "frames": "--frames",
    "mesh": "--mesh",
    "mode": "--mode",
    "mpc_horizon": "--horizon",
    "mpc_max_iter": "--max-iter",
    "noise": "--noise",
    "onnx": "--onnx",
    "steps": "--steps",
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


def print_error_line(label: str, message: str) -> None:
    """``label: message`` as one line on stderr (whitespace folded, cut at MESSAGE_LIMIT)."""
    text = " ".join(message.split())
    if len(text) > MESSAGE_LIMIT:
        text = text[: MESSAGE_LIMIT - 3] + "..."
    err_console.print(Text.assemble((f"{label}:", "bold red"), " ", text))


def report_error(exc: CactoError) -> None:
    """Print a CactoError as one line on stderr."""
    print_error_line("error" if exc.exit_code == 2 else "internal error", message_of(exc))


def _os_error_message(exc: OSError) -> str:
    where = f"{exc.filename}: " if exc.filename else ""
    return f"{where}{exc.strerror or exc}"


# Errors of the file system that the user can fix (a read-only or missing place, a full disk).
_USER_OS_ERRORS = {errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOTDIR, errno.ENOSPC, errno.EISDIR,
                   errno.ENAMETOOLONG, errno.EDQUOT}  # fmt: skip


def run_command(fn: Callable[..., Result], *args: Any, **kwargs: Any) -> Result:
    """Call ``fn``; a CactoError becomes one line on stderr and ``typer.Exit(code)``."""
    try:
        return fn(*args, **kwargs)
    except CactoError as exc:
        report_error(exc)
        raise typer.Exit(exc.exit_code) from None
    except OSError as exc:  # what no check caught: a place that cannot be written, a full disk
        user = exc.errno in _USER_OS_ERRORS
        print_error_line("error" if user else "internal error", _os_error_message(exc))
        raise typer.Exit(2 if user else 1) from None
