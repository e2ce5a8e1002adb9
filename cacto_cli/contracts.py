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
    # Options that earlier configurations gave this system and that are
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
