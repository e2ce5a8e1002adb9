"""The ``cacto`` console script: the shared Typer app with every command registered on it.

The app itself lives in :mod:`cacto_cli.commands._app`, a leaf that each command module imports;
this module imports the command modules (which registers them) and runs the app.
"""

from __future__ import annotations

import signal
import sys
from typing import Any

from cacto_cli.commands import (
    animate,
    config,
    configs,
    evaluate,
    export,
    grid_eval,
    simulate,
    solve,
    study,
    systems,
    train,
)
from cacto_cli.commands._app import app, err_console, report_error, run_command
from cacto_cli.errors import CactoError, Terminated

__all__ = ["COMMAND_MODULES", "app", "main", "report_error", "run_command"]

COMMAND_MODULES = (
    animate,
    config,
    configs,
    evaluate,
    export,
    grid_eval,
    simulate,
    solve,
    study,
    systems,
    train,
)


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
