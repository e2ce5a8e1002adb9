"""The CasADi → torch translation against CasADi itself: outputs and Jacobians on every shipped system
and cost and on the example plugin, every supported operation, and the fallback for functions it
cannot translate (a call to a callback)."""

from __future__ import annotations

import dataclasses
import importlib
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import torch

from cacto_cli.building import system_from_plugin
from cacto_cli.casadi_torch import UntranslatableFunction, translate
from cacto_cli.contract_checks import validate_cost
from cacto_cli.contracts import Cost, System
from cacto_cli.errors import UserInputError
from cacto_cli.learning.networks import Actor
from cacto_cli.learning.rollout import policy_rollout, rollout_dynamics
from cacto_cli.plugins import get_registry
from cacto_cli.problem import OptimalControlProblem, mapped_blocks

REPO = Path(__file__).resolve().parents[1]
PENDULUM_EXAMPLE = REPO / "examples" / "plugin-pendulum"
# Every shipped system with every built-in cost, and the example plugin's pair.
PAIRS = [
    (system, cost)
    for system in ("single_integrator_1d", "single_integrator", "double_integrator", "dubins")
    for cost in ("three_minima", "reach_avoid")
] + [("manipulator_3dof", "reach_avoid"), ("ur5", "reach_avoid"), ("pendulum", "tip_target")]
ARITHMETIC_ONLY = {"single_integrator_1d", "single_integrator", "double_integrator"}  # no libm calls


def build_problem(system_name: str, cost_name: str, monkeypatch: pytest.MonkeyPatch) -> OptimalControlProblem:
    if system_name == "pendulum":
        monkeypatch.syspath_prepend(str(PENDULUM_EXAMPLE))
        module = importlib.import_module("cacto_pendulum.plugin")
        system_plugin, cost_plugin = module.PENDULUM, module.TIP_TARGET
    else:
        registry = get_registry()
        try:
            system_plugin = registry.system(system_name)
        except UserInputError as exc:  # a robot whose optional dependencies are missing
            pytest.skip(str(exc))
        cost_plugin = registry.cost(cost_name)
    system = system_from_plugin(system_plugin)
    cost = validate_cost(cost_plugin.build(system, cost_plugin.build_input(cost_plugin.defaults())), system)
    return OptimalControlProblem(system, cost)


def sample(problem: OptimalControlProblem, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States across 1.5 times the sampling box, controls up to 1.5·u_max (the bound penalty's slope)."""
    rng = np.random.default_rng(seed)
    system = problem.system
    centre = (system.sampling_high + system.sampling_low) / 2
    half = (system.sampling_high - system.sampling_low) / 2
    states = centre + 1.5 * half * rng.uniform(-1, 1, size=(count, problem.n))
    controls = rng.uniform(-1.5, 1.5, size=(count, problem.m)) * np.asarray(system.control_max)
    return states, controls


def casadi_outputs(function: ca.Function, *inputs: np.ndarray) -> list[np.ndarray]:
    """Mapped CasADi outputs as (B, rows, cols) arrays; inputs (B, rows·cols), matrices column-major."""
    count = inputs[0].shape[0]
    arguments = []
    for i, x in enumerate(inputs):
        rows, cols = function.size1_in(i), function.size2_in(i)
        arguments.append(x.reshape(count, cols, rows).transpose(2, 0, 1).reshape(rows, count * cols))
    values = function.map(count)(*arguments)
    values = values if isinstance(values, (list, tuple)) else [values]
    return [
        mapped_blocks(ca.densify(v), function.size1_out(i), count, function.size2_out(i))
        for i, v in enumerate(values)
    ]


def assert_close(ours: np.ndarray, reference: np.ndarray, tol: float) -> None:
    """Equal up to a few rounding steps of the result's magnitude."""
    scale = max(1.0, float(np.max(np.abs(reference))))
    np.testing.assert_allclose(ours, reference, rtol=tol, atol=tol * scale)


@pytest.mark.parametrize(("system_name", "cost_name"), PAIRS)
def test_outputs_equal_casadi(system_name: str, cost_name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    problem = build_problem(system_name, cost_name, monkeypatch)
    states, controls = sample(problem, 300, seed=1)
    x, u = torch.from_numpy(states), torch.from_numpy(controls)
    for name, args in (("dynamics", (x, u)), ("running_cost", (x, u)), ("terminal_cost", (x,))):
        function = getattr(problem, name)
        (ours,) = translate(function)(*args)
        (reference,) = casadi_outputs(function, *(a.numpy() for a in args))
        ours_np = ours.numpy().reshape(reference.shape)
        if name == "dynamics" and system_name in ARITHMETIC_ONLY:
            assert np.array_equal(ours_np, reference)  # the same IEEE operations in the same order
        else:
            assert_close(ours_np, reference, 1e-13)


@pytest.mark.parametrize(("system_name", "cost_name"), PAIRS)
def test_autograd_jacobians_equal_casadi(
    system_name: str, cost_name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    problem = build_problem(system_name, cost_name, monkeypatch)
    states, controls = sample(problem, 200, seed=2)
    xs, us = ca.SX.sym("x", problem.n), ca.SX.sym("u", problem.m)
    f, cost = problem.system.dynamics(xs, us), problem.cost.running(xs, us)
    jacobians = ca.Function(
        "jacobians",
        [xs, us],
        [ca.jacobian(f, xs), ca.jacobian(f, us), ca.jacobian(cost, xs), ca.jacobian(cost, us)],
    )
    f_x, f_u, l_x, l_u = casadi_outputs(jacobians, states, controls)
    x = torch.from_numpy(states).requires_grad_(True)
    u = torch.from_numpy(controls).requires_grad_(True)
    (x_next,) = problem.torch_function("dynamics")(x, u)
    (running,) = problem.torch_function("running_cost")(x, u)
    x_next = x_next.reshape(len(states), problem.n)
    for row in range(problem.n):  # one row of ∂f/∂x and ∂f/∂u per backward pass (samples are independent)
        d_x, d_u = torch.autograd.grad(x_next[:, row].sum(), (x, u), retain_graph=True, allow_unused=True)
        assert_close(torch.zeros_like(x) if d_x is None else d_x, f_x[:, row, :], 1e-12)
        assert_close(d_u.numpy(), f_u[:, row, :], 1e-12)
    d_x, d_u = torch.autograd.grad(running.sum(), (x, u))
    assert_close(d_x.numpy(), l_x[:, 0, :], 1e-12)
    assert_close(d_u.numpy(), l_u[:, 0, :], 1e-12)


@pytest.mark.parametrize(
    ("system_name", "cost_name"), [pair for pair in PAIRS if pair[1] in ("reach_avoid", "tip_target")]
)
def test_matrix_and_sparse_outputs(system_name: str, cost_name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The DDP derivative function (Jacobian and Hessian matrices, many structural zeros) translated."""
    problem = build_problem(system_name, cost_name, monkeypatch)
    states, controls = sample(problem, 50, seed=3)
    function = problem.running_derivatives
    translated = translate(function)
    ours = translated(torch.from_numpy(states), torch.from_numpy(controls))
    reference = casadi_outputs(function, states, controls)
    for i, (mine, expected) in enumerate(zip(ours, reference, strict=True)):
        rows, cols = function.size1_out(i), function.size2_out(i)
        expected_shape = (50,) if rows * cols == 1 else (50, rows) if cols == 1 else (50, rows, cols)
        assert tuple(mine.shape) == expected_shape, function.name_out(i)
        assert_close(mine.numpy().reshape(expected.shape), expected, 1e-12)


def test_every_supported_operation_matches_casadi() -> None:
    a, b = ca.SX.sym("a"), ca.SX.sym("b")
    m = ca.SX.sym("m", 2, 2)
    expressions = [
        a + b, a - b, a * b, a / b, -a, ca.exp(a), ca.log(b), b**a, a**3, b**2.5,
        ca.sqrt(b), a**2, 2 * a, ca.sin(a), ca.cos(a), ca.tan(a), ca.asin(a / 4), ca.acos(a / 4),
        ca.atan(a), a < b, a <= b, a == b, a != b, ca.logic_not(a > 0), ca.logic_and(a > 0, b > 1),
        ca.logic_or(a > 0, b > 1), ca.floor(3 * a), ca.ceil(3 * a), ca.fmod(5 * a, b), ca.fabs(a),
        ca.sign(a), ca.copysign(b, a), ca.if_else(a > 0, b * b, 0), ca.erf(a), ca.fmin(a, b),
        ca.fmax(a, b), 1 / b, ca.sinh(a), ca.cosh(a), ca.tanh(a), ca.asinh(a), ca.acosh(b + 1),
        ca.atanh(a / 4), ca.atan2(a, b), ca.log1p(b), ca.expm1(a), ca.hypot(a, b),
        ca.if_else(a > 0, ca.sin(b), ca.cos(b)),
    ]  # fmt: skip
    function = ca.Function(
        "everything",
        [a, b, m],
        [
            ca.vertcat(*expressions),
            ca.mtimes(m, ca.vertcat(a, b)),
            m.T * a,
            ca.DM([[1.0, 0], [2.0, 0]]),
            ca.sparsify(ca.vertcat(0, a, 0)),
        ],
    )
    rng = np.random.default_rng(4)
    count = 400
    inputs = [
        rng.uniform(-3.5, 3.5, (count, 1)),
        rng.uniform(0.1, 3.0, (count, 1)),
        rng.normal(size=(count, 4)),
    ]
    inputs[0][:8, 0] = [0.0, -0.0, 1.0, -1.0, 2.0, 0.5, 1.5, -2.5]  # ties for comparisons, sign and rounding
    inputs[1][:8, 0] = [1.0, 1.0, 1.0, 1.0, 2.0, 0.5, 1.5, 2.5]
    translated = translate(function)
    ours = translated(*(torch.from_numpy(x) for x in inputs))
    reference = casadi_outputs(function, *inputs)
    assert tuple(ours[2].shape) == (count, 2, 2) and tuple(ours[3].shape) == (count, 2, 2)
    for mine, expected in zip(ours, reference, strict=True):
        assert_close(mine.numpy().reshape(expected.shape), expected, 1e-13)
    # CasADi's erfinv is an approximation (about 1e-6 off); torch's is not, so it is not translated.
    with pytest.raises(UntranslatableFunction, match="OP_ERFINV"):
        translate(ca.Function("inverse_erf", [a], [ca.erfinv(a / 4)]))


def test_constant_expressions_fold_and_scalar_inputs_broadcast() -> None:
    x = ca.SX.sym("x")
    function = ca.Function("f", [x], [ca.vertcat(ca.sin(ca.SX(0.5)) * x, ca.SX(3.0), ca.exp(ca.SX(1.0)))])
    ours = translate(function)(torch.tensor([1.0, 2.0], dtype=torch.float64))
    (reference,) = casadi_outputs(function, np.array([[1.0], [2.0]]))
    np.testing.assert_array_equal(ours[0].numpy(), reference[:, :, 0])


class Passthrough(ca.Callback):
    """The identity as a callback function (CasADi calls back into Python): no SX graph to translate."""

    def __init__(self, size: int) -> None:
        ca.Callback.__init__(self)
        self.size = size
        self.construct("passthrough", {})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.size, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.size, 1)

    def eval(self, arg: list[ca.DM]) -> list[ca.DM]:
        return [arg[0]]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name: str, inames: list[str], onames: list[str], opts: dict) -> ca.Function:
        x, out = ca.MX.sym("x", self.size), ca.MX.sym("out", self.size)
        return ca.Function(name, [x, out], [ca.MX.eye(self.size)], inames, onames, opts)


def test_calls_and_non_sx_functions_are_refused_with_the_reason() -> None:
    passthrough = Passthrough(2)
    x = ca.SX.sym("x", 2)
    with pytest.raises(UntranslatableFunction, match="OP_CALL"):
        translate(ca.Function("g", [x], [passthrough(x) + 1]))
    y = ca.MX.sym("y", 2)
    with pytest.raises(UntranslatableFunction, match="not an SX function"):
        translate(ca.Function("h", [y], [2 * y]))


def callback_problem(
    monkeypatch: pytest.MonkeyPatch,
) -> tuple[OptimalControlProblem, OptimalControlProblem, Passthrough]:
    """The double integrator twice: as shipped, and with its velocity update through a callback
    (returned too: it must outlive the functions that call it)."""
    problem = build_problem("double_integrator", "reach_avoid", monkeypatch)
    system: System = problem.system
    passthrough = Passthrough(2)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    # The shipped dynamics with the control passed through the callback: the same arithmetic.
    dynamics = ca.Function("f_callback", [x, u], [system.dynamics(x, passthrough(u))], ["x", "u"], ["x_next"])
    patched = dataclasses.replace(system, dynamics=dynamics)
    cost: Cost = problem.cost
    return problem, OptimalControlProblem(patched, cost), passthrough


def test_untranslatable_dynamics_fall_back_to_casadi_with_a_notice(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    plain, with_callback, _passthrough = callback_problem(monkeypatch)
    assert with_callback.torch_function("dynamics") is None
    assert "OP_CALL" in with_callback.untranslated["dynamics"]
    notes = [line for line in capsys.readouterr().err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "dynamics" in notes[0] and "mapped CasADi call" in notes[0]
    assert with_callback.torch_function("dynamics") is None  # once: no second notice
    assert capsys.readouterr().err == ""
    assert with_callback.torch_function("running_cost") is not None
    # The rollout goes through the mapped CasADi call and matches the translated rollout of the original.
    torch.manual_seed(0)
    actor = Actor(4, 2, plain.system.state_scale, plain.system.horizon * plain.system.dt, hidden=(16,))
    x0, _ = sample(plain, 5, seed=5)
    steps = np.array([0, 3, 10, 20, 7])
    horizons = np.array([30, 12, 25, 18, 30])
    translated = policy_rollout(actor, plain, x0, steps, horizons)
    fallback = policy_rollout(actor, with_callback, x0, steps, horizons)
    for (s_a, c_a), (s_b, c_b) in zip(translated, fallback, strict=True):
        np.testing.assert_array_equal(s_a, s_b)
        np.testing.assert_array_equal(c_a, c_b)


@pytest.mark.parametrize("system_name", ["double_integrator", "dubins", "single_integrator_1d", "ur5"])
def test_rollout_equals_the_casadi_step_loop(system_name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    problem = build_problem(system_name, "reach_avoid", monkeypatch)
    system = problem.system
    # Small graphs step in torch; the UR5's (about 1,900 instructions) through the mapped CasADi call.
    assert (rollout_dynamics(problem) is None) == (system_name == "ur5")
    torch.manual_seed(1)
    actor = Actor(problem.n, problem.m, system.state_scale, system.horizon * system.dt, hidden=(16, 16))
    x0, _ = sample(problem, 6, seed=6)
    pairs = policy_rollout(actor, problem, x0, np.zeros(6, dtype=int), np.full(6, 40))
    for (states, controls), start in zip(pairs, x0, strict=True):
        expected = [start]
        for k in range(40):  # one CasADi call per step, no batching and no torch
            expected.append(np.asarray(problem.dynamics(expected[-1], controls[k])).ravel())
        if system_name in ARITHMETIC_ONLY:
            np.testing.assert_array_equal(states, np.array(expected))
        else:
            np.testing.assert_allclose(states, np.array(expected), rtol=1e-12, atol=1e-12)
    assert math.isfinite(float(np.sum([s.sum() for s, _ in pairs])))
