"""Terminal output of a training run: Rich progress and a summary row per iteration on a TTY,
plain lines otherwise (logs, CI, pipes)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from cacto_cli.progress import stderr_is_terminal

ROW_COLUMNS = (
    ("iteration", "iter", "{:d}"),
    ("to_episodes", "TO episodes", "{:d}"),
    ("to_failures", "failed", "{:d}"),
    ("to_fallbacks", "fallbacks", "{:d}"),
    ("mean_to_cost", "mean TO cost", "{:.3f}"),
    ("updates", "updates", "{:d}"),
    ("critic_value_loss", "V loss", "{:.3g}"),
    ("critic_gradient_loss", "V_x loss", "{:.3g}"),
    ("actor_loss", "actor Q", "{:.3f}"),
    ("seconds_to", "TO s", "{:.1f}"),
    ("seconds_updates", "update s", "{:.1f}"),
    ("ms_per_update", "ms/upd", "{:.2f}"),
)
# Shown only in the rows that have them: the learning rates of a schedule (training.lr_schedule).
OPTIONAL_COLUMNS = (
    ("lr_critic", "lr critic", "{:.3g}"),
    ("lr_actor", "lr actor", "{:.3g}"),
)


def _fmt(value: Any, pattern: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    try:
        return pattern.format(value)
    except (ValueError, TypeError):
        return str(value)


class Reporter:
    """Where training writes its progress; ``quiet`` prints nothing (tests)."""

    def __init__(self, console: Console | None = None, quiet: bool = False) -> None:
        self.console = console or Console(stderr=True, highlight=False, markup=False)
        self.quiet = quiet
        self.interactive = self.console.is_terminal and stderr_is_terminal()

    def line(self, text: str) -> None:
        """One plain line."""
        if not self.quiet:
            self.console.print(text, markup=False, highlight=False, soft_wrap=True)

    @contextmanager
    def updates(self, label: str, total: int) -> Iterator[Callable[[int], None]]:
        """A progress bar for an update phase (a no-op callback when not interactive)."""
        if self.quiet or not self.interactive:
            yield lambda _n: None
            return
        columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
        with Progress(*columns, console=self.console, transient=True) as progress:
            task = progress.add_task(label, total=total)
            yield lambda n: progress.advance(task, n)

    def iteration_row(self, record: dict[str, Any]) -> None:
        """The one-row summary of an iteration."""
        if self.quiet:
            return
        columns = (*ROW_COLUMNS, *(column for column in OPTIONAL_COLUMNS if column[0] in record))
        if self.interactive:
            table = Table(box=None, pad_edge=False)
            for _key, title, _pattern in columns:
                table.add_column(title, justify="right")
            table.add_row(*(_fmt(record.get(key), pattern) for key, _title, pattern in columns))
            self.console.print(table)
        else:
            parts = [f"{key}={_fmt(record.get(key), pattern)}" for key, _title, pattern in columns]
            self.console.print(" ".join(parts), markup=False, soft_wrap=True)
