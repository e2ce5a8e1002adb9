"""Evaluating a plugin's CasADi function for the contract checks, and explaining what went wrong.

A ``casadi.Callback`` whose ``eval`` raises makes CasADi print the Python traceback and its own
SWIG text on stderr before it raises a ``RuntimeError`` of several lines: :func:`evaluate` keeps all
of that off the terminal and turns it into :class:`ProbeError` with the plugin's own message.
Python's ``math`` functions (or ``float()``) applied to a CasADi symbol do not raise: they give NaN,
which the expression then holds as a constant; :func:`holds_nan_constant` finds it.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from typing import Any

import casadi as ca
import numpy as np

# "…/casadi/core/function_internal.cpp:4080: " before each line of a CasADi error.
_SOURCE_PREFIX = re.compile(r"^\S+\.(?:cpp|hpp|cxx|h):\d+:\s*")


class ProbeError(Exception):
    """A plugin function raised when evaluated; the message is its own (CasADi's wrapping removed)."""


@contextlib.contextmanager
def quiet_output() -> Iterator[None]:
    """Keep what the block prints (Python's streams and file descriptors 1 and 2) off the terminal."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved: list[int] = []
    with tempfile.TemporaryFile() as sink, contextlib.ExitStack() as stack:
        try:
            saved = [os.dup(1), os.dup(2)]
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
        except OSError:  # no such descriptors (an embedding host): Python's streams only
            saved = []
        stack.enter_context(contextlib.redirect_stdout(io.StringIO()))
        stack.enter_context(contextlib.redirect_stderr(io.StringIO()))
        try:
            yield
        finally:
            if saved:
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                for fd in saved:
                    os.close(fd)


def error_text(exc: BaseException) -> str:
    """The plugin's own words in an error CasADi raised around it: its last line, without CasADi's
    source-file prefixes (or the whole message when it is not CasADi's)."""
    lines = [_SOURCE_PREFIX.sub("", line).strip() for line in str(exc).splitlines()]
    lines = [line for line in lines if line]
    text = lines[-1] if lines else ""
    return text or type(exc).__name__


def evaluate(function: Any, *args: Any) -> np.ndarray:
    """``function(*args)`` as a flat array, with nothing printed; :class:`ProbeError` if it raises."""
    try:
        with quiet_output():
            value = function(*args)
    except Exception as exc:  # a plugin's failure, whatever its type: reported, never a traceback
        raise ProbeError(error_text(exc)) from None
    return np.asarray(value, dtype=float).ravel()


def holds_nan_constant(function: Any) -> bool:
    """Whether ``function``'s expression holds a NaN constant (what ``math.sin(symbol)`` leaves).

    SX functions are read instruction by instruction; an MX function is expanded first, which a
    ``Callback`` prevents (then nothing is known: False).
    """
    try:
        with quiet_output():
            sx = function if function.is_a("SXFunction") else function.expand()
            for k in range(sx.n_instructions()):
                if sx.instruction_id(k) == ca.OP_CONST and np.isnan(sx.instruction_constant(k)):
                    return True
    except Exception:  # not expandable, or not a CasADi function at all
        return False
    return False


MATH_ON_SYMBOL_HINT = (
    "its expression holds NaN constants: a function from Python's math module (math.sin, math.exp, "
    "…) or float() was applied to a CasADi symbol, which gives NaN; use CasADi's (ca.sin, ca.exp, …)"
)
