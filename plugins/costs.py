"""Built-in costs: the paper's reach-avoid task and the 1-D three-minima toy cost."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli import hookimpl
from cacto_cli.contracts import Cost, CostPlugin, CostTerm, Ellipse, Marker, PluginOptionError, System
from cacto_cli.cost_terms import control_limit_penalty
from cacto_cli.plugin_options import as_options, option
from cacto_cli.settings import NON_NEGATIVE, POSITIVE


def softplus(z: Any, alpha: float) -> Any:
    """log(1 + e^{αz})/α, written so that large αz does not overflow."""
    az = alpha * z
    return (ca.fmax(az, 0) + ca.log1p(ca.exp(-ca.fabs(az)))) / alpha


def control_effort(u: Any, control_max: np.ndarray, w_u: float) -> Any:
    """w_u·Σ(u_j² + w_b·(u_j/u_max,j)^10) with w_b = 1/w_u: effort plus a steep bound penalty."""
    w_b = 1.0 / w_u
    total = 0
    for j in range(u.shape[0]):
        total = total + u[j] ** 2 + w_b * (u[j] / float(control_max[j])) ** 10
    return w_u * total


@dataclass(frozen=True)
class Obstacle:
    """An ellipse obstacle: its centre and its full axes along x (a) and y (b)."""

    center: tuple[float, float] = option(help="centre (x, y)")
    a: float = option(help="full axis along x", rule=POSITIVE)
    b: float = option(help="full axis along y", rule=POSITIVE)


@dataclass(frozen=True)
class ReachAvoidOptions:
    """The options of ``reach_avoid`` (the paper's l(x, u) with its weights)."""

    goal: tuple[float, float] = option((-7.0, 0.0), "goal p_g of the end effector")
    obstacles: list[Obstacle] = option(
        [Obstacle((-2.0, 0.0), 6.0, 10.0), Obstacle((3.0, 4.0), 12.0, 4.0), Obstacle((3.0, -4.0), 12.0, 4.0)],
        "ellipse obstacles, each {center: [x, y], a: full axis along x, b: full axis along y}",
    )
    w_d: float = option(100.0, "weight of the squared distance to the goal", NON_NEGATIVE)
    w_p: float = option(5e5, "depth of the valley around the goal", NON_NEGATIVE)
    w_ob: float = option(5e6, "weight of each obstacle", NON_NEGATIVE)
    w_u: float = option(10.0, "weight of the control effort; the bound penalty has weight 1/w_u", POSITIVE)
    alpha: float = option(50.0, "softplus sharpness of the obstacles", POSITIVE)
    alpha2: float = option(5.0, "softplus sharpness of the valley", POSITIVE)
    c: float = option(0.1, "smoothing of the valley", POSITIVE)
    c_prime: float = option(0.1, "offset of the valley")
    scale: float = option(1e-5, "factor on the whole cost", POSITIVE)


def _state_function(system: System, of_position: Callable[[Any], Any]) -> ca.Function:
    """(x, u) → of_position(p(x)), a running term of the end effector's position p."""
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    return ca.Function("term", [x, u], [of_position(system.end_effector(x))])


def _terminal_function(system: System, of_position: Callable[[Any], Any]) -> ca.Function:
    """x → of_position(p(x)), the same term at the end of the horizon."""
    x = ca.SX.sym("x", system.n)
    return ca.Function("term_T", [x], [of_position(system.end_effector(x))])


def _effort(system: System) -> ca.Function:
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    return ca.Function("control_effort", [x, u], [ca.sumsqr(u)])


def reach_avoid_terms(system: System, options: ReachAvoidOptions) -> tuple[CostTerm, ...]:
    """The terms of ``reach_avoid`` with their weights (the cost is their weighted sum; its
    running and terminal functions are written as one expression, which these only decompose)."""
    gx, gy, c, c_prime = options.goal[0], options.goal[1], options.c, options.c_prime

    def distance(px: Any, py: Any) -> Any:
        return (px - gx) ** 2 + (py - gy) ** 2

    def valley(px: Any, py: Any) -> Any:
        dx, dy = px - gx, py - gy
        valley_arg = ca.sqrt(dx**2 + c) - c_prime + ca.sqrt(dy**2 + c) - c_prime - 2 * np.sqrt(c)
        return -softplus(-valley_arg, options.alpha2)

    def obstacles(px: Any, py: Any) -> Any:
        total: Any = 0
        for o in options.obstacles:
            inside = (px - o.center[0]) ** 2 / (o.a / 2) ** 2 + (py - o.center[1]) ** 2 / (o.b / 2) ** 2 - 1
            total = total + softplus(-inside, options.alpha)
        return total

    scale = options.scale
    weighted = (
        ("goal_distance", options.w_d, distance),
        ("goal_valley", options.w_p, valley),
        ("obstacles", options.w_ob, obstacles),
    )
    terms = [
        CostTerm(
            name,
            scale * weight,
            _state_function(system, lambda p, fn=fn: fn(p[0], p[1])),
            _terminal_function(system, lambda p, fn=fn: fn(p[0], p[1])),
        )
        for name, weight, fn in weighted
    ]
    terms.append(CostTerm("control_effort", scale * options.w_u, _effort(system)))
    # w_u · w_b with w_b = 1/w_u: the framework's penalty with weight 1 (before the scale).
    terms.append(CostTerm("control_limit", scale, control_limit_penalty(system)))
    return tuple(terms)


def build_reach_avoid(system: System, options: ReachAvoidOptions) -> Cost:
    """Reach the goal p_g, avoid ellipse obstacles, limit control effort (paper eq. for l(x, u))."""
    options = as_options(ReachAvoidOptions, options)
    gx, gy = options.goal
    obstacles = [(o.center[0], o.center[1], o.a, o.b) for o in options.obstacles]
    w_d, w_p, w_ob, w_u = options.w_d, options.w_p, options.w_ob, options.w_u
    alpha, alpha2, c, c_prime, scale = (
        options.alpha,
        options.alpha2,
        options.c,
        options.c_prime,
        options.scale,
    )

    def position_cost(px: Any, py: Any) -> Any:
        dx, dy = px - gx, py - gy
        distance = w_d * (dx**2 + dy**2)
        valley_arg = ca.sqrt(dx**2 + c) - c_prime + ca.sqrt(dy**2 + c) - c_prime - 2 * np.sqrt(c)
        valley = -w_p * softplus(-valley_arg, alpha2)
        collision = 0
        for cx, cy, a, b in obstacles:
            inside = (px - cx) ** 2 / (a / 2) ** 2 + (py - cy) ** 2 / (b / 2) ** 2 - 1
            collision = collision + w_ob * softplus(-inside, alpha)
        return distance + valley + collision

    x = ca.SX.sym("x", system.n)
    u = ca.SX.sym("u", system.m)
    p = system.end_effector(x)
    state_cost = position_cost(p[0], p[1])
    running = ca.Function(
        "l",
        [x, u],
        [scale * (state_cost + control_effort(u, system.control_max, w_u))],
        ["x", "u"],
        ["l"],
    )
    terminal = ca.Function("l_T", [x], [scale * state_cost], ["x"], ["l_T"])
    px, py = ca.SX.sym("px"), ca.SX.sym("py")
    landscape_fn = ca.Function("landscape", [px, py], [scale * position_cost(px, py)])

    def landscape(px_grid: np.ndarray, py_grid: np.ndarray) -> np.ndarray:
        shape = np.shape(px_grid)
        flat = landscape_fn.map(int(np.size(px_grid)))
        values = flat(np.ravel(px_grid)[None, :], np.ravel(py_grid)[None, :])
        return np.asarray(values).reshape(shape)

    geometry = (*(Ellipse((cx, cy), a, b) for cx, cy, a, b in obstacles), Marker((gx, gy)))
    return Cost(
        "reach_avoid",
        running,
        terminal,
        landscape=landscape,
        terms=reach_avoid_terms(system, options),
        geometry=geometry,
    )


@dataclass(frozen=True)
class ThreeMinimaOptions:
    """The options of ``three_minima``."""

    centers: list[float] = option([-3.0, 0.0, 3.0], "centres of the Gaussian wells")
    depths: list[float] = option([1.0, 2.0, 3.0], "depth of each well (as many as centers)")
    width: float = option(0.7, "standard deviation of every well", POSITIVE)
    bowl: float = option(0.05, "curvature of the quadratic bowl", NON_NEGATIVE)
    w_u: float = option(0.1, "weight of the control effort; the bound penalty has weight 1/w_u", POSITIVE)
    scale: float = option(1.0, "factor on the whole cost", POSITIVE)


def build_three_minima(system: System, options: ThreeMinimaOptions) -> Cost:
    """1-D landscape with three Gaussian wells of different depth on a shallow bowl, plus effort."""
    options = as_options(ThreeMinimaOptions, options)
    centers, depths = options.centers, options.depths
    if len(centers) != len(depths):
        raise PluginOptionError("depths", "centers and depths must be lists of the same length")
    width, bowl, w_u, scale = options.width, options.bowl, options.w_u, options.scale

    def state_cost(px: Any) -> Any:
        wells = 0
        for center, depth in zip(centers, depths, strict=True):
            wells = wells - float(depth) * ca.exp(-((px - float(center)) ** 2) / (2 * width**2))
        return bowl * px**2 + wells

    x = ca.SX.sym("x", system.n)
    u = ca.SX.sym("u", system.m)
    px = system.end_effector(x)[0]
    running = ca.Function(
        "l",
        [x, u],
        [scale * (state_cost(px) + control_effort(u, system.control_max, w_u))],
        ["x", "u"],
        ["l"],
    )
    terminal = ca.Function("l_T", [x], [scale * state_cost(px)], ["x"], ["l_T"])
    s = ca.SX.sym("s")
    landscape_fn = ca.Function("landscape", [s], [scale * state_cost(s)])

    def landscape(px_grid: np.ndarray, py_grid: np.ndarray) -> np.ndarray:
        shape = np.shape(px_grid)
        values = landscape_fn.map(int(np.size(px_grid)))(np.ravel(px_grid)[None, :])
        return np.asarray(values).reshape(shape)

    terms = (
        CostTerm(
            "state",
            scale,
            _state_function(system, lambda p: state_cost(p[0])),
            _terminal_function(system, lambda p: state_cost(p[0])),
        ),
        CostTerm("control_effort", scale * w_u, _effort(system)),
        CostTerm("control_limit", scale, control_limit_penalty(system)),
    )
    return Cost("three_minima", running, terminal, landscape=landscape, terms=terms)


REACH_AVOID = CostPlugin(
    name="reach_avoid",
    description="reach a goal, avoid ellipse obstacles, penalize control effort",
    options=ReachAvoidOptions,
    build=build_reach_avoid,
)

THREE_MINIMA = CostPlugin(
    name="three_minima",
    description="1-D cost with three local minima of different depth (toy problem)",
    options=ThreeMinimaOptions,
    build=build_three_minima,
)


@hookimpl
def cacto_register_costs() -> list[CostPlugin]:
    """The built-in costs."""
    return [REACH_AVOID, THREE_MINIMA]
