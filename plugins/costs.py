"""Built-in costs: the paper's reach-avoid task and the 1-D three-minima toy cost."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli import hookimpl
from cacto_cli.contracts import Cost, CostPlugin, PluginOptionError, System
from cacto_cli.errors import brief


def softplus(z: Any, alpha: float) -> Any:
    """log(1 + e^{αz})/α, written so that large αz does not overflow."""
    az = alpha * z
    return (ca.fmax(az, 0) + ca.log1p(ca.exp(-ca.fabs(az)))) / alpha


def _number(options: Mapping[str, Any], key: str, positive: bool = False, label: str = "") -> float:
    """``options[key]`` as a finite float; errors name ``label`` (the option's full path) or ``key``."""
    value = options[key]
    name = label or key
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PluginOptionError(name, f"must be a finite number, got {brief(value)}")
    if positive and not value > 0:
        raise PluginOptionError(name, f"must be > 0, got {brief(value)}")
    return float(value)


def _pair(value: Any, key: str) -> tuple[float, float]:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 2
        or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
        )
    ):
        raise PluginOptionError(key, f"must be a list of two numbers, got {brief(value)}")
    return float(value[0]), float(value[1])


def _obstacles(options: Mapping[str, Any]) -> list[tuple[float, float, float, float]]:
    raw = options["obstacles"]
    if not isinstance(raw, list):
        raise PluginOptionError("obstacles", f"must be a list, got {type(raw).__name__}")
    out = []
    for i, item in enumerate(raw):
        key = f"obstacles[{i}]"
        if not isinstance(item, dict) or set(item) != {"center", "a", "b"}:
            raise PluginOptionError(key, "must be a mapping with exactly the keys center, a, b")
        cx, cy = _pair(item["center"], f"{key}.center")
        a = _number(item, "a", positive=True, label=f"{key}.a")
        b = _number(item, "b", positive=True, label=f"{key}.b")
        out.append((cx, cy, a, b))
    return out


def control_effort(u: Any, control_max: np.ndarray, w_u: float) -> Any:
    """w_u·Σ(u_j² + w_b·(u_j/u_max,j)^10) with w_b = 1/w_u: effort plus a steep bound penalty."""
    w_b = 1.0 / w_u
    total = 0
    for j in range(u.shape[0]):
        total = total + u[j] ** 2 + w_b * (u[j] / float(control_max[j])) ** 10
    return w_u * total


def build_reach_avoid(system: System, options: Mapping[str, Any]) -> Cost:
    """Reach the goal p_g, avoid ellipse obstacles, limit control effort (paper eq. for l(x, u))."""
    gx, gy = _pair(options["goal"], "goal")
    obstacles = _obstacles(options)
    w_d = _number(options, "w_d")
    w_p = _number(options, "w_p")
    w_ob = _number(options, "w_ob")
    w_u = _number(options, "w_u", positive=True)
    alpha = _number(options, "alpha", positive=True)
    alpha2 = _number(options, "alpha2", positive=True)
    c = _number(options, "c", positive=True)
    c_prime = _number(options, "c_prime")
    scale = _number(options, "scale", positive=True)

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

    def draw(ax: Any) -> None:
        from matplotlib.patches import Ellipse

        for cx, cy, a, b in obstacles:
            ax.add_patch(Ellipse((cx, cy), a, b, fill=False, edgecolor="black", linewidth=1.2))
        ax.plot([gx], [gy], marker="*", color="gold", markersize=14, markeredgecolor="black")

    return Cost("reach_avoid", running, terminal, draw=draw, landscape=landscape)


def build_three_minima(system: System, options: Mapping[str, Any]) -> Cost:
    """1-D landscape with three Gaussian wells of different depth on a shallow bowl, plus effort."""
    centers = options["centers"]
    depths = options["depths"]
    if not (isinstance(centers, list) and isinstance(depths, list) and len(centers) == len(depths)):
        raise PluginOptionError("depths", "centers and depths must be lists of the same length")
    width = _number(options, "width", positive=True)
    bowl = _number(options, "bowl")
    w_u = _number(options, "w_u", positive=True)
    scale = _number(options, "scale", positive=True)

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

    return Cost("three_minima", running, terminal, landscape=landscape)


REACH_AVOID = CostPlugin(
    name="reach_avoid",
    description="reach a goal, avoid ellipse obstacles, penalize control effort",
    options={
        "goal": [-7.0, 0.0],
        "obstacles": [
            {"center": [-2.0, 0.0], "a": 6.0, "b": 10.0},
            {"center": [3.0, 4.0], "a": 12.0, "b": 4.0},
            {"center": [3.0, -4.0], "a": 12.0, "b": 4.0},
        ],
        "w_d": 100.0,
        "w_p": 5e5,
        "w_ob": 5e6,
        "w_u": 10.0,
        "alpha": 50.0,
        "alpha2": 5.0,
        "c": 0.1,
        "c_prime": 0.1,
        "scale": 1e-5,
    },
    build=build_reach_avoid,
)

THREE_MINIMA = CostPlugin(
    name="three_minima",
    description="1-D cost with three local minima of different depth (toy problem)",
    options={
        "centers": [-3.0, 0.0, 3.0],
        "depths": [1.0, 2.0, 3.0],
        "width": 0.7,
        "bowl": 0.05,
        "w_u": 0.1,
        "scale": 1.0,
    },
    build=build_three_minima,
)


@hookimpl
def cacto_register_costs() -> list[CostPlugin]:
    """The built-in costs."""
    return [REACH_AVOID, THREE_MINIMA]
