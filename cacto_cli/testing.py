"""A reusable contract test for plugin authors: is a system (and a cost) fit for cacto?

One call checks what the framework relies on, and raises :class:`ContractViolation` (an
``AssertionError``, so pytest shows it as a failed test) naming the first problem:

- the plugin builds with its default options (or the ones given), is composed with the task it
  suggests (or those ``task:`` keys given) as a configuration would, and the result passes the
  contract's checks (shapes, declared state and control names, sampling box, limits, regions);
- the dynamics, the end effector and the costs are finite at random states of the sampling box and
  controls within the limits;
- the dynamics' Jacobians ∂f/∂x and ∂f/∂u, and the costs' gradients, agree with central finite
  differences — both the derivatives of the dynamics inlined in a ``casadi.SX`` graph (what TO and
  the DDP backward pass differentiate) and the function's own derivative (``casadi.MX``, which a
  ``custom_jacobian``, a ``Callback``'s ``get_jacobian`` or an external's ``jac_`` provide);
- one short trajectory optimization from the middle of the sampling box succeeds with a finite cost.

Use it in a plugin's tests either as a function::

    from cacto_cli.testing import check_plugin

    def test_contract():
        check_plugin(PENDULUM, TIP_TARGET)

or as a base class whose tests pytest collects::

    from cacto_cli.testing import PluginContractTest

    class TestPendulum(PluginContractTest):
        system_plugin = PENDULUM
        cost_plugin = TIP_TARGET
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from cacto_cli import plugin_options
from cacto_cli.composing import system_from_built
from cacto_cli.contract_checks import validate_cost
from cacto_cli.contracts import Cost, CostPlugin, PluginContractError, PluginOptionError, System, SystemPlugin
from cacto_cli.errors import ConfigError
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.task import TaskSettings, resolve_task
from cacto_cli.to.engine import SolveResult, TrajectoryOptimizer

__all__ = [
    "ContractReport",
    "ContractViolation",
    "PluginContractTest",
    "check_cost",
    "check_jacobians",
    "check_plugin",
    "check_short_solve",
    "check_system",
]

# Central differences: step ε·max(1, |z|); the error is O(ε²) truncation plus O(1e-16/ε) rounding.
FD_STEP = 1e-6
RTOL = 1e-4
ATOL = 1e-6


class ContractViolation(AssertionError):
    """What a plugin does that the framework cannot rely on, in one sentence."""


@dataclass
class ContractReport:
    """What :func:`check_plugin` checked: the built system and cost, the largest derivative error
    against finite differences, and the short solve."""

    system: System
    cost: Cost | None = None
    jacobian_error: float = 0.0
    gradient_error: float = 0.0
    solve: SolveResult | None = None
    checks: list[str] = field(default_factory=list)


def _input(plugin: SystemPlugin | CostPlugin, options: Mapping[str, Any] | None) -> Any:
    given = dict(options or {})
    schema = plugin.schema
    try:
        if schema is not None:
            return plugin.build_input(plugin_options.resolve(schema, given))
        defaults = plugin.defaults()
        unknown = sorted(set(given) - set(defaults))
        if unknown:
            raise plugin_options.OptionError(unknown[0], "unknown option")
        return plugin.build_input({**defaults, **given})
    except plugin_options.OptionError as exc:
        raise ContractViolation(f"{plugin.name}: option {exc.key}: {exc.message}") from None


def _sample(system: System, samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The middle of the box with zero control, then uniform states in the box and controls in
    the limits."""
    rng = np.random.default_rng(seed)
    low, high = np.asarray(system.sampling_low), np.asarray(system.sampling_high)
    u_max = np.asarray(system.control_max)
    xs = np.vstack([0.5 * (low + high), rng.uniform(low, high, size=(samples, system.n))])
    us = np.vstack([np.zeros(system.m), rng.uniform(-u_max, u_max, size=(samples, system.m))])
    return xs, us


def _value(fn: ca.Function, *args: np.ndarray) -> np.ndarray:
    return np.asarray(fn(*args), dtype=float).ravel()


def _check_finite(owner: str, xs: np.ndarray, us: np.ndarray, **functions: ca.Function) -> None:
    """Each function finite at every sample: f(x, u) for functions of the state and the control,
    f(x) for functions of the state alone."""
    for x, u in zip(xs, us, strict=True):
        for label, fn in functions.items():
            args = (x, u) if fn.n_in() == 2 else (x,)
            if not np.all(np.isfinite(_value(fn, *args))):
                raise ContractViolation(f"{owner}: {label} is not finite at x={x.tolist()}, u={u.tolist()}")


def _finite_difference(fn: ca.Function, args: list[np.ndarray], which: int, step: float) -> np.ndarray:
    """∂fn/∂args[which] by central differences, shape (outputs, len(args[which]))."""
    base = args[which]
    columns = []
    for i in range(base.size):
        h = step * max(1.0, abs(float(base[i])))
        plus, minus = [a.copy() for a in args], [a.copy() for a in args]
        plus[which][i] += h
        minus[which][i] -= h
        columns.append((_value(fn, *plus) - _value(fn, *minus)) / (2 * h))
    return np.column_stack(columns)


def _symbolic_jacobians(fn: ca.Function, sizes: list[int], kind: Any, label: str) -> ca.Function:
    symbols = [kind.sym(f"z{i}", size) for i, size in enumerate(sizes)]
    try:
        out = fn(*symbols)
    except Exception as exc:
        name = kind.__name__
        raise ContractViolation(
            f"{label} cannot be called with casadi.{name} symbols (the framework differentiates it "
            f"that way): {' '.join(str(exc).split())[:300]}"
        ) from None
    return ca.Function("jacobians", symbols, [ca.jacobian(out, s) for s in symbols])


def check_jacobians(
    fn: ca.Function,
    points: list[list[np.ndarray]],
    label: str,
    input_names: tuple[str, ...],
    rtol: float = RTOL,
    atol: float = ATOL,
    step: float = FD_STEP,
) -> float:
    """Check the derivatives CasADi gives for ``fn`` (SX-inlined and the function's own, MX) against
    central finite differences at every point; returns the largest deviation, raises
    :class:`ContractViolation` naming the input, the entry and the point where it is too large."""
    sizes = [int(fn.size1_in(i)) for i in range(fn.n_in())]
    worst = 0.0
    for kind in (ca.SX, ca.MX):
        jacobians = _symbolic_jacobians(fn, sizes, kind, label)
        for args in points:
            values = jacobians(*args)
            values = values if isinstance(values, (list, tuple)) else [values]
            symbolic = [np.asarray(j, dtype=float) for j in values]
            for which, name in enumerate(input_names):
                numeric = _finite_difference(fn, args, which, step)
                error = np.abs(symbolic[which] - numeric)
                allowed = atol + rtol * np.abs(numeric)
                worst = max(worst, float(np.max(error)))
                if np.any(error > allowed) or not np.all(np.isfinite(symbolic[which])):
                    row, col = np.unravel_index(int(np.argmax(error - allowed)), error.shape)
                    where = ", ".join(f"{a.tolist()}" for a in args)
                    path = "its own derivative (MX)" if kind is ca.MX else "the SX graph TO uses"
                    raise ContractViolation(
                        f"{label}: ∂{label}/∂{name}[{row}, {col}] from {path} is "
                        f"{symbolic[which][row, col]:.6g}, finite differences give {numeric[row, col]:.6g} "
                        f"at ({where})"
                    )
    return worst


def check_system(
    plugin: SystemPlugin,
    options: Mapping[str, Any] | None = None,
    *,
    samples: int = 8,
    seed: int = 0,
    rtol: float = RTOL,
    atol: float = ATOL,
    report: ContractReport | None = None,
    task: Mapping[str, Any] | None = None,
) -> System:
    """Build the system (defaults, or ``options`` over them) with the task it suggests (``task``
    keys over it), compose it as a configuration would, and check it; returns it."""
    try:
        resolved = TaskSettings.from_dict(resolve_task(dict(task or {}), plugin.task_defaults, "task"))
        system = system_from_built(plugin, plugin.build(_input(plugin, options)), resolved)
    except PluginOptionError as exc:
        raise ContractViolation(f"{plugin.name}: option {exc.key}: {exc.message}") from None
    except (PluginContractError, ConfigError) as exc:
        raise ContractViolation(f"system {plugin.name!r}: {exc}") from None
    xs, us = _sample(system, samples, seed)
    _check_finite(
        f"system {plugin.name!r}", xs, us, dynamics=system.dynamics, end_effector=system.end_effector
    )
    points = [[x, u] for x, u in zip(xs, us, strict=True)]
    error = check_jacobians(system.dynamics, points, "dynamics", ("x", "u"), rtol, atol)
    if report is not None:
        report.system = system
        report.jacobian_error = error
        report.checks += [
            "system builds and passes the contract",
            f"dynamics finite at {len(xs)} points",
            f"dynamics Jacobians match finite differences (max deviation {error:.2e})",
        ]
    return system


def check_cost(
    plugin: CostPlugin,
    system: System,
    options: Mapping[str, Any] | None = None,
    *,
    samples: int = 8,
    seed: int = 0,
    rtol: float = RTOL,
    atol: float = ATOL,
    report: ContractReport | None = None,
) -> Cost:
    """Build the cost for ``system`` and check it: shapes, finiteness and gradients; returns it."""
    try:
        cost = validate_cost(plugin.build(system, _input(plugin, options)), system)
    except PluginOptionError as exc:
        raise ContractViolation(f"{plugin.name}: option {exc.key}: {exc.message}") from None
    except PluginContractError as exc:
        raise ContractViolation(f"cost {plugin.name!r}: {exc}") from None
    xs, us = _sample(system, samples, seed)
    _check_finite(
        f"cost {plugin.name!r}", xs, us, **{"running cost": cost.running, "terminal cost": cost.terminal}
    )
    running = check_jacobians(
        cost.running, [[x, u] for x, u in zip(xs, us, strict=True)], "running cost", ("x", "u"), rtol, atol
    )
    terminal = check_jacobians(cost.terminal, [[x] for x in xs], "terminal cost", ("x",), rtol, atol)
    for term in cost.terms:  # each named term on its own, so that a failure names the term
        if term.running is not None:
            label = f"cost term {term.name!r}"
            check_jacobians(
                term.running, [[x, u] for x, u in zip(xs, us, strict=True)], label, ("x", "u"), rtol, atol
            )
        if term.terminal is not None:
            label = f"terminal cost term {term.name!r}"
            check_jacobians(term.terminal, [[x] for x in xs], label, ("x",), rtol, atol)
    if report is not None:
        report.cost = cost
        report.gradient_error = max(running, terminal)
        report.checks += [f"cost finite at {len(xs)} points", "cost gradients match finite differences"]
    return cost


def check_short_solve(
    system: System, cost: Cost, horizon: int = 10, x0: np.ndarray | None = None, solver: str = "ipopt"
) -> SolveResult:
    """One TO solve over ``horizon`` steps from ``x0`` (the middle of the sampling box by default)."""
    x_init = 0.5 * (np.asarray(system.sampling_low) + np.asarray(system.sampling_high)) if x0 is None else x0
    problem = OptimalControlProblem(system, cost)
    result = TrajectoryOptimizer(problem, {"solver": solver, "max_iter": 500}).solve(
        x_init, min(horizon, system.horizon)
    )
    if not result.success or not np.isfinite(result.total_cost):
        raise ContractViolation(
            f"a {horizon}-step solve of {system.name!r} with {cost.name!r} from "
            f"x0={np.asarray(x_init).tolist()} failed: {result.status} {result.message}".rstrip()
        )
    return result


def check_plugin(
    system_plugin: SystemPlugin,
    cost_plugin: CostPlugin | None = None,
    system_options: Mapping[str, Any] | None = None,
    cost_options: Mapping[str, Any] | None = None,
    *,
    samples: int = 8,
    seed: int = 0,
    solve_horizon: int = 10,
    task: Mapping[str, Any] | None = None,
) -> ContractReport:
    """Every check above for a system and (optionally) a cost paired with it, and one short solve."""
    report = ContractReport(system=None)  # type: ignore[arg-type]
    system = check_system(system_plugin, system_options, samples=samples, seed=seed, report=report, task=task)
    if cost_plugin is not None:
        cost = check_cost(cost_plugin, system, cost_options, samples=samples, seed=seed, report=report)
        if solve_horizon > 0:
            report.solve = check_short_solve(system, cost, solve_horizon)
            report.checks.append(f"{solve_horizon}-step solve succeeded (cost {report.solve.total_cost:.6g})")
    return report


class PluginContractTest:
    """Base class of a pytest class that runs the contract test on a plugin's system and cost.

    Subclass it as ``TestSomething`` and set ``system_plugin`` (and ``cost_plugin``, options,
    ``solve_horizon``); pytest then collects the three tests below.
    """

    system_plugin: ClassVar[SystemPlugin]
    cost_plugin: ClassVar[CostPlugin | None] = None
    system_options: ClassVar[Mapping[str, Any]] = {}
    # ``task:`` keys over the task the system suggests (dt, integrator, control_max …).
    task: ClassVar[Mapping[str, Any]] = {}
    cost_options: ClassVar[Mapping[str, Any]] = {}
    samples: ClassVar[int] = 8
    solve_horizon: ClassVar[int] = 10

    def _system(self) -> System:
        return check_system(self.system_plugin, self.system_options, samples=self.samples, task=self.task)

    def test_system_contract(self) -> None:
        """The system builds, is finite over the sampling box and its Jacobians are right."""
        self._system()

    def test_cost_contract(self) -> None:
        """The cost builds for the system, is finite and its gradients are right."""
        if self.cost_plugin is not None:
            check_cost(self.cost_plugin, self._system(), self.cost_options, samples=self.samples)

    def test_short_solve(self) -> None:
        """One short TO solve from the middle of the sampling box succeeds."""
        if self.cost_plugin is not None and self.solve_horizon > 0:
            system = self._system()
            cost = check_cost(self.cost_plugin, system, self.cost_options, samples=1)
            check_short_solve(system, cost, self.solve_horizon)
