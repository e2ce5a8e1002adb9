"""CasADi SX functions as batched torch functions, translated instruction by instruction.

The actor step and the batched rollouts evaluate a plugin's dynamics and running cost for a whole
batch. Translating the SX graph of a ``casadi.Function`` into a torch FX graph (one torch op per SX
instruction, every operand a column of the batch) lets those evaluations run inside torch, so
autograd differentiates them and ``torch.compile`` fuses them with the networks; no system-specific
torch code is needed. Arithmetic (+, −, ·, /, √) is IEEE-exact in both, so outputs agree with
CasADi's to the last bit; transcendental functions (sin, exp, …) come from torch's math library and
may differ from CasADi's (the C library's) by a rounding step.

A function that is not an SX function, or holds an operation without an exact torch counterpart (a
call to an external or callback function; ``erfinv``, which CasADi approximates to about 1e-6),
raises :class:`UntranslatableFunction`; the callers then keep the mapped CasADi evaluation.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import torch
from torch import fx

__all__ = ["TorchFunction", "UntranslatableFunction", "self_check", "translate"]

Operand = fx.Node | float


class UntranslatableFunction(Exception):
    """A CasADi function that cannot be written as torch ops (the message says why)."""


def _tensors(*values: torch.Tensor | float) -> tuple[torch.Tensor, ...]:
    """Constants as 0-d tensors of the other operand's dtype (for ops that take no Python numbers)."""
    like = next(v for v in values if isinstance(v, torch.Tensor))
    return tuple(
        v if isinstance(v, torch.Tensor) else torch.tensor(v, dtype=like.dtype, device=like.device)
        for v in values
    )


def _as_float(mask: torch.Tensor, *values: torch.Tensor | float) -> torch.Tensor:
    """A comparison's boolean result as 1.0/0.0 in the operands' dtype (CasADi's convention)."""
    like = next(v for v in values if isinstance(v, torch.Tensor))
    return mask.to(like.dtype)


def _lt(a: Any, b: Any) -> torch.Tensor:
    return _as_float(torch.lt(*_tensors(a, b)), a, b)


def _le(a: Any, b: Any) -> torch.Tensor:
    return _as_float(torch.le(*_tensors(a, b)), a, b)


def _eq(a: Any, b: Any) -> torch.Tensor:
    return _as_float(torch.eq(*_tensors(a, b)), a, b)


def _ne(a: Any, b: Any) -> torch.Tensor:
    return _as_float(torch.ne(*_tensors(a, b)), a, b)


def _not(a: torch.Tensor) -> torch.Tensor:
    return _as_float(torch.eq(a, 0), a)


def _and(a: Any, b: Any) -> torch.Tensor:
    x, y = _tensors(a, b)
    return _as_float(torch.logical_and(x != 0, y != 0), a, b)


def _or(a: Any, b: Any) -> torch.Tensor:
    x, y = _tensors(a, b)
    return _as_float(torch.logical_or(x != 0, y != 0), a, b)


def _if_else_zero(condition: Any, value: Any) -> torch.Tensor:
    c, v = _tensors(condition, value)
    return torch.where(c != 0, v, torch.zeros_like(v))


def _sign(a: torch.Tensor) -> torch.Tensor:
    return torch.sign(a)


def _pow(a: Any, b: Any) -> torch.Tensor:
    if isinstance(a, torch.Tensor):
        return torch.pow(a, b)
    return torch.pow(*_tensors(a, b))


def _sq(a: torch.Tensor) -> torch.Tensor:
    return a * a


def _twice(a: torch.Tensor) -> torch.Tensor:
    return a + a


def _inv(a: torch.Tensor) -> torch.Tensor:
    return 1.0 / a


def _fmod(a: Any, b: Any) -> torch.Tensor:
    return torch.fmod(*_tensors(a, b))


def _copysign(a: Any, b: Any) -> torch.Tensor:
    return torch.copysign(*_tensors(a, b))


def _fmin(a: Any, b: Any) -> torch.Tensor:
    return torch.fmin(*_tensors(a, b))


def _fmax(a: Any, b: Any) -> torch.Tensor:
    return torch.fmax(*_tensors(a, b))


def _atan2(a: Any, b: Any) -> torch.Tensor:
    return torch.atan2(*_tensors(a, b))


def _hypot(a: Any, b: Any) -> torch.Tensor:
    return torch.hypot(*_tensors(a, b))


# CasADi operation code -> (arity, torch implementation). The implementations follow
# casadi/core/calculus.hpp: sq(x) = x·x, twice(x) = x + x, inv(x) = 1/x, if_else_zero(c, x) = c ? x : 0.
_OPERATIONS: dict[int, tuple[int, Callable[..., Any]]] = {
    ca.OP_ADD: (2, operator.add),
    ca.OP_SUB: (2, operator.sub),
    ca.OP_MUL: (2, operator.mul),
    ca.OP_DIV: (2, operator.truediv),
    ca.OP_NEG: (1, operator.neg),
    ca.OP_EXP: (1, torch.exp),
    ca.OP_LOG: (1, torch.log),
    ca.OP_POW: (2, _pow),
    ca.OP_CONSTPOW: (2, _pow),
    ca.OP_SQRT: (1, torch.sqrt),
    ca.OP_SQ: (1, _sq),
    ca.OP_TWICE: (1, _twice),
    ca.OP_SIN: (1, torch.sin),
    ca.OP_COS: (1, torch.cos),
    ca.OP_TAN: (1, torch.tan),
    ca.OP_ASIN: (1, torch.asin),
    ca.OP_ACOS: (1, torch.acos),
    ca.OP_ATAN: (1, torch.atan),
    ca.OP_LT: (2, _lt),
    ca.OP_LE: (2, _le),
    ca.OP_EQ: (2, _eq),
    ca.OP_NE: (2, _ne),
    ca.OP_NOT: (1, _not),
    ca.OP_AND: (2, _and),
    ca.OP_OR: (2, _or),
    ca.OP_FLOOR: (1, torch.floor),
    ca.OP_CEIL: (1, torch.ceil),
    ca.OP_FMOD: (2, _fmod),
    ca.OP_FABS: (1, torch.abs),
    ca.OP_SIGN: (1, _sign),
    ca.OP_COPYSIGN: (2, _copysign),
    ca.OP_IF_ELSE_ZERO: (2, _if_else_zero),
    ca.OP_ERF: (1, torch.erf),
    ca.OP_FMIN: (2, _fmin),
    ca.OP_FMAX: (2, _fmax),
    ca.OP_INV: (1, _inv),
    ca.OP_SINH: (1, torch.sinh),
    ca.OP_COSH: (1, torch.cosh),
    ca.OP_TANH: (1, torch.tanh),
    ca.OP_ASINH: (1, torch.asinh),
    ca.OP_ACOSH: (1, torch.acosh),
    ca.OP_ATANH: (1, torch.atanh),
    ca.OP_ATAN2: (2, _atan2),
    ca.OP_LOG1P: (1, torch.log1p),
    ca.OP_EXPM1: (1, torch.expm1),
    ca.OP_HYPOT: (2, _hypot),
}
_OPERATION_NAMES = {getattr(ca, name): name for name in dir(ca) if name.startswith("OP_")}


def _fold(operation: Callable[..., Any], operands: list[float]) -> float:
    """An operation on constants only, evaluated once in double precision."""
    values = [torch.tensor(v, dtype=torch.float64) for v in operands]
    return float(operation(*values))


@dataclass(frozen=True)
class TorchFunction:
    """A CasADi function as a batched torch function.

    Call it with one tensor per CasADi input, of shape (B, rows·cols) (a matrix input column by
    column, as CasADi stores it; a scalar input may also be (B,)). Outputs, one per CasADi output:
    (B,) for a scalar, (B, rows) for a column vector, (B, rows, cols) otherwise; structural zeros of
    a sparse output are zeros. Differentiable by autograd and traceable by ``torch.compile``.
    """

    name: str
    module: fx.GraphModule
    input_sizes: tuple[int, ...]
    output_shapes: tuple[tuple[int, int], ...]
    instructions: int

    def __call__(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if len(inputs) != len(self.input_sizes):
            raise ValueError(f"{self.name}: expected {len(self.input_sizes)} inputs, got {len(inputs)}")
        return self.module(*(x.reshape(x.shape[0], -1) for x in inputs))

    @property
    def code(self) -> str:
        """The generated Python source (for reading and debugging)."""
        return self.module.code


def translate(function: ca.Function) -> TorchFunction:
    """Translate an SX ``casadi.Function`` into a :class:`TorchFunction` with the same outputs.

    Raises :class:`UntranslatableFunction` for a non-SX function or an SX graph with an operation
    that has no torch counterpart (e.g. a call node of an external function).
    """
    name = function.name()
    if not function.is_a("SXFunction"):
        raise UntranslatableFunction(f"{name} is a {function.class_name()}, not an SX function")
    if function.n_in() == 0 or all(function.nnz_in(i) == 0 for i in range(function.n_in())):
        raise UntranslatableFunction(f"{name} has no inputs to take the batch size from")
    graph = fx.Graph()
    placeholders = [graph.placeholder(f"in{i}_{function.name_in(i)}") for i in range(function.n_in())]
    dense_index = [_dense_positions(function.sparsity_in(i)) for i in range(function.n_in())]
    columns: dict[tuple[int, int], fx.Node] = {}

    def column(index: int, nonzero: int) -> fx.Node:
        key = (index, nonzero)
        if key not in columns:
            columns[key] = graph.call_function(
                torch.select, (placeholders[index], 1, dense_index[index][nonzero])
            )
        return columns[key]

    work: dict[int, Operand] = {}
    outputs: list[dict[int, Operand]] = [{} for _ in range(function.n_out())]
    for k in range(function.n_instructions()):
        op = function.instruction_id(k)
        args = list(function.instruction_input(k))
        results = list(function.instruction_output(k))
        if op == ca.OP_INPUT:
            work[results[0]] = column(args[0], args[1])
        elif op == ca.OP_OUTPUT:
            outputs[results[0]][results[1]] = work[args[0]]
        elif op == ca.OP_CONST:
            work[results[0]] = float(function.instruction_constant(k))
        elif op == ca.OP_ASSIGN:
            work[results[0]] = work[args[0]]
        elif op in _OPERATIONS:
            arity, implementation = _OPERATIONS[op]
            operands = [work[a] for a in args[:arity]]
            if all(isinstance(v, float) for v in operands):
                work[results[0]] = _fold(implementation, operands)  # type: ignore[arg-type]
            else:
                work[results[0]] = graph.call_function(implementation, tuple(operands))
        else:
            label = _OPERATION_NAMES.get(op, str(op))
            raise UntranslatableFunction(f"{name}: operation {label} has no torch translation")

    reference = next(column(i, 0) for i in range(function.n_in()) if function.nnz_in(i) > 0)
    results_nodes = []
    shapes = []
    for i, entries in enumerate(outputs):
        sparsity = function.sparsity_out(i)
        rows, cols = sparsity.size1(), sparsity.size2()
        shapes.append((rows, cols))
        dense: list[Operand] = [0.0] * (rows * cols)
        for nonzero, position in enumerate(_dense_positions(sparsity)):
            dense[position] = entries.get(nonzero, 0.0)
        results_nodes.append(_assemble(graph, dense, rows, cols, reference))
    graph.output(tuple(results_nodes))
    module = fx.GraphModule(torch.nn.Module(), graph, class_name=f"Translated_{_identifier(name)}")
    return TorchFunction(
        name=name,
        module=module,
        input_sizes=tuple(function.numel_in(i) for i in range(function.n_in())),
        output_shapes=tuple(shapes),
        instructions=function.n_instructions(),
    )


def _dense_positions(sparsity: ca.Sparsity) -> list[int]:
    """Column-major dense index of each structural nonzero."""
    return [int(k) for k in sparsity.find()]


def _assemble(graph: fx.Graph, dense: list[Operand], rows: int, cols: int, reference: fx.Node) -> fx.Node:
    """One output from its entries (column-major): (B,), (B, rows) or (B, rows, cols)."""
    entries = [
        v if isinstance(v, fx.Node) else graph.call_function(torch.full_like, (reference, v)) for v in dense
    ]
    if rows * cols == 1:
        return entries[0]
    stacked = graph.call_function(torch.stack, (entries, 1))
    if cols == 1:
        return stacked
    by_column = graph.call_method("reshape", (stacked, -1, cols, rows))
    return graph.call_method("transpose", (by_column, 1, 2))


def _identifier(name: str) -> str:
    cleaned = "".join(ch if ch.isalnum() else "_" for ch in name)
    return cleaned if cleaned and not cleaned[0].isdigit() else f"f_{cleaned}"


def self_check(
    function: ca.Function, translated: TorchFunction, inputs: list[np.ndarray], rtol: float = 1e-9
) -> float:
    """Largest relative deviation of ``translated`` from ``function`` on a batch of inputs.

    ``inputs``: one (B, numel) array per input. Raises :class:`UntranslatableFunction` when the
    deviation exceeds ``rtol`` (relative to max(1, |CasADi value|)).
    """
    count = inputs[0].shape[0]
    expected = function.map(count)(*(x.T for x in inputs))
    expected = expected if isinstance(expected, (list, tuple)) else [expected]
    with torch.no_grad():
        got = translated(*(torch.as_tensor(x, dtype=torch.float64) for x in inputs))
    worst = 0.0
    for i, (value, mine) in enumerate(zip(expected, got, strict=True)):
        rows, cols = translated.output_shapes[i]
        reference = np.asarray(ca.densify(value)).reshape(rows, count, cols).transpose(1, 0, 2)
        ours = mine.numpy().reshape(count, rows, cols)
        if not np.all(np.isfinite(reference) == np.isfinite(ours)):
            raise UntranslatableFunction(f"{function.name()}: output {i} differs from CasADi in finiteness")
        finite = np.isfinite(reference)
        scale = np.maximum(1.0, np.abs(reference[finite]))
        deviation = float(np.max(np.abs(ours[finite] - reference[finite]) / scale, initial=0.0))
        if not deviation <= rtol or math.isnan(deviation):
            raise UntranslatableFunction(
                f"{function.name()}: output {i} deviates from CasADi by {deviation:.2e} (relative)"
            )
        worst = max(worst, deviation)
    return worst
