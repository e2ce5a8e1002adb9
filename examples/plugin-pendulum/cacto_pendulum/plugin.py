"""The cacto plugin module: a damped pendulum system and a cost that brings the pole tip to a target.

cacto finds this module through the entry point in ``pyproject.toml``::

    [project.entry-points.cacto]
    pendulum = "cacto_pendulum.plugin"

and calls the two hooks below. Each returns plugin descriptions: a name, the options with their
defaults (which also fix each option's type for the YAML loader) and a ``build`` function.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

import cacto_cli
from cacto_cli.contracts import Cost, CostPlugin, PluginOptionError, Region, System, SystemPlugin

# --- the system ------------------------------------------------------------------------------------


def _positive(options: Mapping[str, Any], key: str) -> float:
    value = float(options[key])
    if not value > 0:
        raise PluginOptionError(key, f"must be > 0, got {value}")
    return value


def _vector(options: Mapping[str, Any], key: str, size: int) -> np.ndarray:
    value = np.asarray(options[key], dtype=float)
    if value.shape != (size,):
        raise PluginOptionError(key, f"must be a list of {size} numbers, got {options[key]!r}")
    return value


def build_pendulum(options: Mapping[str, Any]) -> System:
    """Damped pendulum, θ = 0 hanging down, torque at the pivot; semi-implicit Euler.

    θ̈ = (τ − b·ω − m·g·l·sin θ) / (m·l²);  ω⁺ = ω + dt·θ̈;  θ⁺ = θ + dt·ω⁺.
    """
    dt = _positive(options, "dt")
    mass = _positive(options, "mass")
    length = _positive(options, "length")
    gravity = float(options["gravity"])
    damping = float(options["damping"])
    if damping < 0:
        raise PluginOptionError("damping", f"must be >= 0, got {damping}")
    horizon = options["horizon"]
    if not isinstance(horizon, int) or horizon < 2:
        raise PluginOptionError("horizon", f"must be an integer >= 2, got {horizon!r}")
    low = _vector(options, "sampling_low", 2)
    high = _vector(options, "sampling_high", 2)
    if np.any(low >= high):
        raise PluginOptionError("sampling_high", "must be greater than sampling_low in every component")
    control_max = _vector(options, "control_max", 1)
    if control_max[0] <= 0:
        raise PluginOptionError("control_max", "must be positive")

    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    theta, omega = x[0], x[1]
    inertia = mass * length**2
    acceleration = (u[0] - damping * omega - mass * gravity * length * ca.sin(theta)) / inertia
    omega_next = omega + dt * acceleration
    theta_next = theta + dt * omega_next
    dynamics = ca.Function("f", [x, u], [ca.vertcat(theta_next, omega_next)], ["x", "u"], ["x_next"])
    # End-effector: the pole tip in the vertical plane (hanging down is (0, -l)).
    tip = ca.vertcat(length * ca.sin(theta), -length * ca.cos(theta))
    end_effector = ca.Function("p", [x], [tip], ["x"], ["p"])

    # Evaluation grid: 13 × 9 = 117 initial states around the bottom, where the torque limit forces
    # the pole to be pumped up in several swings (naive TO tends to stop in a local minimum).
    regions = {"hard": Region("hard", ("theta", "omega"), (-3.0, -2.0), (3.0, 2.0), 0.5)}
    evaluation = np.array([[0.0, 0.0], [0.3, 0.0], [-0.3, 0.0], [math.pi / 2, 0.0], [0.0, 3.0]])
    return System(
        name="pendulum",
        state_names=("theta", "omega"),
        control_names=("tau",),
        dt=dt,
        horizon=horizon,
        dynamics=dynamics,
        end_effector=end_effector,
        sampling_low=low,
        sampling_high=high,
        state_scale=np.maximum(np.abs(low), np.abs(high)),
        control_max=control_max,
        regions=regions,
        evaluation_states=evaluation,
        angle_states=("theta",),  # the networks see (sin θ, cos θ): V and π are 2π-periodic in θ
    )


PENDULUM = SystemPlugin(
    name="pendulum",
    description="damped pendulum (theta, omega), pivot torque, semi-implicit Euler",
    options={
        "dt": 0.05,
        "horizon": 100,
        "mass": 1.0,
        "length": 1.0,
        "gravity": 9.81,
        "damping": 0.1,
        "sampling_low": [-math.pi, -6.0],
        "sampling_high": [math.pi, 6.0],
        "control_max": [5.0],
    },
    build=build_pendulum,
)


# --- the cost --------------------------------------------------------------------------------------


def build_tip_target(system: System, options: Mapping[str, Any]) -> Cost:
    """Bring the end-effector p(x) to a target point with little effort.

    l(x, u) = s·(w_p‖p(x) − p_g‖² + Σ_j [w_u (u_j/u_max,j)² + (u_j/u_max,j)^10])
    l_T(x) = s·w_T‖p(x) − p_g‖²

    Written against the contract only (end_effector and control_max), so it works for any system.
    """
    goal = np.asarray(options["goal"], dtype=float)
    if goal.shape != (2,):
        raise PluginOptionError("goal", f"must be a list of two numbers, got {options['goal']!r}")
    w_p, w_u, w_t, scale = (float(options[k]) for k in ("w_p", "w_u", "w_T", "scale"))
    x = ca.SX.sym("x", system.n)
    u = ca.SX.sym("u", system.m)
    distance2 = ca.sumsqr(system.end_effector(x) - ca.DM(goal))
    ratio = u / ca.DM(np.asarray(system.control_max, dtype=float))
    effort = w_u * ca.sumsqr(ratio) + ca.sum1(ratio**10)
    running = ca.Function("l", [x, u], [scale * (w_p * distance2 + effort)], ["x", "u"], ["l"])
    terminal = ca.Function("l_T", [x], [scale * w_t * distance2], ["x"], ["l_T"])

    def draw(ax: Any) -> None:
        ax.plot([goal[0]], [goal[1]], marker="*", color="gold", markersize=14, markeredgecolor="black")

    return Cost("tip_target", running, terminal, draw=draw)


TIP_TARGET = CostPlugin(
    name="tip_target",
    description="end-effector to a target point, quadratic effort and a steep |u/u_max|^10 bound",
    options={"goal": [0.0, 1.0], "w_p": 1.0, "w_u": 0.01, "w_T": 10.0, "scale": 1.0},
    build=build_tip_target,
)


# --- the hooks ------------------------------------------------------------------------------------


@cacto_cli.hookimpl
def cacto_register_systems() -> list[SystemPlugin]:
    """The systems of this plugin."""
    return [PENDULUM]


@cacto_cli.hookimpl
def cacto_register_costs() -> list[CostPlugin]:
    """The costs of this plugin."""
    return [TIP_TARGET]
