"""Checks of what a plugin built against the contract (:mod:`cacto_cli.contracts`): shapes of the
CasADi functions, values at a sample point, regions, drawings, cost terms and geometry. Each failure
is a :class:`~cacto_cli.contracts.PluginContractError` naming the problem."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli.contracts import (
    MAX_GRID_POINTS,
    Cost,
    Drawing,
    Dynamics,
    Ellipse,
    Marker,
    PluginContractError,
    PluginOptionError,
    Region,
    System,
    SystemPlugin,
)
from cacto_cli.plugin_probe import MATH_ON_SYMBOL_HINT, ProbeError, evaluate, holds_nan_constant


def validate_dynamics(dynamics: Any) -> Dynamics:
    """Check what a system plugin built against the contract; raise PluginContractError naming it."""
    if not isinstance(dynamics, Dynamics):
        raise PluginContractError(
            f"build() must return cacto_cli.contracts.Dynamics, got {type(dynamics).__name__}"
        )
    names = (*dynamics.state_names, *dynamics.control_names)
    if not all(isinstance(name, str) and name for name in names):
        raise PluginContractError("state_names and control_names must be non-empty strings")
    n, m = dynamics.n, dynamics.m
    if n == 0 or m == 0:
        raise PluginContractError("state_names and control_names must not be empty")
    if len(set(dynamics.state_names)) != n or len(set(dynamics.control_names)) != m:
        raise PluginContractError("state_names and control_names must be distinct")
    if (dynamics.continuous is None) == (dynamics.discrete is None):
        raise PluginContractError("give exactly one of continuous (f(x, u)) and discrete (f(x, u, dt))")
    if dynamics.continuous is not None:
        _function_shape_check(dynamics.continuous, "continuous dynamics", [n, m], [n])
    else:
        _function_shape_check(dynamics.discrete, "discrete dynamics", [n, m, 1], [n])
    if dynamics.second_order and n % 2:
        raise PluginContractError(f"second_order needs a state [q, q̇] of even size, got n={n}")
    if dynamics.end_effector is not None:
        _function_shape_check(dynamics.end_effector, "end_effector", [n], [ANY_ROWS])
    validate_angle_states(tuple(dynamics.angle_states), dynamics.state_names)
    for region in dynamics.regions.values():
        validate_region(region, dynamics.state_names)
    if dynamics.drawing is not None:
        validate_drawing(dynamics.drawing, n)
    return dynamics


def validate_drawing(drawing: Any, n: int) -> None:
    """A drawing hook: named points of 2 or 3 finite coordinates at a state, links between them."""
    if not isinstance(drawing, Drawing):
        raise PluginContractError(
            f"drawing must be a cacto_cli.contracts.Drawing, got {type(drawing).__name__}"
        )
    try:
        points = drawing.points(np.zeros(n))
    except Exception as exc:  # the plugin's own code: any failure is a contract failure
        raise PluginContractError(f"drawing.points failed at x = 0: {exc}") from exc
    if not isinstance(points, Mapping) or not points:
        raise PluginContractError("drawing.points(x) must return a non-empty mapping of name to position")
    for name, position in points.items():
        coordinates = np.asarray(position, dtype=float).ravel()
        if coordinates.size not in (2, 3) or not np.all(np.isfinite(coordinates)):
            raise PluginContractError(f"drawing.points: {name!r} needs 2 or 3 finite coordinates")
    for a, b in drawing.links:
        if a not in points or b not in points:
            raise PluginContractError(f"drawing.links: ({a!r}, {b!r}) names a point points(x) lacks")
    if drawing.trace and drawing.trace not in points:
        raise PluginContractError(f"drawing.trace: {drawing.trace!r} is not one of the points")


# An output of any number of rows (the end effector: a position of any dimension).
ANY_ROWS = -1


def _function_shape_check(fn: Any, label: str, inputs: list[int], outputs: list[int]) -> None:
    if not isinstance(fn, ca.Function):
        raise PluginContractError(f"{label} must be a casadi.Function, got {type(fn).__name__}")
    if fn.n_in() != len(inputs) or fn.n_out() != len(outputs):
        raise PluginContractError(
            f"{label} must take {len(inputs)} input(s) and return {len(outputs)} output(s), "
            f"got {fn.n_in()} and {fn.n_out()}"
        )
    for i, size in enumerate(inputs):
        if fn.size_in(i) != (size, 1):
            raise PluginContractError(f"{label} input {i} must have shape ({size}, 1), got {fn.size_in(i)}")
    for i, size in enumerate(outputs):
        if size == ANY_ROWS:
            rows, cols = fn.size_out(i)
            if rows < 1 or cols != 1:
                raise PluginContractError(f"{label} output {i} must be a column (k, 1), got {fn.size_out(i)}")
        elif fn.size_out(i) != (size, 1):
            raise PluginContractError(f"{label} output {i} must have shape ({size}, 1), got {fn.size_out(i)}")


def _vector(value: Any, size: int, label: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise PluginContractError(f"{label} must have shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise PluginContractError(f"{label} must be finite, got {array.tolist()}")
    return array


def _probe(function: Any, label: str, where: str, *args: Any) -> np.ndarray:
    """A plugin function's value at the sample point; its raising is a one-line PluginContractError."""
    try:
        return evaluate(function, *args)
    except ProbeError as exc:
        at = f"the sample point {where}" if where else "the sample point"
        raise PluginContractError(f"{label} raised at {at}: {exc}") from None


def validate_system(system: Any) -> System:
    """Check a built system against the contract; raise PluginContractError naming the problem."""
    if not isinstance(system, System):
        raise PluginContractError(
            f"build() must return cacto_cli.contracts.System, got {type(system).__name__}"
        )
    n, m = system.n, system.m
    if n == 0 or m == 0:
        raise PluginContractError("state_names and control_names must not be empty")
    _function_shape_check(system.dynamics, "dynamics", [n, m], [n])
    _function_shape_check(system.end_effector, "end_effector", [n], [ANY_ROWS])
    low = _vector(system.sampling_low, n, "sampling_low")
    high = _vector(system.sampling_high, n, "sampling_high")
    control_max = _vector(system.control_max, m, "control_max")
    try:
        check_system_fields(system.dt, system.horizon, low, high, control_max)
    except PluginOptionError as exc:
        raise PluginContractError(f"{exc.key} {exc.message}") from None
    if np.any(_vector(system.state_scale, n, "state_scale") <= 0):
        raise PluginContractError("state_scale must be positive")
    x = 0.5 * (low + high)
    u = 0.5 * system.control_max
    x_next = _probe(system.dynamics, "dynamics", f"x={x.tolist()}", x, u)
    if not np.all(np.isfinite(x_next)):
        hint = f"; {MATH_ON_SYMBOL_HINT}" if holds_nan_constant(system.dynamics) else ""
        raise PluginContractError(f"dynamics is not finite at the sample point x={x.tolist()}{hint}")
    validate_angle_states(system.angle_states, system.state_names)
    for region in system.regions.values():
        validate_region(region, system.state_names)
    if system.evaluation_states is not None:
        states = np.asarray(system.evaluation_states, dtype=float)
        if states.ndim != 2 or states.shape[1] != n:
            raise PluginContractError(f"evaluation_states must have shape (k, {n}), got {states.shape}")
    return system


def check_declared_names(plugin: SystemPlugin, system: System | Dynamics) -> None:
    """A built system has the state and control names its plugin declares (when it declares them)."""
    for label, declared, built in (
        ("state_names", plugin.state_names, system.state_names),
        ("control_names", plugin.control_names, system.control_names),
    ):
        if declared and tuple(declared) != tuple(built):
            raise PluginContractError(f"{label} {list(built)} differ from the declared {list(declared)}")


def check_time_grid(dt: Any, horizon: Any) -> None:
    """A positive finite time step and an integer horizon of at least 2 (PluginOptionError otherwise)."""
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and dt > 0):
        raise PluginOptionError("dt", f"must be > 0, got {dt!r}")
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 2:
        raise PluginOptionError("horizon", f"must be an integer >= 2, got {horizon!r}")


def check_sampling_box(sampling_low: np.ndarray, sampling_high: np.ndarray) -> None:
    """A sampling box with extent in every component (PluginOptionError ``sampling_high`` otherwise)."""
    if np.any(np.asarray(sampling_low) >= np.asarray(sampling_high)):
        raise PluginOptionError("sampling_high", "must be greater than sampling_low in every component")


def check_system_fields(
    dt: Any, horizon: Any, sampling_low: np.ndarray, sampling_high: np.ndarray, control_max: np.ndarray
) -> None:
    """The rules of a system's time grid, sampling box and control limits, for plugins and the contract
    alike: a :class:`PluginOptionError` names the field (a plugin's option of the same name)."""
    check_time_grid(dt, horizon)
    check_sampling_box(sampling_low, sampling_high)
    if np.any(np.asarray(control_max) <= 0):
        raise PluginOptionError("control_max", "must be positive")


def validate_angle_states(angle_states: Any, state_names: tuple[str, ...]) -> None:
    """Check that ``angle_states`` is a tuple of distinct names of state components."""
    if not isinstance(angle_states, tuple) or not all(isinstance(a, str) for a in angle_states):
        raise PluginContractError(f"angle_states must be a tuple of state names, got {angle_states!r}")
    for name in angle_states:
        if name not in state_names:
            raise PluginContractError(
                f"angle_states names unknown state {name!r} (states: {', '.join(state_names)})"
            )
    if len(set(angle_states)) != len(angle_states):
        raise PluginContractError(f"angle_states names a state twice: {list(angle_states)}")


def validate_region(region: Region, state_names: tuple[str, ...]) -> None:
    """Check that a region refers to existing state components and has a positive mesh."""
    names = [*region.axes, *region.fixed, *region.sampled]
    for name in names:
        if name not in state_names:
            raise PluginContractError(f"region {region.name!r} names unknown state {name!r}")
    if not (len(region.axes) == len(region.low) == len(region.high)) or not 1 <= len(region.axes) <= 2:
        raise PluginContractError(f"region {region.name!r} must have one or two axes with low and high")
    if not (math.isfinite(region.mesh) and region.mesh > 0):
        raise PluginContractError(f"region {region.name!r} needs a positive mesh")
    bounds = [*region.low, *region.high, *(v for pair in region.sampled.values() for v in pair)]
    if not all(math.isfinite(v) for v in [*bounds, *region.fixed.values(), region.t0]):
        raise PluginContractError(f"region {region.name!r} has values that are not finite")
    if any(lo > hi for lo, hi in zip(region.low, region.high, strict=True)):
        raise PluginContractError(f"region {region.name!r} has low > high")
    if region.point_count() > MAX_GRID_POINTS:
        raise PluginContractError(f"region {region.name!r} has more than {MAX_GRID_POINTS} grid points")


def validate_cost(cost: Any, system: System) -> Cost:
    """Check a cost built for ``system`` (the one it is paired with); raise PluginContractError naming
    the problem and that system."""
    if not isinstance(cost, Cost):
        raise PluginContractError(f"build() must return cacto_cli.contracts.Cost, got {type(cost).__name__}")
    of = f" (for system {system.name!r}, n={system.n}, m={system.m})"
    try:
        _function_shape_check(cost.running, "running cost", [system.n, system.m], [1])
        _function_shape_check(cost.terminal, "terminal cost", [system.n], [1])
    except PluginContractError as exc:
        raise PluginContractError(f"{exc}{of}") from None
    x = 0.5 * (system.sampling_low + system.sampling_high)
    u = 0.5 * system.control_max
    named = ", ".join(f"{n}={v:g}" for n, v in zip(system.state_names, x, strict=True))
    where = f"of system {system.name!r} ({named})"
    for label, function, args in (
        ("running cost", cost.running, (x, u)),
        ("terminal cost", cost.terminal, (x,)),
    ):
        value = _probe(function, label, where, *args)
        if not np.all(np.isfinite(value)):
            hint = f"; {MATH_ON_SYMBOL_HINT}" if holds_nan_constant(function) else ""
            raise PluginContractError(f"{label} is not finite at the sample point {where}{hint}")
    if cost.terms:
        validate_cost_terms(cost, system, x, u)
    validate_geometry(cost.geometry)
    return cost


def validate_geometry(geometry: Any) -> None:
    """Each shape is an Ellipse (finite centre, positive widths) or a Marker (finite position)."""
    if not isinstance(geometry, tuple):
        raise PluginContractError(
            f"geometry must be a tuple of Ellipse and Marker, got {type(geometry).__name__}"
        )
    for i, shape in enumerate(geometry):
        if isinstance(shape, Ellipse):
            numbers: tuple[float, ...] = (*shape.center, shape.width, shape.height)
            point: tuple[float, ...] = shape.center
            sizes_ok = _finite_number(shape.width) and _finite_number(shape.height)
            if not sizes_ok or shape.width <= 0 or shape.height <= 0:
                raise PluginContractError(
                    f"geometry[{i}]: an Ellipse needs positive finite widths, got {shape}"
                )
        elif isinstance(shape, Marker):
            numbers, point = shape.position, shape.position
        else:
            raise PluginContractError(
                f"geometry[{i}] must be an Ellipse or a Marker, got {type(shape).__name__}"
            )
        if len(point) != 2 or not all(_finite_number(v) for v in numbers):
            raise PluginContractError(f"geometry[{i}] needs a finite (x, y) point, got {shape}")


def _finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def validate_cost_terms(cost: Cost, system: System, x: np.ndarray, u: np.ndarray) -> None:
    """Each term has the right shapes, and the weighted sums are the running and terminal costs."""
    names = [t.name for t in cost.terms]
    if len(set(names)) != len(names):
        raise PluginContractError(f"cost terms must have distinct names, got {names}")
    running, terminal = 0.0, 0.0
    for term in cost.terms:
        if term.running is not None:
            _function_shape_check(term.running, f"term {term.name!r} (running)", [system.n, system.m], [1])
            running += term.weight * float(_probe(term.running, f"term {term.name!r}", "", x, u)[0])
        if term.terminal is not None:
            _function_shape_check(term.terminal, f"term {term.name!r} (terminal)", [system.n], [1])
            terminal += term.weight * float(_probe(term.terminal, f"term {term.name!r}", "", x)[0])
    for label, total, value in (
        ("running", running, float(cost.running(x, u))),
        ("terminal", terminal, float(cost.terminal(x))),
    ):
        if not math.isclose(total, value, rel_tol=1e-9, abs_tol=1e-12):
            raise PluginContractError(
                f"the weighted {label} terms sum to {total:.12g}, the {label} cost is {value:.12g}"
            )
