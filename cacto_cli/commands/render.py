"""Table cells and Rich tables the commands share."""

from __future__ import annotations

from typing import Any

from rich.table import Table

from cacto_cli.evaluation.results import GridResult


def format_value(value: Any) -> str:
    """A table cell: 5 significant digits for floats, n/a for a missing value."""
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.5g}"
    return str(value)


def overrides_line(to_overrides: dict[str, Any]) -> str | None:
    """The printed line naming an evaluation's TO overrides, None without any."""
    if not to_overrides:
        return None
    from cacto_cli.evaluation.grid import override_texts

    return "TO settings set for this evaluation (--set): " + ", ".join(override_texts(to_overrides))


def failure_cell(summary: dict[str, Any]) -> str:
    """'3' or '3 (1 timeout, 2 diverged)': the failures of a grid summary and which were which."""
    kinds = [
        f"{summary[key]} {word}"
        for key, word in (("timeouts", "timeout"), ("diverged_warm_starts", "diverged"))
        if summary.get(key)
    ]
    failures = str(summary.get("failures"))
    return f"{failures} ({', '.join(kinds)})" if kinds else failures


def summary_table(result: GridResult) -> Table:
    """Rich table of a grid summary."""
    s = result.summary
    table = Table(title=f"{result.system} / {result.region} grid, {result.warm_start} warm start")
    for column in ("points", "mean", "median", "q1", "q3", "min", "max", "failures", "solve time"):
        table.add_column(column, justify="right")

    def num(key: str) -> str:
        return "n/a" if s[key] is None else f"{s[key]:.5g}"

    time_s = s.get("mean_solve_time_s")
    table.add_row(
        str(s["points"]),
        *(num(k) for k in ("mean", "median", "q1", "q3", "min", "max")),
        failure_cell(s),
        "n/a" if time_s is None else f"{time_s:.3f} s",
    )
    return table
