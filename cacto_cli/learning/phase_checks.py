"""What training does after a TO phase that stored no solution.

A phase whose every solve failed (an iteration limit far too low, dynamics that blow up, a cost the
solver cannot decrease) adds nothing to the replay buffer. With an empty buffer there is nothing to
train on, so training stops with one line naming the phase's failure statuses; the run directory is
left as the last checkpoint made it (or removed when it has none), so it can be resumed with other
settings. With records from earlier phases in the buffer the run goes on: the updates still have
data, the next phase starts from other initial states and the actor's new warm starts, and one bad
phase should not throw away a healthy run; the failures are counted in ``metrics.jsonl``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence

from cacto_cli.errors import InternalFailure, UserInputError
from cacto_cli.to.engine import SolveResult

# Statuses that mean cacto itself failed (a worker's exception, a worker process that died), not the
# problem the configuration and its plugins define.
INTERNAL_STATUSES = frozenset({"Worker_Error", "Worker_Died"})


class NoSolutionStored(UserInputError):
    """A TO phase stored no solution and the replay buffer is empty: the configuration's doing."""


class NoSolutionStoredInternal(InternalFailure):
    """A TO phase stored no solution and the replay buffer is empty because cacto's workers failed."""


def status_counts(results: Sequence[SolveResult]) -> Counter[str]:
    """How many of ``results`` failed with each status (a failed fallback under its first status too)."""
    counts: Counter[str] = Counter()
    for result in results:
        if result.success and result.value_gradient is not None:
            continue
        status = result.status if not result.success else "no value gradient"
        if result.fallback and result.first_status and result.first_status != status:
            status = f"{result.first_status}, then {status} from the naive warm start"
        counts[status] += 1
    return counts


def check_phase_stored(
    results: Sequence[SolveResult],
    buffer_size: int,
    label: str,
    warn: Callable[[str], None],
) -> None:
    """Stop training (a one-line error) when a phase stored nothing and the buffer is empty.

    ``results``: the phase's results; ``buffer_size``: the buffer's records after the phase;
    ``warn``: where the one-line warning of a phase that stored nothing into a non-empty buffer goes.
    Exit code 2 (:class:`NoSolutionStored`) when the solver failed on the configured problem, 1
    (:class:`NoSolutionStoredInternal`) when every failure was a worker's.
    """
    stored = sum(1 for r in results if r.success and r.value_gradient is not None)
    if stored:
        return
    counts = status_counts(results)
    statuses = "; ".join(f"{status} × {n}" for status, n in counts.most_common()) or "no problems"
    if buffer_size > 0:
        warn(
            f"warning: {label}: no TO solution could be stored ({statuses}); training goes on "
            f"with the {buffer_size} records already in the replay buffer"
        )
        return
    head = f"{label}: no TO solution could be stored, so there is nothing to train on"
    if counts and all(status.split(",")[0] in INTERNAL_STATUSES for status in counts):
        raise NoSolutionStoredInternal(f"{head}: every TO worker failed ({statuses})")
    first = next((r for r in results if r.message), None)
    hint = ""
    if first is not None and first.status not in first.message:  # more than "solver returned STATUS"
        hint = f"; the first says: {' '.join(first.message.split())[:160]}"
    raise NoSolutionStored(
        f"{head}: every solve failed ({statuses}){hint}; check the system's dynamics and the cost "
        "(see the phase line above) and the to: settings (to.max_iter, to.tol, "
        "to.max_seconds)"
    )
