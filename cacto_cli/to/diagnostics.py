"""What a TO worker says about a solve beyond its status: captured solver output, non-finite values.

CasADi and the solvers print from C++ straight to the process's stdout and stderr: a cost that is
NaN away from the point checked at load time produced hundreds of ``NaN detected`` lines per solve.
A worker captures that output per solve (at file-descriptor level, where C++ writes), and when a
solve met non-finite values it names the plugin function (dynamics, running cost, terminal cost, or
their derivatives) and the first node and state where it is not finite, so the pool can report it
once per phase.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from typing import IO

import numpy as np

from cacto_cli.problem import OptimalControlProblem

# CasADi names the NLP function whose output was not finite: objective, constraints, their
# derivatives. Whose plugin functions each of them contains, and in what words:
_NLP_FUNCTIONS = {
    "f": ("cost", "the cost (running or terminal)"),
    "grad_f": ("cost", "the gradient of the cost (running or terminal)"),
    "g": ("system", "the dynamics"),
    "jac_g": ("system", "the Jacobian of the dynamics"),
    "hess_l": ("cost", "second derivatives of the cost or of the dynamics"),
}
_CASADI_NON_FINITE = re.compile(r"nlp_(\w+) failed: (NaN|Inf) detected")
MAX_OUTPUT_CHARS = 4000


def _libc_flush() -> None:
    with contextlib.suppress(OSError, AttributeError):  # no C library (not expected on Linux/macOS)
        ctypes.CDLL(None).fflush(None)


class NativeOutputCapture:
    """Redirects file descriptors 1 and 2 into a private file while a block runs; ``text`` has it."""

    def __init__(self) -> None:
        # One file for the worker's whole life, emptied before each capture.
        self._file: IO[bytes] = tempfile.TemporaryFile()  # noqa: SIM115
        self.text = ""

    @contextlib.contextmanager
    def capture(self) -> Iterator[NativeOutputCapture]:
        """Capture what the block writes to stdout/stderr, Python's and C's alike."""
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        _libc_flush()
        saved = os.dup(1), os.dup(2)
        self._file.seek(0)
        self._file.truncate()
        os.dup2(self._file.fileno(), 1)
        os.dup2(self._file.fileno(), 2)
        try:
            yield self
        finally:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    stream.flush()
            _libc_flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            self._file.seek(0)
            raw = self._file.read(MAX_OUTPUT_CHARS + 1)
            self.text = raw.decode("utf-8", "replace")

    def close(self) -> None:
        """Delete the private file."""
        self._file.close()


def _vector(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{float(v):.4g}" for v in np.ravel(values)) + "]"


def _first_bad_node(mapped_output: np.ndarray, horizon: int) -> int | None:
    """First node with a non-finite value in a mapped output (rows × (horizon·cols), node k in
    columns k·cols … k·cols + cols − 1)."""
    blocks = np.asarray(mapped_output, dtype=float).reshape(np.shape(mapped_output)[0], horizon, -1)
    bad = ~np.isfinite(blocks).all(axis=(0, 2))
    return int(np.argmax(bad)) if bad.any() else None


_DERIVATIVES = (
    "∂f/∂x (the dynamics' Jacobian)",
    "∂f/∂u (the dynamics' Jacobian)",
    "∂l/∂x (the running cost's gradient)",
    "∂l/∂u (the running cost's gradient)",
    "∂²l/∂x² (the running cost's Hessian)",
    "∂²l/∂u² (the running cost's Hessian)",
    "∂²l/∂x∂u (the running cost's Hessian)",
)


def non_finite_location(
    problem: OptimalControlProblem, states: np.ndarray, controls: np.ndarray, derivatives: bool = True
) -> tuple[str, str] | None:
    """The first plugin function that is not finite along a trajectory, else None.

    Returns (``"system"`` or ``"cost"``: whose function it is, what is not finite at which node and
    state). Values are checked before first derivatives (dynamics and running cost at every node,
    then the terminal cost), so a NaN value is named as such and not as its derivative; without
    ``derivatives`` only the values are checked (a third of the time).
    """
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(controls))):
        return None  # the iterate itself is not finite: nothing to evaluate the plugin at
    horizon = len(controls)
    xs, us, x_last = states[:-1].T, controls.T, states[-1]
    with np.errstate(all="ignore"):
        checks = [
            ("dynamics", problem.mapped("dynamics", horizon)(xs, us)),
            ("running cost", problem.mapped("running_cost", horizon)(xs, us)),
        ]
        if derivatives:
            jacobians = problem.mapped("running_derivatives", horizon)(xs, us)
            checks.extend(zip(_DERIVATIVES, jacobians, strict=True))
        terminal_checks = [("terminal cost", np.asarray(problem.terminal_cost(x_last)))]
        if derivatives:
            gradient = np.asarray(problem.terminal_gradient(x_last))
            terminal_checks.append(("∂l_T/∂x (the terminal cost's gradient)", gradient))
    for what, value in checks:
        node = _first_bad_node(np.asarray(value), horizon)
        if node is not None:
            where = f"x = {_vector(states[node])}, u = {_vector(controls[node])}"
            owner = "system" if what.startswith(("dynamics", "∂f")) else "cost"
            return owner, f"{what} is not finite at node {node}: {where}"
    for what, value in terminal_checks:
        if not np.all(np.isfinite(value)):
            return "cost", f"{what} is not finite at node {horizon}: x = {_vector(x_last)}"
    return None


def reported_non_finite(solver_output: str) -> tuple[str, str] | None:
    """What CasADi reported as not finite in a solve's output, as (owner, words) like
    :func:`non_finite_location`; None when it reported nothing."""
    match = _CASADI_NON_FINITE.search(solver_output)
    if match is None:
        return None
    owner, part = _NLP_FUNCTIONS.get(match.group(1), ("cost", f"the NLP function nlp_{match.group(1)}"))
    return owner, f"the solver met {match.group(2)} in {part} at an iterate it did not return"
