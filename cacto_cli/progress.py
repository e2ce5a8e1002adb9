"""Progress reporting shared by the long phases (TO, grid evaluation, training).

On a terminal a phase shows a Rich progress bar on stderr with a caller-formatted info text; in both
cases (terminal, or pipes, log files and CI) it ends with one plain summary line, so logs stay short
and greppable. Off a terminal a long phase also prints a plain line every ``HEARTBEAT_SECONDS``, so a
log shows that work is going on. stdout is never touched, so ``--json`` output stays machine-readable.
"""

from __future__ import annotations

import sys
import time
from types import TracebackType

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

# Seconds between the plain progress lines of a phase when stderr is not a terminal.
HEARTBEAT_SECONDS = 30.0
_verbose = False


def set_verbose(on: bool) -> None:
    """Whether phases print what the TO solvers printed (set by the commands' ``--verbose``)."""
    global _verbose
    _verbose = bool(on)


def is_verbose() -> bool:
    """The setting of :func:`set_verbose` (off by default: solver output is counted, not printed)."""
    return _verbose


def stderr_is_terminal() -> bool:
    """Whether stderr is an interactive terminal (where a live progress bar makes sense)."""
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stream
        return False


def log_line(message: str) -> None:
    """One plain line on stderr (no markup, no colour), flushed at once."""
    print(message, file=sys.stderr, flush=True)


def format_rate(count: int, seconds: float, unit: str = "") -> str:
    """'12.3 unit/s' (or '12.3/s'), with a guard for zero elapsed time."""
    per = f" {unit}/s" if unit else "/s"
    return f"{count / seconds:.1f}{per}" if seconds > 0 else f"-{per}"


class PhaseProgress:
    """A progress bar over ``total`` items on a terminal, and one summary line when the phase ends.

    ``mode`` is ``"auto"`` (bar on a terminal, line otherwise), ``"bar"``, ``"line"`` or ``"off"``.
    Call :meth:`advance` per finished item with the current info text and :meth:`finish` (or leave
    the ``with`` block) with the summary that the plain line shows; :meth:`tick` between items keeps
    the plain heartbeat lines coming while nothing finishes.
    """

    def __init__(self, label: str, total: int, mode: str = "auto") -> None:
        if mode == "auto":
            mode = "bar" if stderr_is_terminal() else "line"
        self.label = label
        self.total = total
        self.mode = mode
        self.start = time.perf_counter()
        self.summary = ""
        self.completed = 0
        self._info = ""
        self._last_line = self.start
        self._done = False
        self._progress: Progress | None = None
        self._task = None
        if mode == "bar":
            self._progress = Progress(
                TextColumn("{task.description}", markup=False),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}", markup=False),
                TimeElapsedColumn(),
                console=Console(stderr=True),
                transient=False,
            )
            self._task = self._progress.add_task(label, total=total, info="")
            self._progress.start()

    @property
    def elapsed(self) -> float:
        """Seconds since the phase started."""
        return time.perf_counter() - self.start

    def advance(self, count: int = 1, info: str = "") -> None:
        """Mark ``count`` more items done and show ``info`` next to the bar."""
        self.completed += count
        self._info = info
        if self._progress is not None and self._task is not None:
            self._progress.update(self._task, advance=count, info=info)
        self.tick()

    def tick(self) -> None:
        """Off a terminal, print ``label: done/total, info, elapsed`` if the last line is old enough."""
        if self.mode != "line" or self._done:
            return
        now = time.perf_counter()
        if now - self._last_line >= HEARTBEAT_SECONDS:
            self._last_line = now
            info = f", {self._info}" if self._info else ""
            log_line(f"{self.label}: {self.completed}/{self.total}{info}, {now - self.start:.0f} s")

    def finish(self, summary: str = "") -> None:
        """End the phase: stop the bar, or print ``label: summary`` as the phase's one line."""
        if self._done:
            return
        self._done = True
        self.summary = summary or self.summary
        if self._progress is not None:
            self._progress.stop()
        if self.mode in ("bar", "line"):
            log_line(f"{self.label}: {self.summary}" if self.summary else self.label)

    def __enter__(self) -> PhaseProgress:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is not None and self._progress is not None:
            self._progress.stop()
            self._done = True
            return
        self.finish()
