"""V_x along a TO solution by the backward pass of DDP (Gauss-Newton: no second derivatives of f).

    V_x(H) = ∂l_T/∂x,  V_xx(H) = ∂²l_T/∂x²
    Q_x  = l_x  + Aᵀ V_x',          Q_u  = l_u  + Bᵀ V_x'
    Q_xx = l_xx + Aᵀ V_xx' A,       Q_uu = l_uu + Bᵀ V_xx' B,     Q_xu = l_xu + Aᵀ V_xx' B
    V_x  = Q_x  − Q_xu Q_uu⁻¹ Q_u,  V_xx = Q_xx − Q_xu Q_uu⁻¹ Q_xuᵀ

All derivatives come from CasADi, evaluated for the whole trajectory in one mapped call; only the
recursion runs in numpy. At a converged solution Q_u = 0 (stationarity in u), so V_x(t) is the costate
l_x + Aᵀ V_x(t+1). In the sign convention of :mod:`cacto_cli.to.engine` (constraints written
x_0 − x_init and x_{t+1} − f(x_t, u_t), Lagrangian J + λᵀg) this is V_x(t) = −λ_t, the negated
multiplier of the constraint whose left-hand side is x_t; V_x(0) is also dJ*/dx_init.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from cacto_cli.problem import OptimalControlProblem, mapped_blocks

_TERMINAL_ATTR = "_cacto_terminal_derivatives"


def terminal_derivatives(problem: OptimalControlProblem) -> ca.Function:
    """CasADi function x -> (∂l_T/∂x, ∂²l_T/∂x²), built once per problem and kept on it."""
    fn = getattr(problem, _TERMINAL_ATTR, None)
    if fn is None:
        x = ca.SX.sym("x", problem.n)
        l_term = problem.terminal_cost(x)
        grad = ca.gradient(l_term, x)
        fn = ca.Function("l_T_derivatives", [x], [grad, ca.jacobian(grad, x)], ["x"], ["l_T_x", "l_T_xx"])
        # OptimalControlProblem is an unhashable dataclass, so the cache lives on the instance.
        setattr(problem, _TERMINAL_ATTR, fn)
    return fn


def value_gradient(
    problem: OptimalControlProblem,
    states: np.ndarray,
    controls: np.ndarray,
    regularization: float = 1e-9,
) -> np.ndarray:
    """V_x(t) for t = 0…H along (states (H+1, n), controls (H, m)) -> array (H+1, n).

    ``regularization`` is added to the diagonal of Q_uu, which may be near singular where the cost is
    flat in u; it does not change V_x at a converged solution, where Q_u vanishes.
    """
    states = np.asarray(states, dtype=float)
    controls = np.asarray(controls, dtype=float)
    n, m = problem.n, problem.m
    horizon = controls.shape[0]
    if states.shape != (horizon + 1, n) or controls.shape != (horizon, m):
        raise ValueError(
            f"value_gradient needs states ({horizon + 1}, {n}) and controls ({horizon}, {m}), "
            f"got {states.shape} and {controls.shape}"
        )
    v_x = np.empty((horizon + 1, n))
    grad_t, hess_t = terminal_derivatives(problem)(states[-1])
    v_x[horizon] = np.asarray(grad_t).reshape(n)
    v_xx = np.asarray(hess_t)
    if horizon == 0:
        return v_x
    out = problem.mapped("running_derivatives", horizon)(states[:-1].T, controls.T)
    a = mapped_blocks(out[0], n, horizon, n)
    b = mapped_blocks(out[1], n, horizon, m)
    l_x = np.asarray(out[2]).T
    l_u = np.asarray(out[3]).T
    l_xx = mapped_blocks(out[4], n, horizon, n)
    l_uu = mapped_blocks(out[5], m, horizon, m)
    l_xu = mapped_blocks(out[6], n, horizon, m)
    reg = regularization * np.eye(m)
    for t in range(horizon - 1, -1, -1):
        at, bt, vx_next = a[t], b[t], v_x[t + 1]
        vxx_a = v_xx @ at
        vxx_b = v_xx @ bt
        q_x = l_x[t] + at.T @ vx_next
        q_u = l_u[t] + bt.T @ vx_next
        q_xx = l_xx[t] + at.T @ vxx_a
        q_uu = l_uu[t] + bt.T @ vxx_b + reg
        q_xu = l_xu[t] + at.T @ vxx_b
        rhs = np.column_stack([q_u, q_xu.T])  # Q_uu⁻¹ [Q_u, Q_ux] in one factorization
        try:
            gains = np.linalg.solve(q_uu, rhs)
        except np.linalg.LinAlgError:
            gains = np.linalg.lstsq(q_uu, rhs, rcond=None)[0]
        v_x[t] = q_x - q_xu @ gains[:, 0]
        v_xx = q_xx - q_xu @ gains[:, 1:]
        v_xx = 0.5 * (v_xx + v_xx.T)  # keep the recursion symmetric against round-off
    return v_x
