"""Size and speed of the URDF forward dynamics: CasADi's ``solve`` (symbolic QR) vs the LDLᵀ solve.

For the 3-DOF arm and the UR5 (needs the robots extra), both variants of q̈ = M⁻¹(τ − h) are built
from the same adam-robotics M and h. Printed per robot and variant: SX instructions of q̈, of its
Jacobian and of the Hessian of λᵀq̈ (what TO's exact Hessian evaluates per stage), the median time
of one numeric call of q̈ and of the Jacobian (A/B interleaved, 7 rounds), and the largest
difference from Pinocchio's ``aba`` over 100 random states (same gravity).

    python examples/benchmarks/urdf_dynamics.py
"""

from __future__ import annotations

import math
import statistics
import time

import casadi as ca
import numpy as np
import pinocchio as pin

from cacto_plugins import robots
from cacto_plugins import urdf_dynamics as ud

GRAVITY = (0.0, 0.0, -9.81)


def variants(path, joints):
    kindyn = ud._kinematics(path, joints, GRAVITY)
    n = len(joints)
    q, v, tau = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("tau", n)
    mass = kindyn.mass_matrix(ca.SX.eye(4), q)[6:, 6:]
    rhs = tau - kindyn.bias_force(ca.SX.eye(4), q, ca.SX.zeros(6), v)[6:]
    out = {}
    for label, acceleration in (
        ("ca.solve", ca.solve(mass, rhs)),
        ("LDLᵀ", ud.solve_symmetric_positive_definite(mass, rhs)),
    ):
        z, lam = ca.vertcat(q, v, tau), ca.SX.sym("lambda", n)
        out[label] = (
            ca.Function("a", [q, v, tau], [acceleration]),
            ca.Function("J", [q, v, tau], [ca.jacobian(acceleration, z)]),
            ca.Function("H", [q, v, tau, lam], [ca.hessian(ca.dot(lam, acceleration), z)[0]]),
        )
    return out


def per_call_us(function: ca.Function, args: list[np.ndarray], calls: int = 500) -> float:
    started = time.perf_counter()
    for _ in range(calls):
        function(*args)
    return (time.perf_counter() - started) / calls * 1e6


def aba_error(function: ca.Function, path, joints) -> float:
    model = pin.buildModelFromUrdf(str(path))
    model.gravity = pin.Motion(np.array(GRAVITY), np.zeros(3))
    data = model.createData()
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(100):
        q, v = rng.uniform(-math.pi, math.pi, model.nv), rng.uniform(-3, 3, model.nv)
        tau = rng.uniform(-100, 100, model.nv)
        ours = np.asarray(function(q, v, tau)).ravel()
        worst = max(worst, float(np.max(np.abs(ours - pin.aba(model, data, q, v, tau)))))
    return worst


def main() -> None:
    for plugin in (robots.MANIPULATOR_3DOF, robots.UR5):
        path = ud.resolve_urdf(plugin.options["urdf"])
        joints = tuple(ud.select_joints(ud.read_urdf(path), []))
        built = variants(path, joints)
        n = len(joints)
        args = [np.full(n, 0.3), np.full(n, -0.2), np.full(n, 1.0)]
        times: dict[str, list[tuple[float, float]]] = {label: [] for label in built}
        for _ in range(7):
            for label, (a, jac, _) in built.items():
                times[label].append((per_call_us(a, args), per_call_us(jac, args)))
        print(f"{plugin.name} ({n} joints)")
        for label, (a, jac, hess) in built.items():
            call = statistics.median(t[0] for t in times[label])
            jac_call = statistics.median(t[1] for t in times[label])
            print(
                f"  {label:9s} instructions: q̈ {a.n_instructions():6d}, Jacobian {jac.n_instructions():6d}, "
                f"Hessian {hess.n_instructions():6d} | call {call:6.1f} µs, Jacobian {jac_call:6.1f} µs | "
                f"max |q̈ − pin.aba| {aba_error(a, path, joints):.1e}"
            )


if __name__ == "__main__":
    main()
