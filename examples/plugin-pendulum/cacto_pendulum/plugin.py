"""The cacto plugin module: a damped pendulum system and a cost that brings the pole tip to a target.

cacto finds this module through the entry point in ``pyproject.toml``::

    [project.entry-points.cacto]
    pendulum = "cacto_pendulum.plugin"

and calls the two hooks below. Each returns plugin descriptions: a name, the options as a schema
(a dataclass: type, default, rule and help of each; cacto checks a configuration against it and
``build`` receives an instance) and a ``build`` function. The system's build gives its dynamics only;
the task (time step, horizon, integrator, sampling box, torque limit …) is cacto's ``task:``
section, with the defaults the plugin suggests in ``task_defaults``. ``tests/test_contract.py`` runs cacto's
contract test (``cacto_cli.testing``) on both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

import cacto_cli
from cacto_cli.contracts import Cost, CostPlugin, Dynamics, Marker, Region, System, SystemPlugin
from cacto_cli.plugin_options import as_options, option
from cacto_cli.settings import NON_NEGATIVE, POSITIVE, Rule

AT_LEAST_TWO = Rule(">= 2", lambda v: v >= 2, "≥ 2")

# --- the system ------------------------------------------------------------------------------------


# --8<-- [start:options]
@dataclass(frozen=True)
class PendulumOptions:
    """The ``system:`` options of ``pendulum``: cacto checks each against its type and rule."""

    mass: float = option(1.0, "pole mass m (kg)", POSITIVE)
    length: float = option(1.0, "pole length l (m)", POSITIVE)
    gravity: float = option(9.81, "gravity g (m/s²)")
    damping: float = option(0.1, "viscous damping b at the pivot", NON_NEGATIVE)


# --8<-- [end:options]

# What the pendulum suggests for the task: cacto owns these keys (``task:`` in a configuration),
# so a user changes the time step, the horizon, the integrator or the torque limit there.
# --8<-- [start:task]
PENDULUM_TASK = {
    "dt": 0.05,
    "horizon": 100,
    "integrator": "semi_implicit_euler",
    "sampling_low": [-math.pi, -6.0],
    "sampling_high": [math.pi, 6.0],
    "control_max": [5.0],
}
# --8<-- [end:task]


# --8<-- [start:dynamics]
def build_pendulum(options: PendulumOptions) -> Dynamics:
    """Damped pendulum, θ = 0 hanging down, torque at the pivot, as continuous dynamics.

    θ̈ = (τ − b·ω − m·g·l·sin θ) / (m·l²); the state [θ, ω] is second order (θ̇ = ω), so the task's
    ``semi_implicit_euler`` steps ω⁺ = ω + dt·θ̈, then θ⁺ = θ + dt·ω⁺.
    """
    options = as_options(PendulumOptions, options)  # also when called with a dict
    mass, length = options.mass, options.length
    gravity, damping = options.gravity, options.damping

    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    theta, omega = x[0], x[1]
    inertia = mass * length**2
    acceleration = (u[0] - damping * omega - mass * gravity * length * ca.sin(theta)) / inertia
    continuous = ca.Function("f", [x, u], [ca.vertcat(omega, acceleration)], ["x", "u"], ["x_dot"])
    # End-effector: the pole tip in the vertical plane (hanging down is (0, -l)).
    tip = ca.vertcat(length * ca.sin(theta), -length * ca.cos(theta))
    end_effector = ca.Function("p", [x], [tip], ["x"], ["p"])

    # Evaluation grid: 13 × 9 = 117 initial states around the bottom, where the torque limit forces
    # the pole to be pumped up in several swings (naive TO tends to stop in a local minimum).
    regions = {"hard": Region("hard", ("theta", "omega"), (-3.0, -2.0), (3.0, 2.0), 0.5)}
    evaluation = np.array([[0.0, 0.0], [0.3, 0.0], [-0.3, 0.0], [math.pi / 2, 0.0], [0.0, 3.0]])
    return Dynamics(
        state_names=("theta", "omega"),
        control_names=("tau",),
        continuous=continuous,
        second_order=True,
        end_effector=end_effector,
        regions=regions,
        evaluation_states=evaluation,
        angle_states=("theta",),  # the networks see (sin θ, cos θ): V and π are 2π-periodic in θ
    )


# --8<-- [end:dynamics]


# --8<-- [start:system-plugin]
PENDULUM = SystemPlugin(
    name="pendulum",
    description="damped pendulum (theta, omega), pivot torque, continuous dynamics",
    options=PendulumOptions,
    build=build_pendulum,
    state_names=("theta", "omega"),
    control_names=("tau",),
    task_defaults=PENDULUM_TASK,
)
# --8<-- [end:system-plugin]


# --- the cost --------------------------------------------------------------------------------------


# --8<-- [start:cost]
@dataclass(frozen=True)
class TipTargetOptions:
    """The ``cost:`` options of ``tip_target``."""

    goal: tuple[float, float] = option((0.0, 1.0), "target point p_g of the end effector")
    w_p: float = option(1.0, "weight of the squared distance to the target")
    w_u: float = option(0.01, "weight of the normalized control effort")
    w_T: float = option(10.0, "weight of the terminal distance")
    scale: float = option(1.0, "factor on the whole cost", POSITIVE)


def build_tip_target(system: System, options: TipTargetOptions) -> Cost:
    """Bring the end-effector p(x) to a target point with little effort.

    l(x, u) = s·(w_p‖p(x) − p_g‖² + Σ_j [w_u (u_j/u_max,j)² + (u_j/u_max,j)^10])
    l_T(x) = s·w_T‖p(x) − p_g‖²

    Written against the contract only (end_effector and control_max), so it works for any system.
    """
    options = as_options(TipTargetOptions, options)
    goal = np.asarray(options.goal, dtype=float)
    w_p, w_u, w_t, scale = options.w_p, options.w_u, options.w_T, options.scale
    x = ca.SX.sym("x", system.n)
    u = ca.SX.sym("u", system.m)
    distance2 = ca.sumsqr(system.end_effector(x) - ca.DM(goal))
    ratio = u / ca.DM(np.asarray(system.control_max, dtype=float))
    effort = w_u * ca.sumsqr(ratio) + ca.sum1(ratio**10)
    running = ca.Function("l", [x, u], [scale * (w_p * distance2 + effort)], ["x", "u"], ["l"])
    terminal = ca.Function("l_T", [x], [scale * w_t * distance2], ["x"], ["l_T"])

    # What figures draw of the cost: the target, as a star.
    return Cost("tip_target", running, terminal, geometry=(Marker((float(goal[0]), float(goal[1]))),))


TIP_TARGET = CostPlugin(
    name="tip_target",
    description="end-effector to a target point, quadratic effort and a steep |u/u_max|^10 bound",
    options=TipTargetOptions,
    build=build_tip_target,
)
# --8<-- [end:cost]


# --- the hooks ------------------------------------------------------------------------------------


# --8<-- [start:hooks]
@cacto_cli.hookimpl
def cacto_register_systems() -> list[SystemPlugin]:
    """The systems of this plugin."""
    return [PENDULUM]


@cacto_cli.hookimpl
def cacto_register_costs() -> list[CostPlugin]:
    """The costs of this plugin."""
    return [TIP_TARGET]


# --8<-- [end:hooks]
