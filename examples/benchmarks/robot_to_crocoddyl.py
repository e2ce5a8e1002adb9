"""crocoddyl's SolverBoxFDDP on a cacto robot problem; run by robot_to.py in crocoddyl's own venv.

Reads one JSON request (a file named by the only argument) and prints one JSON line of results.
It imports neither cacto nor adam: the dynamics are pinocchio's, built from the same URDF, and the
cost is cacto's own, the CasADi functions robot_to.py serialized (running l(x, u) and terminal
l_T(x) with their exact first and second derivatives), called from a custom action model.

One node of the action model is cacto's semi-implicit Euler step of the robot,
    v⁺ = v + dt·a(q, v, τ),   q⁺ = q + dt·v⁺,   a = ABA(q, v, τ − D·v),
with cost l(x, u) (not l·dt: cacto's running cost is per node), the torque limits as box bounds.
The request carries: urdf, joints, gravity, damping, dt, horizon, u_max, max_iter, th_stop,
states, running, terminal (paths of the serialized functions).
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import casadi as ca
import crocoddyl
import numpy as np
import pinocchio as pin


class RobotNode(crocoddyl.ActionModelAbstract):
    """One semi-implicit Euler step of the robot with cacto's cost (running) or l_T (terminal)."""

    def __init__(self, request: dict[str, Any], cost: ca.Function, terminal: bool) -> None:
        model = pin.buildModelFromUrdf(request["urdf"])
        names = list(model.names)[1:]
        if names != list(request["joints"]) or model.nq != model.nv:
            raise SystemExit(f"pinocchio's joints {names} (nq {model.nq}) are not {request['joints']}")
        model.gravity.linear = np.asarray(request["gravity"], dtype=float)
        self.n = model.nv
        crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(2 * self.n), self.n, 1)
        self.model, self.data = model, model.createData()
        self.dt = float(request["dt"])
        self.damping = np.asarray(request["damping"], dtype=float)
        self.cost, self.terminal = cost, terminal
        self.seconds = 0.0  # spent in calc and calcDiff (Python, pinocchio and CasADi calls)
        if not terminal:
            u_max = np.asarray(request["u_max"], dtype=float)
            self.u_lb, self.u_ub = -u_max, u_max

    def calc(self, data: Any, x: np.ndarray, u: np.ndarray | None = None) -> None:
        started = time.perf_counter()
        self._calc(data, x, u)
        self.seconds += time.perf_counter() - started

    def calcDiff(self, data: Any, x: np.ndarray, u: np.ndarray | None = None) -> None:
        started = time.perf_counter()
        self._calc_diff(data, x, u)
        self.seconds += time.perf_counter() - started

    def _calc(self, data: Any, x: np.ndarray, u: np.ndarray | None) -> None:
        n, dt = self.n, self.dt
        q, v = x[:n], x[n:]
        if self.terminal or u is None:
            data.xnext = np.array(x)
            data.cost = float(self.cost(x)[0])
            return
        a = pin.aba(self.model, self.data, q, v, u - self.damping * v)
        v_next = v + dt * a
        data.xnext = np.concatenate([q + dt * v_next, v_next])
        data.cost = float(self.cost(x, u)[0])

    def _calc_diff(self, data: Any, x: np.ndarray, u: np.ndarray | None) -> None:
        n, dt = self.n, self.dt
        if self.terminal or u is None:
            _, l_x, l_xx = self.cost(x)
            data.Lx = np.asarray(l_x).reshape(-1)
            data.Lxx = np.asarray(l_xx)
            return
        q, v = x[:n], x[n:]
        a_q, a_v, a_tau = pin.computeABADerivatives(self.model, self.data, q, v, u - self.damping * v)
        a_tau = np.triu(a_tau) + np.triu(a_tau, 1).T  # pinocchio fills M⁻¹'s upper triangle only
        a_v = a_v - a_tau * self.damping[None, :]
        eye = np.eye(n)
        dv_dx = np.hstack([dt * a_q, eye + dt * a_v])  # ∂v⁺/∂[q, v]
        dq_dx = np.hstack([eye, np.zeros((n, n))]) + dt * dv_dx
        data.Fx = np.vstack([dq_dx, dv_dx])
        data.Fu = np.vstack([dt * dt * a_tau, dt * a_tau])
        _, l_x, l_u, l_xx, l_uu, l_xu = self.cost(x, u)
        data.Lx = np.asarray(l_x).reshape(-1)
        data.Lu = np.asarray(l_u).reshape(-1)
        data.Lxx = np.asarray(l_xx)
        data.Luu = np.asarray(l_uu)
        data.Lxu = np.asarray(l_xu)


def solve_all(request: dict[str, Any]) -> list[dict[str, Any]]:
    """BoxFDDP from every requested initial state, naive warm start (x0 everywhere, zero torques)."""
    running = RobotNode(request, ca.Function.load(request["running"]), terminal=False)
    terminal = RobotNode(request, ca.Function.load(request["terminal"]), terminal=True)
    horizon, n = int(request["horizon"]), running.n
    results = []
    for x0 in request["states"]:
        x0 = np.asarray(x0, dtype=float)
        problem = crocoddyl.ShootingProblem(x0, [running] * horizon, terminal)
        solver = crocoddyl.SolverBoxFDDP(problem)
        solver.th_stop = float(request["th_stop"])
        xs = [x0.copy() for _ in range(horizon + 1)]
        us = [np.zeros(n) for _ in range(horizon)]
        running.seconds = terminal.seconds = 0.0
        started = time.perf_counter()
        converged = solver.solve(xs, us, int(request["max_iter"]), False)
        seconds = time.perf_counter() - started
        results.append(
            {
                "seconds": seconds,
                "model_seconds": running.seconds + terminal.seconds,
                "iterations": int(solver.iter),
                "converged": bool(converged),
                "cost": float(solver.cost),
                "states": np.asarray(solver.xs).tolist(),
                "controls": np.asarray(solver.us).tolist(),
            }
        )
    return results


def main() -> None:
    with open(sys.argv[1], encoding="utf-8") as handle:
        request = json.load(handle)
    versions = {"crocoddyl": crocoddyl.__version__, "pinocchio": pin.__version__}
    print(json.dumps({"versions": versions, "results": solve_all(request)}))


if __name__ == "__main__":
    main()
