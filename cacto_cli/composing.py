"""Composing the resolved System: a plugin's Dynamics on the task's time grid, with its box, limits,
evaluation states and regions (the task's where set, else the system's suggestions).

Every problem with a task value is a one-line ConfigError naming ``task.KEY``; a region of a
configuration is checked value by value and named by its key.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli.contract_checks import (
    check_declared_names,
    validate_dynamics,
    validate_region,
    validate_system,
)
from cacto_cli.contracts import (
    MAX_GRID_POINTS,
    REGION_KEYS,
    Dynamics,
    PluginContractError,
    Region,
    System,
    SystemPlugin,
)
from cacto_cli.errors import ConfigError, brief, suggest
from cacto_cli.integrators import discretize, fix_time_step
from cacto_cli.task import TaskSettings, check_sampling_box, resolve_task


def default_task(plugin: SystemPlugin, source: str = "") -> TaskSettings:
    """The task a system plugin suggests (its ``task_defaults``, checked like a ``task:`` section)."""
    where = source or f"system {plugin.name!r} task_defaults"
    return TaskSettings.from_dict(resolve_task({}, plugin.task_defaults, where))


def system_from_built(plugin: SystemPlugin, built: Any, task: TaskSettings | None = None) -> System:
    """The System from what ``plugin.build`` returned, with ``task`` (default: the plugin's);
    every problem, a task value included, is a PluginContractError."""
    if isinstance(built, System):
        system = validate_system(built)
        check_declared_names(plugin, system)
        return system
    dynamics = validate_dynamics(built)
    check_declared_names(plugin, dynamics)
    try:
        task = default_task(plugin, "task_defaults") if task is None else task
        system = compose_system(plugin.name, dynamics, task, "task")
    except ConfigError as exc:
        raise PluginContractError(f"{exc.key}: {exc.message}") from None
    return validate_system(system)


def _sized(
    source: str, key: str, given: Any, suggested: Any, names: tuple[str, ...], what: str, system: str
) -> np.ndarray:
    """A task vector of one number per state (or control): the configured one, else the system's."""
    if given is None and suggested is None:
        raise ConfigError(
            source, key, f"missing: system {system!r} suggests none; give one number per {what} "
            f"({', '.join(names)})"
        )  # fmt: skip
    value = np.asarray(given if given is not None else suggested, dtype=float).ravel()
    if value.shape != (len(names),):
        origin = "" if given is not None else f"system {system!r} suggests {value.size} numbers: "
        raise ConfigError(
            source, key, f"{origin}expected {len(names)} numbers (one per {what}: {', '.join(names)}), "
            f"got {value.size}"
        )  # fmt: skip
    if not np.all(np.isfinite(value)):
        raise ConfigError(source, key, f"must be finite, got {value.tolist()}")
    return value


def compose_system(name: str, dynamics: Dynamics, task: TaskSettings, source: str) -> System:
    """The resolved System: ``dynamics`` discretized on the task's time grid, with its sampling box,
    scales, limits, evaluation states and regions (the task's where set, else the system's)."""
    if task.dt is None or task.horizon is None:
        key = "dt" if task.dt is None else "horizon"
        raise ConfigError(source, f"task.{key}", f"missing: system {name!r} suggests none")
    dt, horizon = float(task.dt), int(task.horizon)
    if dynamics.continuous is not None:
        integrator, substeps = task.integrator or "rk4", task.substeps or 1
        if integrator == "semi_implicit_euler" and not dynamics.second_order:
            raise ConfigError(
                source,
                "task.integrator",
                f"semi_implicit_euler needs second-order dynamics (x = [q, q̇]); system {name!r} is "
                "not: use euler or rk4",
            )
        step = discretize(dynamics.continuous, dt, integrator, substeps, dynamics.second_order)
    else:
        for key in ("integrator", "substeps"):
            if getattr(task, key) is not None:
                raise ConfigError(
                    source,
                    f"task.{key}",
                    f"system {name!r} gives discrete dynamics x_next = f(x, u, dt): leave integrator "
                    "and substeps unset",
                )
        assert dynamics.discrete is not None  # a Dynamics gives continuous or discrete (checked when built)
        step = fix_time_step(dynamics.discrete, dt)
    states, controls = tuple(dynamics.state_names), tuple(dynamics.control_names)
    low = _sized(source, "task.sampling_low", task.sampling_low, dynamics.sampling_low, states, "state", name)
    high = _sized(
        source, "task.sampling_high", task.sampling_high, dynamics.sampling_high, states, "state", name
    )
    check_sampling_box(source, "task", low, high)  # the box may come from the dynamics' suggestion
    if task.state_scale is None:
        scale = np.maximum(np.abs(low), np.abs(high))  # the box's half-widths (time: T·dt)
    else:
        scale = _sized(source, "task.state_scale", task.state_scale, None, states, "state", name)
    control_max = _sized(
        source, "task.control_max", task.control_max, dynamics.control_max, controls, "control", name
    )
    if np.any(control_max <= 0):
        raise ConfigError(source, "task.control_max", f"must be positive, got {control_max.tolist()}")
    evaluation = _evaluation_states(source, task, dynamics, name)
    end_effector = dynamics.end_effector
    if end_effector is None:  # no end effector: the state itself
        x = ca.SX.sym("x", len(states))
        end_effector = ca.Function("p", [x], [x], ["x"], ["p"])
    regions = dict(dynamics.regions)
    for region, raw in task.regions.items():
        regions[str(region)] = build_region(source, str(region), raw, states, dt, horizon, "task.regions")
    return System(
        name=name,
        state_names=states,
        control_names=controls,
        dt=dt,
        horizon=horizon,
        dynamics=step,
        end_effector=end_effector,
        drawing=dynamics.drawing,
        sampling_low=low,
        sampling_high=high,
        state_scale=scale,
        control_max=control_max,
        regions=regions,
        evaluation_states=evaluation,
        angle_states=tuple(dynamics.angle_states),
    )


def _evaluation_states(source: str, task: TaskSettings, dynamics: Dynamics, name: str) -> np.ndarray | None:
    given = task.evaluation_states
    raw = given if given is not None else dynamics.evaluation_states
    if raw is None:
        return None
    rows = np.asarray(raw, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != dynamics.n:
        origin = "" if given is not None else f"system {name!r} suggests states of another size: "
        raise ConfigError(
            source, "task.evaluation_states", f"{origin}expected rows of {dynamics.n} numbers (one per "
            f"state: {', '.join(dynamics.state_names)})"
        )  # fmt: skip
    return rows


def _finite(source: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(source, key, f"expected a finite number, got {brief(value)}")
    return float(value)


def _finite_list(source: str, key: str, value: Any, size: int) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != size:
        raise ConfigError(
            source, key, f"expected a list of {size} numbers (one per axis), got {brief(value)}"
        )
    return tuple(_finite(source, f"{key}[{i}]", v) for i, v in enumerate(value))


def _state_names(source: str, key: str, value: Any, state_names: tuple[str, ...]) -> None:
    if value not in state_names:
        raise ConfigError(source, key, f"unknown state {brief(value)}{suggest(str(value), state_names)}")


def build_region(
    source: str,
    name: str,
    raw: Any,
    state_names: tuple[str, ...],
    dt: float,
    horizon: int,
    section: str = "evaluation.regions",
) -> Region:
    """A region of ``evaluation.regions`` (or ``task.regions``), every value checked against the
    system and named by its key."""
    key = f"{section}.{name}"
    if not isinstance(raw, dict):
        raise ConfigError(source, key, "expected a mapping")
    for k in raw:
        if k not in REGION_KEYS:
            raise ConfigError(source, f"{key}.{k}", f"unknown key{suggest(str(k), REGION_KEYS)}")
    for k in ("axes", "low", "high", "mesh"):
        if k not in raw:
            raise ConfigError(source, f"{key}.{k}", "missing")
    axes = raw["axes"]
    if not isinstance(axes, list) or not 1 <= len(axes) <= 2:
        raise ConfigError(
            source, f"{key}.axes", f"expected a list of one or two state names, got {brief(axes)}"
        )
    for i, axis in enumerate(axes):
        _state_names(source, f"{key}.axes[{i}]", axis, state_names)
    low = _finite_list(source, f"{key}.low", raw["low"], len(axes))
    high = _finite_list(source, f"{key}.high", raw["high"], len(axes))
    for i, (lo, hi) in enumerate(zip(low, high, strict=True)):
        if lo > hi:
            raise ConfigError(source, f"{key}.high[{i}]", f"must be >= low[{i}] = {lo:g}, got {hi:g}")
    mesh = _finite(source, f"{key}.mesh", raw["mesh"])
    if mesh <= 0:
        raise ConfigError(source, f"{key}.mesh", f"must be > 0, got {mesh:g}")
    fixed_raw, sampled_raw = raw.get("fixed") or {}, raw.get("sampled") or {}
    for k, table in (("fixed", fixed_raw), ("sampled", sampled_raw)):
        if not isinstance(table, dict):
            raise ConfigError(source, f"{key}.{k}", f"expected a mapping of state names, got {brief(table)}")
        for state in table:
            _state_names(source, f"{key}.{k}", state, state_names)
    fixed = {str(s): _finite(source, f"{key}.fixed.{s}", v) for s, v in fixed_raw.items()}
    sampled = {}
    for state, pair in sampled_raw.items():
        lo, hi = _finite_list(source, f"{key}.sampled.{state}", pair, 2)
        if lo > hi:
            raise ConfigError(source, f"{key}.sampled.{state}", f"low {lo:g} > high {hi:g}")
        sampled[str(state)] = (lo, hi)
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ConfigError(source, f"{key}.seed", f"expected an integer in [0, 2**32), got {brief(seed)}")
    t0 = _finite(source, f"{key}.t0", raw.get("t0", 0.0))
    steps = t0 / dt
    if abs(steps - round(steps)) > 1e-6 or not 0 <= round(steps) <= horizon - 1:
        raise ConfigError(
            source,
            f"{key}.t0",
            f"must be a multiple of dt = {dt:g} in [0, {(horizon - 1) * dt:g}], got {t0:g}",
        )
    region = Region(name, tuple(axes), low, high, mesh, fixed, sampled, seed, t0)
    if region.point_count() > MAX_GRID_POINTS:
        raise ConfigError(
            source,
            f"{key}.mesh",
            f"{mesh:g} gives {region.point_count()} points, more than {MAX_GRID_POINTS}",
        )
    try:
        validate_region(region, state_names)
    except PluginContractError as exc:
        raise ConfigError(source, key, str(exc)) from None
    return region
