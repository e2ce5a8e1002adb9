"""The plugin contract: what a system and a cost provide, and the checks run when one is loaded.

A system plugin's ``build`` returns :class:`Dynamics`: continuous dynamics ẋ = f(x, u) or discrete
ones x_next = f(x, u, dt), the state and control names, optionally the angle states, an end effector
and the regions and limits it suggests. The *task* (time step, horizon, integrator, sampling box,
scales, control limits, evaluation states and regions) is the framework's ``task:`` configuration
section (:mod:`cacto_cli.task`), which composes the two into the resolved :class:`System` that the
algorithm uses: the discrete x_next = f(x, u) with everything the algorithm needs to know. A *cost*
gives the running cost l(x, u) and the terminal cost l_T(x) for that system. Both are CasADi
functions: the same function serves trajectory optimization, rollouts, the DDP backward pass and the
actor's gradient, so there is one source of truth.

Plugins hand the framework a :class:`SystemPlugin` or :class:`CostPlugin`: a name, the options it
accepts (with their defaults, which also fix the option types) and a ``build`` function. Options come
from the ``system:`` or ``cost:`` section of the YAML configuration. A ``build`` that returns a whole
:class:`System` (the first contract, with its own dt, horizon …) still works, with a notice.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli import plugin_options
from cacto_cli.plugin_probe import MATH_ON_SYMBOL_HINT, ProbeError, evaluate, holds_nan_constant


class PluginOptionError(ValueError):
    """An option value a plugin's ``build`` refuses; ``key`` is the option path inside the section."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key
        self.message = message


class PluginContractError(Exception):
    """A plugin that does not honour the contract (wrong shapes, non-finite values, missing pieces)."""


class PluginUnavailableError(Exception):
    """Raised by ``build`` when an optional dependency of the plugin is not installed.

    The registry keeps the plugin, marked unavailable with this message (``cacto systems`` shows it);
    using it is a one-line error with the message, while every other plugin works as usual.
    """


# The version of this contract, as the hooks' ``context`` reports it.
CONTRACT_VERSION = 2


@dataclass(frozen=True)
class PluginContext:
    """What the registration hooks are called with: the host's version and the contract version."""

    cacto_version: str
    contract_version: int = CONTRACT_VERSION


# The keys of a region in a configuration's ``evaluation.regions``.
REGION_KEYS = frozenset({"axes", "low", "high", "mesh", "fixed", "sampled", "seed", "t0"})


# The most initial states one evaluation grid may have (each is one TO solve).
MAX_GRID_POINTS = 100_000


@dataclass(frozen=True)
class Region:
    """A grid of initial states: a box over two (or one) state coordinates, meshed evenly.

    Components not on the axes are fixed (``fixed``, default 0) or drawn uniformly from ``sampled``
    ranges with a generator seeded by ``seed``, so every run and checkpoint sees the same draw.
    """

    name: str
    axes: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    mesh: float
    fixed: Mapping[str, float] = field(default_factory=dict)
    sampled: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    seed: int = 0
    t0: float = 0.0

    def point_count(self, mesh: float | None = None) -> int:
        """How many grid points the region has at ``mesh`` (its own by default), without building them."""
        step = self.mesh if mesh is None else mesh
        count = 1
        for lo, hi in zip(self.low, self.high, strict=True):
            count *= math.floor((hi - lo) / step + 1e-9) + 1
        return count

    def axis_values(self, mesh: float | None = None) -> list[np.ndarray]:
        """Grid coordinates along each axis (inclusive of both ends)."""
        step = self.mesh if mesh is None else mesh
        values = []
        for lo, hi in zip(self.low, self.high, strict=True):
            count = math.floor((hi - lo) / step + 1e-9) + 1
            values.append(lo + step * np.arange(count))
        return values

    def initial_states(
        self,
        state_names: tuple[str, ...],
        mesh: float | None = None,
        fix: Mapping[str, float] | None = None,
    ) -> np.ndarray:
        """All grid initial states, shape (points, n); the first axis varies slowest."""
        axes = self.axis_values(mesh)
        grids = np.meshgrid(*axes, indexing="ij")
        points = grids[0].size
        states = np.zeros((points, len(state_names)))
        for name, value in self.fixed.items():
            states[:, state_names.index(name)] = value
        rng = np.random.default_rng(self.seed)
        for name, (lo, hi) in self.sampled.items():
            states[:, state_names.index(name)] = rng.uniform(lo, hi, size=points)
        for name, grid in zip(self.axes, grids, strict=True):
            states[:, state_names.index(name)] = grid.ravel()
        for name, value in (fix or {}).items():
            states[:, state_names.index(name)] = value
        return states


@dataclass(frozen=True)
class Drawing:
    """How animations draw a system from its state (optional: without it, its end effector).

    ``points(x)``: named positions (2 or 3 coordinates each; the planar figures use the first two)
    of the state x (n,); ``links``: pairs of names drawn as segments (bodies, robot links);
    ``trace``: the point whose path is drawn (default: the last one).
    """

    points: Callable[[np.ndarray], Mapping[str, Sequence[float]]]
    links: tuple[tuple[str, str], ...] = ()
    trace: str = ""


@dataclass(frozen=True)
class System:
    """Discrete-time dynamics and everything the algorithm needs to know about the state space."""

    name: str
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    dt: float
    horizon: int
    dynamics: ca.Function
    end_effector: ca.Function
    sampling_low: np.ndarray
    sampling_high: np.ndarray
    state_scale: np.ndarray
    control_max: np.ndarray
    regions: Mapping[str, Region] = field(default_factory=dict)
    evaluation_states: np.ndarray | None = None
    angle_states: tuple[str, ...] = ()
    drawing: Drawing | None = None

    @property
    def n(self) -> int:
        """State dimension (without time)."""
        return len(self.state_names)

    @property
    def angle_indices(self) -> tuple[int, ...]:
        """Positions of ``angle_states`` in the state vector (the networks embed them as sin, cos)."""
        return tuple(self.state_names.index(name) for name in self.angle_states)

    @property
    def m(self) -> int:
        """Control dimension."""
        return len(self.control_names)


@dataclass(frozen=True)
class Dynamics:
    """What a system plugin's ``build`` returns: the dynamics and names, never the task.

    Exactly one of ``continuous`` (ẋ = f(x, u): inputs (n, 1) and (m, 1), output (n, 1)), which the
    framework integrates with the task's integrator, and ``discrete`` (x_next = f(x, u, dt): a third
    input (1, 1), the task's time step). ``second_order``: the state is [q, q̇] with the first half's
    derivative the second half (what ``semi_implicit_euler`` needs). ``end_effector``: p(x), a
    position of any dimension (default: the state itself). The other fields are suggestions the
    task uses where the configuration leaves them unset (``null``): ``sampling_low``/``sampling_high``
    (the box of initial states), ``control_max``, ``evaluation_states`` (rows of n) and ``regions``.
    """

    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    continuous: ca.Function | None = None
    discrete: ca.Function | None = None
    second_order: bool = False
    end_effector: ca.Function | None = None
    angle_states: tuple[str, ...] = ()
    sampling_low: Any = None
    sampling_high: Any = None
    control_max: Any = None
    evaluation_states: Any = None
    regions: Mapping[str, Region] = field(default_factory=dict)
    drawing: Drawing | None = None

    @property
    def n(self) -> int:
        """State dimension."""
        return len(self.state_names)

    @property
    def m(self) -> int:
        """Control dimension."""
        return len(self.control_names)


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


@dataclass(frozen=True)
class CostTerm:
    """One named, weighted term of a cost: weight · running(x, u) and/or weight · terminal(x)."""

    name: str
    weight: float
    running: ca.Function | None = None
    terminal: ca.Function | None = None


@dataclass(frozen=True)
class Ellipse:
    """An axis-aligned ellipse in the plane of the end effector's first two components (an
    obstacle's outline): full widths along x and y."""

    center: tuple[float, float]
    width: float
    height: float


@dataclass(frozen=True)
class Marker:
    """A point in the plane of the end effector's first two components: the goal (drawn as a star)
    or another point, drawn with its label."""

    position: tuple[float, float]
    label: str = "goal"


@dataclass(frozen=True)
class Cost:
    """Running cost l(x, u) and terminal cost l_T(x) as CasADi functions of the system's state.

    ``terms``, when given, is the cost as a sum of named weighted terms (see
    :class:`cacto_cli.cost_terms.CostSum`): ``running`` = Σ weight·term.running and ``terminal`` =
    Σ weight·term.terminal, which the contract checks. ``geometry``: what figures draw of the cost
    (its obstacles and goal), as plain shapes the framework draws; ``draw(ax)`` is an optional
    matplotlib drawing of anything else.
    """

    name: str
    running: ca.Function
    terminal: ca.Function
    draw: Callable[[Any], None] | None = None
    landscape: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    terms: tuple[CostTerm, ...] = ()
    geometry: tuple[Ellipse | Marker, ...] = ()


class _PluginOptions:
    """The options side shared by system and cost plugins: a schema (dataclass) or a mapping of
    defaults, their stored defaults, and what ``build`` receives."""

    options: Mapping[str, Any] | type

    @property
    def schema(self) -> type | None:
        """The options' schema (a dataclass type), or None for options declared as a mapping."""
        return self.options if plugin_options.is_schema(self.options) else None  # type: ignore[return-value]

    def defaults(self) -> dict[str, Any]:
        """Every option's default in stored form (a fresh copy)."""
        schema = self.schema
        if schema is not None:
            return plugin_options.schema_defaults(schema)
        return copy.deepcopy(dict(self.options))  # type: ignore[arg-type]

    def build_input(self, options: Mapping[str, Any]) -> Any:
        """What ``build`` receives for resolved options: an instance of the schema, or a mapping."""
        schema = self.schema
        if schema is not None:
            return plugin_options.typed(schema, options)
        return copy.deepcopy(dict(options))


@dataclass(frozen=True)
class SystemPlugin(_PluginOptions):
    """What a plugin registers for a system: a name, its options with defaults, and a builder."""

    name: str
    description: str
    # The options: a dataclass type (a schema, see cacto_cli.plugin_options; build gets an instance)
    # or a mapping of defaults whose types are the options' types (build gets a mapping).
    options: Mapping[str, Any] | type
    # Returns Dynamics (or, the first contract, a whole System).
    build: Callable[[Any], Dynamics | System]
    # A cheap check, run without building, of what keeps the system from being used here (a missing
    # optional dependency): the reason, or "" when it can be used.
    availability: Callable[[], str] | None = None
    # The state and control names when they do not depend on the options: `cacto systems` shows
    # them without building, and a build must return exactly these.
    state_names: tuple[str, ...] = ()
    control_names: tuple[str, ...] = ()
    # The task values this system suggests (``task:`` keys: dt, horizon, integrator, sampling box …),
    # which the configuration's ``task:`` section overrides.
    task_defaults: Mapping[str, Any] = field(default_factory=dict)
    # Options that configurations written before the task section gave this system and that are
    # task keys now under another name (old option -> task key), e.g. {"torque_max": "control_max"}.
    legacy_task_options: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class CostPlugin(_PluginOptions):
    """What a plugin registers for a cost: a name, its options with defaults, and a builder."""

    name: str
    description: str
    options: Mapping[str, Any] | type
    build: Callable[[System, Any], Cost]
    availability: Callable[[], str] | None = None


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
