"""``to.hessian``: the Gauss–Newton and limited-memory Hessians reach the exact Hessian's optimum,
and the value gradient of their solutions still equals finite differences of the optimal cost."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.config import load_config
from cacto_cli.errors import ConfigError
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.to.engine import TrajectoryOptimizer
from cacto_cli.to.value_gradient import value_gradient

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
HORIZON = 30
TIGHT = {"solver": "ipopt", "tol": 1e-10, "acceptable_tol": 1e-10, "max_iter": 3000}
STARTS = {"double_integrator": [6.0, -3.0, 0.5, 1.0], "dubins": [4.0, -6.0, 2.0, 1.0, 0.5]}


def _optimizer(
    name: str, hessian: str, tight: bool = True
) -> tuple[OptimalControlProblem, TrajectoryOptimizer]:
    loaded = load_config(PLUGINS / f"{name}.yaml", [f"task.horizon={HORIZON}"])
    problem = OptimalControlProblem(loaded.system, loaded.cost)
    tolerances = TIGHT if tight else {"solver": "ipopt"}
    return problem, TrajectoryOptimizer(problem, {**loaded.data["to"], **tolerances, "hessian": hessian})


def test_on_linear_dynamics_gauss_newton_is_the_exact_hessian() -> None:
    # The DI's dynamics are linear: the dropped term λᵀ∇²f is zero, so IPOPT takes the same steps.
    x0 = np.array(STARTS["double_integrator"])
    _, exact = _optimizer("double_integrator", "exact")
    _, gauss_newton = _optimizer("double_integrator", "gauss-newton")
    a, b = exact.solve(x0, HORIZON), gauss_newton.solve(x0, HORIZON)
    assert a.success and b.success
    assert b.iterations == a.iterations
    np.testing.assert_allclose(b.states, a.states, atol=1e-9)
    assert b.total_cost == pytest.approx(a.total_cost, rel=1e-10)


# L-BFGS converges too slowly for tight tolerances: it is compared at the default ones.
@pytest.mark.parametrize(
    ("hessian", "tight", "rel"), [("gauss-newton", True, 1e-7), ("limited-memory", False, 1e-4)]
)
def test_approximate_hessians_reach_the_exact_optimum_on_the_car(
    hessian: str, tight: bool, rel: float
) -> None:
    x0 = np.array(STARTS["dubins"])
    _, exact = _optimizer("dubins", "exact", tight)
    _, approximate = _optimizer("dubins", hessian, tight)
    reference = exact.solve(x0, HORIZON)
    result = approximate.solve(x0, HORIZON)
    assert reference.success and result.success, result.status
    assert result.total_cost == pytest.approx(reference.total_cost, rel=rel)
    np.testing.assert_allclose(result.states, reference.states, atol=1e3 * rel)


def test_gauss_newton_value_gradient_equals_finite_differences() -> None:
    problem, optimizer = _optimizer("dubins", "gauss-newton")
    x0 = np.array(STARTS["dubins"])
    result = optimizer.solve(x0, HORIZON)
    assert result.success, result.status
    v_x = value_gradient(problem, result.states, result.controls)
    step, derivative = 1e-4, np.empty(problem.n)
    for i in range(problem.n):
        costs = []
        for sign in (1.0, -1.0):
            shifted = x0.copy()
            shifted[i] += sign * step
            r = optimizer.solve(shifted, HORIZON, result.states, result.controls)
            assert r.success, r.status
            costs.append(r.total_cost)
        derivative[i] = (costs[0] - costs[1]) / (2 * step)
    scale = float(np.abs(derivative).max())
    np.testing.assert_allclose(v_x[0], derivative, rtol=1e-3, atol=1e-3 * scale)


def test_fatrop_takes_only_the_exact_hessian() -> None:
    with pytest.raises(ConfigError, match=r"to\.hessian.*gauss-newton needs to\.solver: ipopt"):
        load_config(PLUGINS / "dubins.yaml", ["to.hessian=gauss-newton"])
    out = CliRunner().invoke(
        app,
        ["solve", str(PLUGINS / "dubins.yaml"), "--x0", "1,1,0,0,0", "--set", "to.hessian=limited-memory"],
    )
    assert out.exit_code == 2
    assert "to.hessian" in out.output and "Traceback" not in out.output
