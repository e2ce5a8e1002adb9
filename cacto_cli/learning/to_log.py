"""The per-problem TO log of a training run (``RUN_DIR/to_problems.jsonl``): one JSON line for every
problem of a TO phase that failed, timed out, fell back to the naive warm start or had its warm
start refused, with what ``cacto solve --from-log`` needs to solve it again.

A phase's lines are collected while it runs (:meth:`PhaseLog.callback`, the executor's
``on_result``, which also prints each failure with ``--verbose``) and written in one atomic rewrite
once the phase is in the replay buffer. A phase that a kill interrupts before its checkpoint is
redone on resume; :func:`truncate_to_checkpoint` first drops the lines of phases the checkpoint does
not hold, so no line is written twice.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.errors import UserInputError
from cacto_cli.files import atomic_write_text
from cacto_cli.to.engine import SolveResult
from cacto_cli.to.phase import ResultCallback, plural
from cacto_cli.to.statuses import describe
from cacto_cli.to.tasks import TIMEOUT_STATUS, OCPTask

#: The solves of the naive challenger (``training.compare_naive``) are logged under this stage.
CHALLENGER_STAGE = "naive challenger"
PHASE_STAGE = "phase"
# Problems named in a phase's summary line as the slowest.
SLOWEST = 3


def _finite(value: float) -> float | None:
    """JSON has no NaN: a non-finite number is null."""
    return float(value) if math.isfinite(value) else None


def _vector(values: Any) -> str:
    return "[" + ", ".join(f"{float(v):.4g}" for v in np.ravel(values)) + "]"


def stored(result: SolveResult) -> bool:
    """Whether training stores the result (a solution with its value gradient)."""
    return result.success and result.value_gradient is not None


def informative(result: SolveResult) -> bool:
    """Whether the result's message says more than its status (which the sentence explains)."""
    message = result.message.strip()
    return bool(message) and message != f"solver returned {result.status}" and result.status != TIMEOUT_STATUS


@dataclass
class PhaseLog:
    """The log lines of one TO phase, collected as its results arrive.

    ``warm_start``: the phase's warm-start kind (``naive``, ``policy``); ``checkpoint``: the number of
    updates of the checkpoint whose actor made the warm starts (None for the naive warm start).
    ``say``: where the ``--verbose`` lines go (None: nowhere).
    """

    iteration: int  # 1-based, as the phase's label
    label: str
    warm_start: str
    checkpoint: int | None
    say: Callable[[str], None] | None = None
    limits: tuple[int, float] | None = None  # the phase's to.max_iter and to.max_seconds
    entries: list[dict[str, Any]] = field(default_factory=list)
    _first: dict[tuple[str, int], SolveResult] = field(default_factory=dict, init=False)
    _seconds: list[tuple[float, np.ndarray, str]] = field(default_factory=list, init=False)

    def callback(
        self, tasks: Sequence[OCPTask], stage: str = PHASE_STAGE, episodes: Sequence[int] | None = None
    ) -> ResultCallback:
        """The executor's ``on_result`` for the solves of ``tasks`` (``stage``: which solves;
        ``episodes``: the phase's episode of each task, when they are not ``range(len(tasks))``)."""

        def on_result(number: int, result: SolveResult, final: bool) -> None:
            index = number if episodes is None else int(episodes[number])
            x0 = np.asarray(tasks[number].x_init, dtype=float).reshape(-1)
            self._seconds.append((float(result.wall_time), x0, result.status))
            if not final:
                self._first[(stage, index)] = result
            if self.say is None or result.success:
                return
            then = "; solved again from the naive warm start" if not final else ""
            where = f"{self.label}{'' if stage == PHASE_STAGE else ', ' + stage}"
            words = describe(result.status).rstrip(".")
            if informative(result):
                words += f" ({' '.join(result.message.split())[:200]})"
            self.say(
                f"{where}: episode {index} {result.status} after {result.wall_time:.2f} s from "
                f"x0 = {_vector(x0)}: {words}{then}"
            )

        return on_result

    def add_phase(self, tasks: Sequence[OCPTask], results: Sequence[SolveResult]) -> None:
        """The lines of the phase's kept results: failures, fallbacks and refused warm starts."""
        for index, (task, result) in enumerate(zip(tasks, results, strict=True)):
            if not stored(result) or result.fallback or result.diverged_warm_start:
                warm = self.warm_start if task.has_warm_start or result.fallback else "naive"
                self.entries.append(self._entry(PHASE_STAGE, index, task, result, warm))

    def add_challenger(
        self, tasks: Sequence[OCPTask], results: Sequence[SolveResult], episodes: Sequence[int]
    ) -> None:
        """The lines of the naive challenger's failed solves (the policy's result stays kept)."""
        for index, task, result in zip(episodes, tasks, results, strict=True):
            if not result.success:
                self.entries.append(self._entry(CHALLENGER_STAGE, index, task, result, "naive"))

    def _entry(self, stage: str, index: int, task: OCPTask, result: SolveResult, warm: str) -> dict[str, Any]:
        first = self._first.get((stage, index)) if result.fallback else None
        return {
            "iteration": self.iteration,
            "phase": self.label,
            "stage": stage,
            "episode": index,
            "point": task.point,
            "x0": [float(v) for v in np.asarray(task.x_init, dtype=float).reshape(-1)],
            "t0_step": int(task.t0_step),
            "horizon": int(task.horizon),
            "warm_start": warm,
            "checkpoint": self.checkpoint if warm != "naive" else None,
            "stored": stored(result),
            "status": result.status,
            "status_text": describe(result.status),
            "iterations": int(result.iterations),
            "seconds": _finite(result.wall_time),
            "cost": _finite(result.total_cost),
            "message": result.message,
            "diagnosis": result.diagnosis,
            # The phase's limits (measured ones with to.max_iter/max_seconds: auto).
            "max_iter": None if self.limits is None else self.limits[0],
            "max_seconds": None if self.limits is None else self.limits[1],
            "fallback": result.fallback,
            "first_status": result.first_status or None,
            "first_status_text": describe(result.first_status) if result.first_status else None,
            "first_message": first.message if first is not None else None,
            "first_seconds": _finite(first.wall_time) if first is not None else None,
            "first_iterations": int(first.iterations) if first is not None else None,
            "first_cost": _finite(first.total_cost) if first is not None else None,
        }

    def summary(self, path: Path) -> str | None:
        """The phase's line when anything was logged: counts by status, the slowest solves."""
        if not self.entries:
            return None
        counts: Counter[str] = Counter()
        for entry in self.entries:
            status = entry["status"]
            if entry["first_status"]:
                then = "solved" if entry["stored"] else status
                status = f"{entry['first_status']}, then {then} from the naive warm start"
            counts[status] += 1
        by_status = ", ".join(f"{status} × {n}" for status, n in counts.most_common())
        timeouts = sum(TIMEOUT_STATUS in (entry["status"], entry["first_status"]) for entry in self.entries)
        slowest = sorted(self._seconds, key=lambda item: -item[0])[:SLOWEST]
        slow = "; ".join(f"{sec:.2f} s {status} from x0 = {_vector(x0)}" for sec, x0, status in slowest)
        line = f"{self.label}: {plural(len(self.entries), 'problem')} logged in {path} ({by_status})"
        if timeouts:
            line += f", {plural(timeouts, 'timeout')}"
        return f"{line}; slowest: {slow}"


def write_phase(path: Path, log: PhaseLog) -> None:
    """Append the phase's lines to the log (one atomic rewrite), each with its reproducing command."""
    if not log.entries:
        return
    kept = _lines(path)
    for entry in log.entries:
        number = len(kept) + 1
        entry["reproduce"] = f"cacto solve --from-log {path}:{number}"
        if entry["fallback"]:  # the second attempt, from the naive warm start
            entry["reproduce_fallback"] = f"{entry['reproduce']} --naive"
        kept.append(json.dumps(entry, allow_nan=False))
    atomic_write_text(path, "".join(f"{line}\n" for line in kept))


def _lines(path: Path) -> list[str]:
    """The log's complete lines (a line cut by a kill mid-write is dropped)."""
    if not path.is_file():
        return []
    kept = []
    for line in path.read_text().splitlines():
        try:
            json.loads(line)
        except json.JSONDecodeError:
            continue
        kept.append(line)
    return kept


def truncate_to_checkpoint(path: Path, phases_done: int) -> None:
    """Keep the lines of the first ``phases_done`` phases (those the checkpoint resumed from holds)."""
    if not path.is_file():
        return
    lines = _lines(path)
    kept = [line for line in lines if int(json.loads(line).get("iteration", 0)) <= phases_done]
    if len(kept) != len(path.read_text().splitlines()):
        atomic_write_text(path, "".join(f"{line}\n" for line in kept))


# The keys ``cacto solve --from-log`` reads from a line.
REQUIRED_KEYS = ("x0", "t0_step", "horizon", "warm_start", "status")


def read_entry(spec: str) -> tuple[Path, int, dict[str, Any]]:
    """The line ``LINE`` (1-based) of the log ``PATH`` named by ``PATH:LINE``; a bad file, line
    number or line is one UserInputError naming it."""
    text, colon, number_text = str(spec).rpartition(":")
    if not colon or not text or not number_text.strip().isdigit():
        raise UserInputError(f"--from-log {spec}: expected LOG:LINE, e.g. RUN/to_problems.jsonl:3")
    path, number = Path(text), int(number_text)
    if not path.is_file():
        raise UserInputError(f"--from-log {spec}: {path}: no such file")
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise UserInputError(f"--from-log {spec}: {path}: cannot read ({exc})") from None
    if not 1 <= number <= len(lines):
        raise UserInputError(f"--from-log {spec}: {path} has {len(lines)} lines, no line {number}")
    try:
        entry = json.loads(lines[number - 1])
    except json.JSONDecodeError as exc:
        raise UserInputError(f"--from-log {spec}: line {number} is not JSON ({exc.msg})") from None
    if not isinstance(entry, dict):
        raise UserInputError(f"--from-log {spec}: line {number} is not a logged TO problem")
    missing = [key for key in REQUIRED_KEYS if key not in entry]
    if missing:
        raise UserInputError(
            f"--from-log {spec}: line {number} is not a logged TO problem (no {', '.join(missing)})"
        )
    x0 = entry["x0"]
    if not isinstance(x0, list) or not all(isinstance(v, (int, float)) for v in x0):
        raise UserInputError(f"--from-log {spec}: line {number}: x0 is not a list of numbers")
    for key in ("t0_step", "horizon"):
        if not isinstance(entry[key], int) or isinstance(entry[key], bool) or entry[key] < 0:
            raise UserInputError(f"--from-log {spec}: line {number}: {key} is not a step count")
    return path, number, entry
