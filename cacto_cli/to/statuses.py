"""What each status of a TO solve means, in a sentence: IPOPT's return statuses (as CasADi names
them), fatrop's return flags (``fatrop_return_flag_N``), and the statuses cacto gives a problem it
stopped or could not start. The per-problem log of training, ``cacto solve`` and the table in
docs/robust-to.md read them from here (tests/test_to_log.py keeps the docs' table equal to
:func:`markdown_table`).
"""

from __future__ import annotations

from dataclasses import dataclass

from cacto_cli.to import engine, tasks

# The engine's name for a fatrop return flag it has no status of its own for.
FATROP_FLAG_PREFIX = "fatrop_return_flag_"


@dataclass(frozen=True)
class StatusText:
    """A status, who gives it, whether the solution is used, and what it means."""

    status: str
    source: str  # "IPOPT", "fatrop", "cacto"
    solved: bool
    sentence: str


def _entries(source: str, solved: bool, rows: dict[str, str]) -> list[StatusText]:
    return [StatusText(status, source, solved, sentence) for status, sentence in rows.items()]


_IPOPT_SOLVED = {
    "Solve_Succeeded": "converged: the optimality conditions hold to to.tol.",
    "Solved_To_Acceptable_Level": (
        "stopped at an acceptable point: the optimality conditions held to to.acceptable_tol for "
        "several iterations in a row but not to to.tol."
    ),
}
_BOTH_FAILED = {
    "Maximum_Iterations_Exceeded": (
        "ran to.max_iter iterations without converging; raise to.max_iter or give a better warm start."
    ),
}
_IPOPT_FAILED = {
    "Infeasible_Problem_Detected": (
        "the iterates converged to a point where the dynamics cannot be satisfied (locally "
        "infeasible); often a warm start far from any feasible trajectory."
    ),
    "Search_Direction_Becomes_Too_Small": (
        "the steps became too small to change the iterate while the optimality conditions still did "
        "not hold; typically a badly scaled or non-smooth cost."
    ),
    "Diverging_Iterates": (
        "the iterates grew without bound (states or controls past 1e20); the cost may be unbounded "
        "below or the dynamics unstable over the horizon."
    ),
    "User_Requested_Stop": "a callback asked IPOPT to stop before it converged.",
    "Feasible_Point_Found": "found a feasible point of a square problem; not an optimum.",
    "Restoration_Failed": (
        "the restoration phase, which IPOPT enters when no step reduces the constraint violation, "
        "could not find a less infeasible point."
    ),
    "Error_In_Step_Computation": (
        "the linear system of a step could not be solved (MUMPS failed, or the regularisation "
        "needed grew too large)."
    ),
    "Maximum_CpuTime_Exceeded": "ran past IPOPT's CPU-time limit.",
    "Not_Enough_Degrees_Of_Freedom": "the problem has more equality constraints than variables.",
    "Invalid_Problem_Definition": "IPOPT refused the problem as defined (e.g. bounds that cross).",
    "Invalid_Option": "an IPOPT option had a value IPOPT does not accept.",
    "Invalid_Number_Detected": (
        "a function value or derivative was NaN or infinite at an iterate (see the diagnosis)."
    ),
    "Unrecoverable_Exception": "IPOPT stopped on an internal exception it could not recover from.",
    "NonIpopt_Exception_Thrown": "a function IPOPT called raised an exception.",
    "Insufficient_Memory": "IPOPT ran out of memory.",
    "Internal_Error": "IPOPT reported an internal error.",
    "unknown": "the solver returned no status.",
}
# fatrop's return flag (the CasADi wheel's fatrop 1.x): 0 success, 1 iteration limit, 2 acceptable
# point, 3 local infeasibility (its restoration phase failed), 4 line search failed, 5 error in the
# step computation, 6 unknown. The engine names 0, 2 and 1-at-max_iter itself.
_FATROP_FAILED = {
    f"{FATROP_FLAG_PREFIX}1": (
        "fatrop stopped at its iteration limit before to.max_iter counted out (its restoration "
        "phase counts iterations of its own)."
    ),
    f"{FATROP_FLAG_PREFIX}3": (
        "fatrop found the problem locally infeasible: its restoration phase could not reduce the "
        "dynamics' violation."
    ),
    f"{FATROP_FLAG_PREFIX}4": (
        "fatrop's line search failed: no step along the search direction was accepted; seen when the "
        "iterates diverged (huge costs, controls far past their limits) or the cost is badly scaled."
    ),
    f"{FATROP_FLAG_PREFIX}5": (
        "fatrop could not compute a step: the Riccati recursion's linear system was indefinite, "
        "rank deficient or gave NaN."
    ),
    f"{FATROP_FLAG_PREFIX}6": "fatrop stopped for a reason it did not name.",
    f"{FATROP_FLAG_PREFIX}-1": "fatrop returned no return flag (an exception inside the solver).",
}
_CACTO_FAILED = {
    engine.TIMEOUT_STATUS: (
        "the solve ran past to.max_seconds and was stopped; raise to.max_seconds or find why it "
        "is slow (cacto solve --verbose); a fatrop solve that never returned may end by itself with "
        "to.watchdog: false."
    ),
    "Error_In_Evaluation": (
        "CasADi raised an error while evaluating the NLP's functions; the message names it."
    ),
    tasks.DIVERGED_STATUS: (
        "the warm start was refused before solving: a state left the sampling box widened "
        "to.warm_start_limit times, or a control exceeded to.warm_start_limit × control_max."
    ),
    tasks.NON_FINITE_STATUS: (
        "the warm start was refused before solving: the plugin's dynamics or costs are not finite "
        "along it (the diagnosis names the function and the node)."
    ),
    "Invalid_Warm_Start": "the warm start had the wrong shape or non-finite values.",
    tasks.WORKER_DIED_STATUS: "two TO workers died while solving this problem (a crash or a kill).",
    tasks.WORKER_ERROR_STATUS: "the TO worker raised an exception (a bug in cacto or a plugin).",
}

STATUSES: dict[str, StatusText] = {
    entry.status: entry
    for entry in (
        *_entries("IPOPT, fatrop", True, _IPOPT_SOLVED),
        *_entries("IPOPT, fatrop", False, _BOTH_FAILED),
        *_entries("IPOPT", False, _IPOPT_FAILED),
        *_entries("fatrop", False, _FATROP_FAILED),
        *_entries("cacto", False, _CACTO_FAILED),
    )
}


def describe(status: str) -> str:
    """The sentence of ``status`` (an unlisted fatrop flag or status gets a generic one)."""
    entry = STATUSES.get(status)
    if entry is not None:
        return entry.sentence
    if status.startswith(FATROP_FLAG_PREFIX):
        return f"fatrop returned flag {status.removeprefix(FATROP_FLAG_PREFIX)}, which cacto does not know."
    return f"the solver returned {status!r}, which cacto does not know."


def markdown_table() -> str:
    """The table of every status (docs/robust-to.md holds it verbatim)."""
    lines = ["| Status | From | Solution used | Meaning |", "| --- | --- | --- | --- |"]
    for entry in STATUSES.values():
        used = "yes" if entry.solved else "no"
        lines.append(f"| `{entry.status}` | {entry.source} | {used} | {entry.sentence} |")
    return "\n".join(lines)
