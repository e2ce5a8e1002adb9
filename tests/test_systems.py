"""The four built-in systems against independent numeric implementations of their dynamics.

Every system is taken from the plugin registry (the same path the tool uses), built with its default
options, and compared with formulas written out here in numpy; the double integrator is compared with
Pinocchio's articulated-body algorithm on the shipped URDF.
"""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from cacto_cli.building import system_from_plugin
from cacto_cli.contracts import System
from cacto_cli.plugins import get_registry
from cacto_cli.task import TASK_KEYS

REPO = Path(__file__).resolve().parents[1]
URDF = REPO / "plugins" / "urdf" / "point_mass.urdf"
BUILTIN_SYSTEMS = ("single_integrator_1d", "single_integrator", "double_integrator", "dubins")


def build(name: str, **overrides) -> System:
    """The system as a configuration naming it resolves it: task keys go to the task section."""
    plugin = get_registry().system(name)
    task = {k: v for k, v in overrides.items() if k in TASK_KEYS}
    options = {k: v for k, v in overrides.items() if k not in TASK_KEYS}
    return system_from_plugin(plugin, options, task)


def evaluate(fn: ca.Function, *args: np.ndarray) -> np.ndarray:
    return np.asarray(fn(*args), dtype=float).ravel()


# --- independent numpy implementations -----------------------------------------------------------


def single_integrator_np(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    return x + dt * u


def dubins_np(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    px, py, theta, v, a = x
    omega, jerk = u
    return np.array(
        [
            px + dt * v * np.cos(theta) + dt**2 / 2 * a * np.cos(theta),
            py + dt * v * np.sin(theta) + dt**2 / 2 * a * np.sin(theta),
            theta + dt * omega,
            v + dt * a,
            a + dt * jerk,
        ]
    )


def double_integrator_aba(model, data, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    q, v = x[:2], x[2:]
    acceleration = pin.aba(model, data, q, v, u)
    return np.concatenate([q + dt * v, v + dt * acceleration])


def random_points(system: System, rng: np.random.Generator, count: int = 25):
    for _ in range(count):
        x = rng.uniform(system.sampling_low, system.sampling_high)
        u = rng.uniform(-1.5 * system.control_max, 1.5 * system.control_max)
        yield x, u


# --- dynamics ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["single_integrator_1d", "single_integrator"])
@pytest.mark.parametrize("dt", [0.05, 0.013])
def test_single_integrators_match_numpy(name: str, dt: float) -> None:
    system = build(name, dt=dt)
    assert system.dt == dt
    rng = np.random.default_rng(1)
    for x, u in random_points(system, rng):
        np.testing.assert_allclose(
            evaluate(system.dynamics, x, u), single_integrator_np(x, u, dt), atol=1e-14
        )


@pytest.mark.parametrize("dt", [0.05, 0.02])
def test_dubins_matches_second_order_update(dt: float) -> None:
    system = build("dubins", dt=dt)
    rng = np.random.default_rng(2)
    for x, u in random_points(system, rng):
        np.testing.assert_allclose(evaluate(system.dynamics, x, u), dubins_np(x, u, dt), rtol=0, atol=1e-12)
    # A hand-checked point: heading pi/2, v = 2, a = 1 -> moves along +y only.
    x = np.array([1.0, 2.0, math.pi / 2, 2.0, 1.0])
    u = np.array([0.5, -1.0])
    expected = [1.0, 2.0 + dt * 2.0 + dt**2 / 2, math.pi / 2 + dt * 0.5, 2.0 + dt, 1.0 - dt]
    np.testing.assert_allclose(evaluate(system.dynamics, x, u), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dt", [0.05, 0.01])
def test_double_integrator_equals_pinocchio_aba(dt: float) -> None:
    system = build("double_integrator", dt=dt)
    model = pin.buildModelFromUrdf(str(URDF))
    data = model.createData()
    assert (model.nq, model.nv) == (2, 2)
    rng = np.random.default_rng(3)
    for x, u in random_points(system, rng, count=50):
        expected = double_integrator_aba(model, data, x, u, dt)
        np.testing.assert_allclose(evaluate(system.dynamics, x, u), expected, rtol=0, atol=1e-12)
    # Far outside the sampling box as well: the dynamics must not depend on the configuration.
    for _ in range(10):
        x = rng.uniform(-80, 80, 4)
        u = rng.uniform(-20, 20, 2)
        expected = double_integrator_aba(model, data, x, u, dt)
        np.testing.assert_allclose(evaluate(system.dynamics, x, u), expected, rtol=0, atol=1e-12)


def test_double_integrator_is_explicit_euler() -> None:
    """q+ uses the old velocity (explicit, not semi-implicit Euler); the URDF's mass is about 1 kg."""
    system = build("double_integrator")
    x = np.array([1.0, -2.0, 3.0, -4.0])
    u = np.array([2.0, -1.0])
    x_next = evaluate(system.dynamics, x, u)
    np.testing.assert_allclose(x_next[:2], x[:2] + system.dt * x[2:], rtol=0, atol=1e-14)
    np.testing.assert_allclose(x_next[2:], x[2:] + system.dt * u, rtol=1e-8)


def test_double_integrator_jacobians_match_pinocchio_derivatives() -> None:
    """IPOPT needs exact first derivatives: the CasADi Jacobian w.r.t. u equals dt · ∂ABA/∂τ."""
    system = build("double_integrator")
    model = pin.buildModelFromUrdf(str(URDF))
    data = model.createData()
    x_sym, u_sym = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    jac = ca.Function("J", [x_sym, u_sym], [ca.jacobian(system.dynamics(x_sym, u_sym), u_sym)])
    x = np.array([3.0, -1.0, 0.5, 2.0])
    u = np.array([0.3, -0.7])
    pin.computeABADerivatives(model, data, x[:2], x[2:], u)
    expected = np.vstack([np.zeros((2, 2)), system.dt * np.asarray(data.Minv)])
    np.testing.assert_allclose(np.asarray(jac(x, u)), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", BUILTIN_SYSTEMS)
def test_dynamics_accept_symbolic_inputs(name: str) -> None:
    """One source of truth: the dynamics function composes symbolically (TO, DDP, actor gradient)."""
    system = build(name)
    x, u = ca.MX.sym("x", system.n), ca.MX.sym("u", system.m)
    x_next = system.dynamics(x, u)
    assert x_next.shape == (system.n, 1)
    assert ca.jacobian(x_next, u).shape == (system.n, system.m)


# --- dimensions, names, boxes, scales ---------------------------------------------------------------

EXPECTED = {
    "single_integrator_1d": {
        "state_names": ("x",),
        "control_names": ("u",),
        "horizon": 100,
        "low": [-5.0],
        "high": [5.0],
        "control_max": [5.0],
    },
    "single_integrator": {
        "state_names": ("x", "y"),
        "control_names": ("vx", "vy"),
        "horizon": 200,
        "low": [-15.0, -15.0],
        "high": [15.0, 15.0],
        "control_max": [5.0, 5.0],
    },
    "double_integrator": {
        "state_names": ("x", "y", "vx", "vy"),
        "control_names": ("ax", "ay"),
        "horizon": 200,
        "low": [-15.0, -15.0, -6.0, -6.0],
        "high": [15.0, 15.0, 6.0, 6.0],
        "control_max": [2.0, 2.0],
    },
    "dubins": {
        "state_names": ("x", "y", "theta", "v", "a"),
        "control_names": ("omega", "jerk"),
        "horizon": 500,
        "low": [-15.0, -15.0, -math.pi, -10.0, -3.0],
        "high": [15.0, 15.0, math.pi, 10.0, 3.0],
        "control_max": [2.0, 1.0],
    },
}


@pytest.mark.parametrize("name", BUILTIN_SYSTEMS)
def test_dimensions_names_box_and_scales(name: str) -> None:
    expected = EXPECTED[name]
    system = build(name)
    assert system.name == name
    assert system.state_names == expected["state_names"]
    assert system.control_names == expected["control_names"]
    assert system.n == len(expected["state_names"])
    assert system.m == len(expected["control_names"])
    assert system.dt == 0.05
    assert system.horizon == expected["horizon"]
    np.testing.assert_array_equal(system.sampling_low, expected["low"])
    np.testing.assert_array_equal(system.sampling_high, expected["high"])
    np.testing.assert_array_equal(system.control_max, expected["control_max"])
    # Normalization scales are the half-widths of the (symmetric) sampling box.
    half_widths = (np.asarray(expected["high"]) - np.asarray(expected["low"])) / 2
    np.testing.assert_allclose(system.state_scale, half_widths, rtol=1e-15)
    assert system.dynamics.size_in(0) == (system.n, 1)
    assert system.dynamics.size_in(1) == (system.m, 1)
    assert system.dynamics.size_out(0) == (system.n, 1)


@pytest.mark.parametrize("name", BUILTIN_SYSTEMS)
def test_end_effector_is_the_position(name: str) -> None:
    system = build(name)
    rng = np.random.default_rng(4)
    for _ in range(10):
        x = rng.uniform(system.sampling_low, system.sampling_high)
        expected = [x[0], 0.0] if system.n == 1 else x[:2]
        np.testing.assert_array_equal(evaluate(system.end_effector, x), expected)


@pytest.mark.parametrize("name", ["single_integrator", "double_integrator", "dubins"])
def test_evaluation_states_are_the_reference_positions(name: str) -> None:
    system = build(name)
    positions = [(2, 0), (10, 0), (10, -10), (10, 10), (-10, 10), (-10, -10), (12, 2), (12, -2), (15, 0)]
    states = np.asarray(system.evaluation_states)
    assert states.shape == (9, system.n)
    np.testing.assert_array_equal(states[:, :2], positions)
    np.testing.assert_array_equal(states[:, 2:], 0.0)


def test_sampling_box_follows_options() -> None:
    system = build("double_integrator", sampling_low=[-1.0, -2.0, -3.0, -4.0], sampling_high=[1, 2, 3, 8])
    np.testing.assert_array_equal(system.sampling_low, [-1, -2, -3, -4])
    np.testing.assert_array_equal(system.sampling_high, [1, 2, 3, 8])
    np.testing.assert_array_equal(system.state_scale, [1, 2, 3, 8])


# --- regions -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["single_integrator", "double_integrator", "dubins"])
def test_hard_region_is_the_16_by_11_grid(name: str) -> None:
    system = build(name)
    region = system.regions["hard"]
    states = region.initial_states(system.state_names)
    assert states.shape == (176, system.n)
    assert region.t0 == 0.0
    xs = np.unique(states[:, 0])
    ys = np.unique(states[:, 1])
    np.testing.assert_array_equal(xs, np.arange(0.0, 16.0))
    np.testing.assert_array_equal(ys, np.arange(-5.0, 6.0))
    # Every (x, y) pair of the mesh appears exactly once.
    pairs = {(float(a), float(b)) for a, b in states[:, :2]}
    assert len(pairs) == 176
    velocity_columns = [
        system.state_names.index(s) for s in ("vx", "vy", "v", "a") if s in system.state_names
    ]
    np.testing.assert_array_equal(states[:, velocity_columns], 0.0)


def test_dubins_hard_headings_are_seeded_and_in_range() -> None:
    first = build("dubins")
    second = build("dubins")
    states_a = first.regions["hard"].initial_states(first.state_names)
    states_b = second.regions["hard"].initial_states(second.state_names)
    theta = first.state_names.index("theta")
    np.testing.assert_array_equal(states_a[:, theta], states_b[:, theta])
    headings = states_a[:, theta]
    assert np.all(headings >= -math.pi)
    assert np.all(headings <= math.pi)
    # Drawn, not fixed: many different headings, spread over the whole circle.
    assert len(np.unique(headings)) == 176
    assert headings.min() < -2.5 and headings.max() > 2.5


def test_single_integrator_1d_line_region() -> None:
    system = build("single_integrator_1d")
    states = system.regions["line"].initial_states(system.state_names)
    np.testing.assert_allclose(states[:, 0], np.arange(-5.0, 5.0 + 1e-9, 0.25))
