"""Declaring a setting: range rules, the bounds they use, and :func:`setting` (a dataclass field
with its default, help sentence and rule). The sections in :mod:`cacto_cli.settings` are built
from these; plugins use the same rules for their options."""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from cacto_cli.task import MAX_MAGNITUDE


@dataclass(frozen=True)
class Rule:
    """A range check: ``text`` is what an error says ("must be > 0"), ``shown`` what the README shows."""

    text: str
    check: Callable[[Any], bool]
    shown: str = ""
    # A range's lower side alone, so that a value below it is told what it was told before ranges
    # had upper bounds ("must be > 0"); ``text`` for every other failure.
    lower: Callable[[Any], bool] | None = None
    lower_text: str = ""

    @property
    def display(self) -> str:
        """The rule as the configuration table shows it."""
        return self.shown or self.text

    def broken_by(self, value: Any) -> str:
        """What ``value`` breaks: the lower side's text when it is below the range, else ``text``."""
        if self.lower is not None and not self.lower(value):
            return self.lower_text
        return self.text


def _number_text(value: float) -> str:
    return f"{value:d}" if isinstance(value, int) else f"{value:g}"


def in_range(low: float, high: float, *, open_low: bool = False) -> Rule:
    """A closed range ``[low, high]`` (``(low, high]`` with ``open_low``); integers as ``low..high``.

    Every number of the schema has an upper bound: a value that passes must fit what the solver's
    C ``int``, float64 arithmetic and the machine's memory allow, so a typo is refused here with the
    limit in the message instead of reaching the allocator or the C++ layer.
    """
    if isinstance(low, int) and isinstance(high, int) and not open_low:
        text = f"in {low}..{high}"
        shown = f"{_number_text(low)} … {_number_text(high)}"
    else:
        text = f"in {'(' if open_low else '['}{_number_text(low)}, {_number_text(high)}]"
        shown = text[3:]
    if open_low:
        return Rule(text, lambda v: low < v <= high, shown, lambda v: low < v, f"> {_number_text(low)}")
    below = "> 0" if low == 1 and isinstance(low, int) else f">= {_number_text(low)}"
    return Rule(text, lambda v: low <= v <= high, shown, lambda v: low <= v, below)


# MAX_MAGNITUDE (cacto_cli.task): the largest number taken without a range of its own.
MAGNITUDE = Rule(f"in [-{MAX_MAGNITUDE:g}, {MAX_MAGNITUDE:g}]", lambda v: abs(v) <= MAX_MAGNITUDE)
# Counts: at most what a loop of a day or an array of a few GiB can hold; the solvers take C ints.
MAX_COUNT = 10**9
# Signs only, for plugin options: a plugin option also stays within MAX_MAGNITUDE (plugin_options).
POSITIVE = Rule("> 0", lambda v: v > 0)
NON_NEGATIVE = Rule(">= 0", lambda v: v >= 0, "≥ 0")
AT_LEAST_ONE = Rule(">= 1", lambda v: v >= 1, "≥ 1")
UNIT_INTERVAL = Rule("in (0, 1]", lambda v: 0 < v <= 1, "(0, 1]")
FRACTION = Rule("in [0, 1]", lambda v: 0 <= v <= 1, "[0, 1]")
CANDIDATES = Rule("in 2..1024", lambda v: 2 <= v <= 1024, "2 … 1024")
PRINT_LEVEL = Rule("in 0..12", lambda v: 0 <= v <= 12, "0..12")
TOLERANCE = in_range(0.0, 1e6, open_low=True)
SECONDS = in_range(0.0, 1e6, open_low=True)  # about 11 days
# Bounds that keep a typo from starting thousands of processes or overflowing a seed.
MAX_WORKERS = 1024
SEED = Rule("in [0, 2**32)", lambda v: 0 <= v < 2**32, "0 … 2³²−1")
WORKERS = Rule(f"in 0..{MAX_WORKERS}", lambda v: 0 <= v <= MAX_WORKERS, f"0 … {MAX_WORKERS}")
# The widest layer (a 16384 × 16384 float32 weight matrix is 1 GiB) and the most layers.
MAX_WIDTH = 16384
MAX_LAYERS = 64
MAX_LIST = 10_000


def positive_integers(high: int, longest: int) -> Rule:
    """A non-empty list of at most ``longest`` integers in 1..``high``."""
    return Rule(
        f"a list of 1 to {longest} positive integers of at most {high}",
        lambda v: (
            0 < len(v) <= longest
            and all(isinstance(k, int) and not isinstance(k, bool) and 0 < k <= high for k in v)
        ),
        f"1 to {longest} positive integers ≤ {high}",
    )


POSITIVE_INTEGERS = positive_integers(MAX_COUNT, MAX_LIST)
HIDDEN = positive_integers(MAX_WIDTH, MAX_LAYERS)
LEARNING_RATE = in_range(0.0, 10.0, open_low=True)
REGULARIZATION = in_range(0.0, 1e6)


def setting(default: Any, help: str, rule: Rule | None = None, shown: str = "") -> Any:
    """A dataclass field with its help sentence and range rule (``shown``: the README's default)."""
    metadata = {"help": help, "rule": rule, "shown": shown}
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=metadata)
    return field(default=default, metadata=metadata)
