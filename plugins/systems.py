"""Built-in systems: the 1-D toy, the 2-D single and double integrators, the Dubins car, the robots.

Each gives its dynamics as a discrete step x_next = f(x, u, dt) (the reference's schemes) and
suggests its task (time step, horizon, sampling box, control limits) in ``task_defaults``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli import hookimpl
from cacto_cli.contracts import (
    Drawing,
    Dynamics,
    PluginContractError,
    PluginOptionError,
    Region,
    SystemPlugin,
)
from cacto_cli.plugin_options import option
from cacto_cli.settings import POSITIVE
from cacto_plugins.robots import ROBOT_SYSTEMS

URDF_DIR = Path(__file__).parent / "urdf"
# The 1-D toy's suggested sampling box; its region "line" spans it.
SINGLE_INTEGRATOR_1D_BOX = (-5.0, 5.0)

# Evaluation initial states of `cacto evaluate` for the planar systems (positions; the rest zero).
PLANAR_EVALUATION_POSITIONS = [
    (2, 0), (10, 0), (10, -10), (10, 10), (-10, 10), (-10, -10), (12, 2), (12, -2), (15, 0),
]  # fmt: skip


def _planar_regions(sampled: Mapping[str, tuple[float, float]] | None = None) -> dict[str, Region]:
    sampled = dict(sampled or {})
    return {
        "hard": Region("hard", ("x", "y"), (0.0, -5.0), (15.0, 5.0), 1.0, sampled=sampled, seed=0),
        "full": Region("full", ("x", "y"), (-15.0, -15.0), (15.0, 15.0), 1.0, sampled=sampled, seed=0),
    }


def _planar_evaluation_states(n: int) -> np.ndarray:
    states = np.zeros((len(PLANAR_EVALUATION_POSITIONS), n))
    states[:, :2] = PLANAR_EVALUATION_POSITIONS
    return states


# The car as drawn: a body of this length and width around its (x, y), pointing along theta.
CAR_LENGTH, CAR_WIDTH = 1.6, 0.8


def _point_mass_points(x: np.ndarray) -> dict[str, tuple[float, float]]:
    return {"mass": (float(x[0]), float(x[1]))}


POINT_MASS_DRAWING = Drawing(points=_point_mass_points, trace="mass")


def _car_points(x: np.ndarray) -> dict[str, tuple[float, float]]:
    """The body's corners and its nose, from the position and the heading."""
    px, py, theta = float(x[0]), float(x[1]), float(x[2])
    forward = np.array([math.cos(theta), math.sin(theta)])
    left = np.array([-forward[1], forward[0]])
    half_l, half_w = CAR_LENGTH / 2, CAR_WIDTH / 2
    centre = np.array([px, py])
    corners = {
        "rear_left": centre - half_l * forward + half_w * left,
        "front_left": centre + 0.6 * half_l * forward + half_w * left,
        "nose": centre + half_l * forward,
        "front_right": centre + 0.6 * half_l * forward - half_w * left,
        "rear_right": centre - half_l * forward - half_w * left,
    }
    points = {name: (float(p[0]), float(p[1])) for name, p in corners.items()}
    points["centre"] = (px, py)
    return points


CAR_DRAWING = Drawing(
    points=_car_points,
    links=(
        ("rear_left", "front_left"),
        ("front_left", "nose"),
        ("nose", "front_right"),
        ("front_right", "rear_right"),
        ("rear_right", "rear_left"),
    ),
    trace="centre",
)


def _step(x: ca.SX, u: ca.SX, dt: ca.SX, x_next: ca.SX) -> ca.Function:
    return ca.Function("f", [x, u, dt], [x_next], ["x", "u", "dt"], ["x_next"])


@dataclass(frozen=True)
class SingleIntegrator1DOptions:
    """The options of ``single_integrator_1d``."""

    mesh: float = option(0.25, "grid spacing of its `line` region (grid-eval --region line)", POSITIVE)


def build_single_integrator_1d(options: SingleIntegrator1DOptions) -> Dynamics:
    """x_{t+1} = x_t + dt·u on a line; the paper's toy problem."""
    x, u, dt = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("dt")
    end_effector = ca.Function("p", [x], [ca.vertcat(x[0], 0)], ["x"], ["p"])
    lo, hi = SINGLE_INTEGRATOR_1D_BOX
    regions = {"line": Region("line", ("x",), (lo,), (hi,), float(options.mesh))}
    return Dynamics(
        state_names=("x",),
        control_names=("u",),
        discrete=_step(x, u, dt, x + dt * u),
        end_effector=end_effector,
        regions=regions,
        evaluation_states=np.linspace(lo, hi, 9).reshape(-1, 1),
    )


def build_single_integrator(options: Mapping[str, Any]) -> Dynamics:
    """Planar single integrator: the position moves with the commanded velocity."""
    x, u, dt = ca.SX.sym("x", 2), ca.SX.sym("u", 2), ca.SX.sym("dt")
    end_effector = ca.Function("p", [x], [x[0:2]], ["x"], ["p"])
    return Dynamics(
        state_names=("x", "y"),
        control_names=("vx", "vy"),
        discrete=_step(x, u, dt, x + dt * u),
        end_effector=end_effector,
        regions=_planar_regions(),
        evaluation_states=_planar_evaluation_states(2),
        drawing=POINT_MASS_DRAWING,
    )


def point_mass_acceleration_model(urdf: Path) -> tuple[np.ndarray, np.ndarray]:
    """Mass matrix M and bias b of a prismatic URDF so that ABA(q, v, tau) = M⁻¹(tau − b).

    The PyPI Pinocchio wheel has no CasADi bindings, so the CasADi dynamics are built from the
    Pinocchio model itself. For a chain of prismatic joints orthogonal to gravity M and b are
    constant; that is verified here against ABA at random states and refused otherwise.
    """
    import pinocchio as pin

    # Checked here: Pinocchio prints its own line about a missing file before raising.
    if not urdf.is_file():
        raise PluginOptionError("urdf", f"{urdf}: file not found")
    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except Exception as exc:  # Pinocchio raises plain exceptions for unreadable files
        raise PluginOptionError("urdf", f"cannot load {urdf}: {exc}") from exc
    if model.nq != 2 or model.nv != 2:
        raise PluginOptionError("urdf", f"{urdf} must have 2 degrees of freedom, has {model.nv}")
    data = model.createData()
    q0 = np.zeros(model.nq)
    mass_matrix = pin.crba(model, data, q0).copy()
    mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
    bias = pin.rnea(model, data, q0, np.zeros(model.nv), np.zeros(model.nv)).copy()
    rng = np.random.default_rng(0)
    for _ in range(8):
        q, v, tau = rng.uniform(-10, 10, 2), rng.uniform(-5, 5, 2), rng.uniform(-2, 2, 2)
        expected = pin.aba(model, data, q, v, tau)
        affine = np.linalg.solve(mass_matrix, tau - bias)
        if not np.allclose(expected, affine, rtol=0, atol=1e-12):
            raise PluginContractError(f"{urdf}: dynamics depend on the state (not a planar point mass)")
    return mass_matrix, bias


@dataclass(frozen=True)
class DoubleIntegratorOptions:
    """The options of ``double_integrator``."""

    urdf: str = option(
        "",
        "URDF of a planar point mass (two prismatic joints, x and y); empty: the shipped "
        "urdf/point_mass.urdf",
    )


def build_double_integrator(options: DoubleIntegratorOptions) -> Dynamics:
    """Planar point mass from the URDF, explicit Euler: q+ = q + dt·v, v+ = v + dt·a."""
    urdf = Path(options.urdf) if options.urdf else URDF_DIR / "point_mass.urdf"
    mass_matrix, bias = point_mass_acceleration_model(urdf)
    x, u, dt = ca.SX.sym("x", 4), ca.SX.sym("u", 2), ca.SX.sym("dt")
    q, v = x[0:2], x[2:4]
    acceleration = ca.mtimes(ca.DM(np.linalg.inv(mass_matrix)), u - ca.DM(bias))
    end_effector = ca.Function("p", [x], [x[0:2]], ["x"], ["p"])
    return Dynamics(
        state_names=("x", "y", "vx", "vy"),
        control_names=("ax", "ay"),
        discrete=_step(x, u, dt, ca.vertcat(q + dt * v, v + dt * acceleration)),
        end_effector=end_effector,
        regions=_planar_regions(),
        evaluation_states=_planar_evaluation_states(4),
        drawing=POINT_MASS_DRAWING,
    )


def build_dubins(options: Mapping[str, Any]) -> Dynamics:
    """The paper's car: heading rate and jerk as controls, second-order position update."""
    x, u, dt = ca.SX.sym("x", 5), ca.SX.sym("u", 2), ca.SX.sym("dt")
    px, py, theta, v, a = x[0], x[1], x[2], x[3], x[4]
    omega, jerk = u[0], u[1]
    x_next = ca.vertcat(
        px + dt * v * ca.cos(theta) + 0.5 * dt**2 * a * ca.cos(theta),
        py + dt * v * ca.sin(theta) + 0.5 * dt**2 * a * ca.sin(theta),
        theta + dt * omega,
        v + dt * a,
        a + dt * jerk,
    )
    end_effector = ca.Function("p", [x], [x[0:2]], ["x"], ["p"])
    return Dynamics(
        state_names=("x", "y", "theta", "v", "a"),
        control_names=("omega", "jerk"),
        discrete=_step(x, u, dt, x_next),
        end_effector=end_effector,
        regions=_planar_regions({"theta": (-math.pi, math.pi)}),
        evaluation_states=_planar_evaluation_states(5),
        angle_states=("theta",),
        drawing=CAR_DRAWING,
    )


SINGLE_INTEGRATOR_1D = SystemPlugin(
    name="single_integrator_1d",
    description="1-D single integrator x+ = x + dt·u (the paper's toy problem)",
    options=SingleIntegrator1DOptions,
    task_defaults={
        "dt": 0.05,
        "horizon": 100,
        "sampling_low": [SINGLE_INTEGRATOR_1D_BOX[0]],
        "sampling_high": [SINGLE_INTEGRATOR_1D_BOX[1]],
        "control_max": [5.0],
    },
    build=build_single_integrator_1d,
    state_names=("x",),
    control_names=("u",),
)

SINGLE_INTEGRATOR = SystemPlugin(
    name="single_integrator",
    description="planar single integrator p+ = p + dt·u",
    options={},
    task_defaults={
        "dt": 0.05,
        "horizon": 200,
        "sampling_low": [-15.0, -15.0],
        "sampling_high": [15.0, 15.0],
        "control_max": [5.0, 5.0],
    },
    build=build_single_integrator,
    state_names=("x", "y"),
    control_names=("vx", "vy"),
)

DOUBLE_INTEGRATOR = SystemPlugin(
    name="double_integrator",
    description="planar point mass from urdf/point_mass.urdf via Pinocchio, explicit Euler",
    options=DoubleIntegratorOptions,
    task_defaults={
        "dt": 0.05,
        "horizon": 200,
        "sampling_low": [-15.0, -15.0, -6.0, -6.0],
        "sampling_high": [15.0, 15.0, 6.0, 6.0],
        "control_max": [2.0, 2.0],
    },
    build=build_double_integrator,
    state_names=("x", "y", "vx", "vy"),
    control_names=("ax", "ay"),
)

DUBINS = SystemPlugin(
    name="dubins",
    description="Dubins car with acceleration state; controls heading rate and jerk",
    options={},
    task_defaults={
        "dt": 0.05,
        "horizon": 500,
        "sampling_low": [-15.0, -15.0, -math.pi, -10.0, -3.0],
        "sampling_high": [15.0, 15.0, math.pi, 10.0, 3.0],
        "control_max": [2.0, 1.0],
    },
    build=build_dubins,
    state_names=("x", "y", "theta", "v", "a"),
    control_names=("omega", "jerk"),
)


@hookimpl
def cacto_register_systems() -> list[SystemPlugin]:
    """The built-in systems: four analytic ones and the URDF robots (``cacto_plugins.robots``)."""
    return [SINGLE_INTEGRATOR_1D, SINGLE_INTEGRATOR, DOUBLE_INTEGRATOR, DUBINS, *ROBOT_SYSTEMS]
