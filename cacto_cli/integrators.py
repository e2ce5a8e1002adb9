"""Discretizing continuous dynamics ẋ = f(x, u) into x_next = F(x, u) over one time step.

The task's ``integrator`` and ``substeps`` pick the scheme: ``substeps`` steps of h = dt/substeps of
explicit Euler, semi-implicit (symplectic) Euler for second-order systems x = [q, q̇], or the
classical fourth-order Runge-Kutta method. The result is one expanded SX function, so CasADi
differentiates it exactly and code-generates it as one graph.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

INTEGRATORS = ("euler", "semi_implicit_euler", "rk4")


def discretize(
    continuous: ca.Function, dt: float, integrator: str, substeps: int = 1, second_order: bool = False
) -> ca.Function:
    """x_next = F(x, u): ``substeps`` steps of dt/substeps of ``integrator`` applied to ẋ = f(x, u).

    ``euler``: x⁺ = x + h·f(x, u). ``semi_implicit_euler`` (``second_order`` only, x = [q, q̇]):
    q̇⁺ = q̇ + h·q̈(x, u) first, then q⁺ = q + h·q̇⁺. ``rk4``: the classical Runge-Kutta step.
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r} (one of {', '.join(INTEGRATORS)})")
    if integrator == "semi_implicit_euler" and not second_order:
        raise ValueError("semi_implicit_euler needs second-order dynamics (x = [q, q̇])")
    n, m = continuous.size1_in(0), continuous.size1_in(1)
    symbol = _symbol_type(continuous)
    x, u = symbol.sym("x", n), symbol.sym("u", m)
    h = dt / substeps
    half = n // 2

    def f(state: Any) -> Any:
        return continuous(state, u)

    state = x
    for _ in range(substeps):
        if integrator == "euler":
            state = state + h * f(state)
        elif integrator == "semi_implicit_euler":
            q, v = state[:half], state[half:]
            v_next = v + h * f(state)[half:]
            state = ca.vertcat(q + h * v_next, v_next)
        else:
            k1 = f(state)
            k2 = f(state + h / 2 * k1)
            k3 = f(state + h / 2 * k2)
            k4 = f(state + h * k3)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return _function(symbol, x, u, state)


def fix_time_step(discrete: ca.Function, dt: float) -> ca.Function:
    """x_next = F(x, u) from discrete dynamics f(x, u, dt) with the task's time step."""
    n, m = discrete.size1_in(0), discrete.size1_in(1)
    symbol = _symbol_type(discrete)
    x, u = symbol.sym("x", n), symbol.sym("u", m)
    return _function(symbol, x, u, discrete(x, u, dt))


def _symbol_type(fn: ca.Function) -> Any:
    # A plugin's MX function may carry derivatives of its own (custom_jacobian): calling it with SX
    # symbols would inline its body and drop them.
    return ca.MX if fn.is_a("MXFunction") else ca.SX


def _function(symbol: Any, x: Any, u: Any, x_next: Any) -> ca.Function:
    function = ca.Function("f", [x, u], [x_next], ["x", "u"], ["x_next"])
    # Expanding inlines the calls: one flat SX graph that CasADi differentiates and code-generates.
    return function.expand() if symbol is ca.SX else function
