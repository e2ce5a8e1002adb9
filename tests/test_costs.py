"""The built-in costs against closed-form formulas written out independently in numpy."""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest

from cacto_cli.building import system_from_plugin
from cacto_cli.contract_checks import validate_cost
from cacto_cli.contracts import Cost, System
from cacto_cli.plugins import get_registry

REACH_AVOID_DEFAULTS = {
    "goal": (-7.0, 0.0),
    "obstacles": [(-2.0, 0.0, 6.0, 10.0), (3.0, 4.0, 12.0, 4.0), (3.0, -4.0, 12.0, 4.0)],
    "w_d": 100.0,
    "w_p": 5e5,
    "w_ob": 5e6,
    "w_u": 10.0,
    "alpha": 50.0,
    "alpha2": 5.0,
    "c": 0.1,
    "c_prime": 0.1,
    "scale": 1e-5,
}


def build_system(name: str) -> System:
    plugin = get_registry().system(name)
    return system_from_plugin(plugin)


def build_cost(name: str, system: System, **overrides) -> Cost:
    plugin = get_registry().cost(name)
    return validate_cost(plugin.build(system, plugin.build_input({**plugin.defaults(), **overrides})), system)


def value(fn: ca.Function, *args) -> float:
    return float(np.asarray(fn(*args)).item())


# --- the closed form of the reach-avoid cost, written from the paper/issue text ------------------


def softplus_np(z: float, alpha: float) -> float:
    """log(1 + e^{αz}) / α, evaluated stably with logaddexp."""
    return float(np.logaddexp(0.0, alpha * z) / alpha)


def reach_avoid_np(p, u, u_max, params, running: bool) -> float:
    gx, gy = params["goal"]
    px, py = p
    dx, dy = px - gx, py - gy
    c, cp = params["c"], params["c_prime"]
    total = params["w_d"] * (dx**2 + dy**2)
    valley = math.sqrt(dx**2 + c) - cp + math.sqrt(dy**2 + c) - cp - 2 * math.sqrt(c)
    total += -params["w_p"] * softplus_np(-valley, params["alpha2"])
    for cx, cy, a, b in params["obstacles"]:
        ellipse = (px - cx) ** 2 / (a / 2) ** 2 + (py - cy) ** 2 / (b / 2) ** 2 - 1
        total += params["w_ob"] * softplus_np(-ellipse, params["alpha"])
    if running:
        w_u = params["w_u"]
        w_b = 1.0 / w_u
        total += w_u * sum(uj**2 + w_b * (uj / umj) ** 10 for uj, umj in zip(u, u_max, strict=True))
    return params["scale"] * total


POINTS = [
    (-7.0, 0.0),  # the goal
    (-2.0, 0.0),  # centre of the first obstacle
    (3.0, 4.0),  # centre of the second
    (3.0, -4.0),  # centre of the third
    (1.0, 0.0),  # on the boundary of the first (a/2 = 3)
    (3.0, 6.0),  # on the boundary of the second (b/2 = 2)
    (0.0, 0.0),
    (8.0, 3.0),  # inside the hard region
    (15.0, 15.0),
    (-10.0, -10.0),
    (-7.05, 0.02),  # next to the goal, inside the valley
]
CONTROLS = [(0.0, 0.0), (1.0, -0.5), (2.0, -2.0), (3.0, 0.25), (-4.0, 1.5)]


@pytest.mark.parametrize("system_name", ["single_integrator", "double_integrator", "dubins"])
@pytest.mark.parametrize("point", POINTS)
def test_reach_avoid_matches_closed_form(system_name: str, point: tuple[float, float]) -> None:
    system = build_system(system_name)
    cost = build_cost("reach_avoid", system)
    rng = np.random.default_rng(5)
    x = rng.uniform(system.sampling_low, system.sampling_high)
    x[:2] = point  # the end effector of the planar systems is (x, y); other components are irrelevant
    expected_terminal = reach_avoid_np(point, (), (), REACH_AVOID_DEFAULTS, running=False)
    assert value(cost.terminal, x) == pytest.approx(expected_terminal, rel=1e-10, abs=1e-12)
    for u in CONTROLS:
        expected = reach_avoid_np(point, u, system.control_max, REACH_AVOID_DEFAULTS, running=True)
        assert value(cost.running, x, np.asarray(u)) == pytest.approx(expected, rel=1e-10, abs=1e-12)


def test_reach_avoid_hand_values() -> None:
    """Rough values worked out by hand, to check the numpy formula above is the intended one."""
    system = build_system("double_integrator")
    cost = build_cost("reach_avoid", system)
    # At the centre of obstacle 1: ellipse term = -1, softplus_50(1) ≈ 1 -> w_ob·scale = 50;
    # distance 5 from the goal: w_d·25·scale = 0.025; the valley is negligible there.
    at_obstacle = value(cost.terminal, np.array([-2.0, 0.0, 0.0, 0.0]))
    assert at_obstacle == pytest.approx(50.025, abs=1e-3)
    # At the goal: valley argument -2c' = -0.2 -> -w_p·log(1+e^1)/5·scale ≈ -1.31326.
    at_goal = value(cost.terminal, np.array([-7.0, 0.0, 0.0, 0.0]))
    assert at_goal == pytest.approx(-5e5 * math.log1p(math.e) / 5 * 1e-5, rel=1e-9)
    # Control effort at u = u_max: w_u·Σ(4 + 1/w_u) = 10·(4.1 + 4.1), times scale.
    u_max = system.control_max
    effort = value(cost.running, np.array([-7.0, 0.0, 0.0, 0.0]), u_max) - at_goal
    assert effort == pytest.approx(10 * 2 * (4 + 0.1) * 1e-5, rel=1e-9)


@pytest.mark.parametrize("system_name", ["single_integrator", "double_integrator", "dubins"])
def test_control_effort_only_in_running_cost(system_name: str) -> None:
    system = build_system(system_name)
    cost = build_cost("reach_avoid", system)
    rng = np.random.default_rng(6)
    for _ in range(20):
        x = rng.uniform(system.sampling_low, system.sampling_high)
        u = rng.uniform(-2 * system.control_max, 2 * system.control_max)
        assert value(cost.running, x, np.zeros(system.m)) == pytest.approx(value(cost.terminal, x), rel=1e-13)
        w_u = 10.0
        effort = w_u * np.sum(u**2 + (1 / w_u) * (u / system.control_max) ** 10) * 1e-5
        difference = value(cost.running, x, u) - value(cost.terminal, x)
        assert difference == pytest.approx(effort, rel=1e-7, abs=1e-12)


def test_bound_penalty_uses_each_control_limit() -> None:
    """Dubins u_max = (2, 1): the steep (u/u_max)^10 term is per component."""
    system = build_system("dubins")
    cost = build_cost("reach_avoid", system)
    x = np.array([5.0, 5.0, 0.0, 0.0, 0.0])
    base = value(cost.terminal, x)
    jerk_at_limit = value(cost.running, x, np.array([0.0, 1.0])) - base
    omega_at_half = value(cost.running, x, np.array([1.0, 0.0])) - base
    assert jerk_at_limit == pytest.approx(10 * (1 + 0.1 * 1.0) * 1e-5, rel=1e-9)
    assert omega_at_half == pytest.approx(10 * (1 + 0.1 * 0.5**10) * 1e-5, rel=1e-9)


def test_reach_avoid_parameters_come_from_options() -> None:
    system = build_system("single_integrator")
    params = {
        "goal": (2.0, 3.0),
        "obstacles": [(0.0, 0.0, 2.0, 4.0)],
        "w_d": 3.0,
        "w_p": 7.0,
        "w_ob": 11.0,
        "w_u": 0.5,
        "alpha": 4.0,
        "alpha2": 2.0,
        "c": 0.3,
        "c_prime": 0.05,
        "scale": 0.2,
    }
    options = {
        **params,
        "goal": list(params["goal"]),
        "obstacles": [{"center": [0.0, 0.0], "a": 2.0, "b": 4.0}],
    }
    cost = build_cost("reach_avoid", system, **options)
    for point in [(0.0, 0.0), (2.0, 3.0), (0.5, 1.0), (-3.0, 4.0)]:
        for u in [(0.0, 0.0), (1.0, -2.0), (6.0, 1.0)]:
            expected = reach_avoid_np(point, u, system.control_max, params, running=True)
            assert value(cost.running, np.asarray(point), np.asarray(u)) == pytest.approx(expected, rel=1e-10)
        expected_t = reach_avoid_np(point, (), (), params, running=False)
        assert value(cost.terminal, np.asarray(point)) == pytest.approx(expected_t, rel=1e-10)


def test_overall_scale_multiplies_everything() -> None:
    system = build_system("double_integrator")
    one = build_cost("reach_avoid", system, scale=1.0)
    three = build_cost("reach_avoid", system, scale=3.0)
    x = np.array([4.0, -1.0, 0.5, 0.5])
    u = np.array([1.0, 2.5])
    assert value(three.running, x, u) == pytest.approx(3 * value(one.running, x, u), rel=1e-13)
    assert value(three.terminal, x) == pytest.approx(3 * value(one.terminal, x), rel=1e-13)


def test_no_obstacles_is_allowed() -> None:
    system = build_system("single_integrator")
    cost = build_cost("reach_avoid", system, obstacles=[])
    params = {**REACH_AVOID_DEFAULTS, "obstacles": []}
    point = (-2.0, 0.0)
    assert value(cost.terminal, np.asarray(point)) == pytest.approx(
        reach_avoid_np(point, (), (), params, running=False), rel=1e-10
    )


def test_landscape_matches_terminal_cost() -> None:
    system = build_system("double_integrator")
    cost = build_cost("reach_avoid", system)
    xs, ys = np.meshgrid(np.linspace(-15, 15, 7), np.linspace(-15, 15, 5))
    grid = cost.landscape(xs, ys)
    assert grid.shape == xs.shape
    for px, py, v in zip(xs.ravel(), ys.ravel(), grid.ravel(), strict=True):
        expected = reach_avoid_np((px, py), (), (), REACH_AVOID_DEFAULTS, running=False)
        assert v == pytest.approx(expected, rel=1e-10, abs=1e-12)


# --- the 1-D toy cost with three local minima ------------------------------------------------------


def three_minima_np(x: np.ndarray) -> np.ndarray:
    centers, depths, width, bowl = (-3.0, 0.0, 3.0), (1.0, 2.0, 3.0), 0.7, 0.05
    wells = sum(d * np.exp(-((x - c) ** 2) / (2 * width**2)) for c, d in zip(centers, depths, strict=True))
    return bowl * x**2 - wells


@pytest.fixture(scope="module")
def toy() -> tuple[System, Cost]:
    system = build_system("single_integrator_1d")
    return system, build_cost("three_minima", system)


def terminal_on_grid(cost: Cost, grid: np.ndarray) -> np.ndarray:
    return np.asarray(cost.terminal.map(grid.size)(grid[None, :])).ravel()


def local_minima(values: np.ndarray) -> np.ndarray:
    inner = (values[1:-1] < values[:-2]) & (values[1:-1] < values[2:])
    return np.flatnonzero(inner) + 1


def test_three_minima_matches_formula(toy) -> None:
    _, cost = toy
    grid = np.linspace(-5, 5, 41)
    np.testing.assert_allclose(terminal_on_grid(cost, grid), three_minima_np(grid), rtol=1e-12, atol=1e-14)
    for x, u in [(-3.0, 0.0), (0.5, 2.0), (4.0, -5.0), (1.0, 6.0)]:
        w_u = 0.1
        effort = w_u * (u**2 + (1 / w_u) * (u / 5.0) ** 10)
        assert value(cost.running, np.array([x]), np.array([u])) == pytest.approx(
            float(three_minima_np(np.array(x))) + effort, rel=1e-12
        )


def test_three_minima_of_different_depth(toy) -> None:
    _, cost = toy
    grid = np.linspace(-5, 5, 20001)
    values = terminal_on_grid(cost, grid)
    minima = local_minima(values)
    assert len(minima) == 3
    locations = grid[minima]
    depths = values[minima]
    np.testing.assert_allclose(locations, [-3.0, 0.0, 3.0], atol=0.3)
    # Different depths, the deepest on the right; separated by clear barriers.
    assert depths[0] > depths[1] + 0.5 > depths[2] + 1.0
    for left, right in itertools.pairwise(minima):
        barrier = values[left:right].max()
        assert barrier > max(values[left], values[right]) + 0.3


def test_three_minima_are_basins_of_naive_descent(toy) -> None:
    """Plain gradient descent from different x0 ends in the three different minima."""
    _, cost = toy
    x = ca.SX.sym("x", 1)
    gradient = ca.Function("g", [x], [ca.gradient(cost.terminal(x), x)])
    starts = np.linspace(-4.8, 4.8, 49)
    current = starts.copy()
    grad_map = gradient.map(starts.size)
    for _ in range(3000):
        current = current - 0.05 * np.asarray(grad_map(current[None, :])).ravel()
    grid = np.linspace(-5, 5, 20001)
    values = terminal_on_grid(cost, grid)
    minima = grid[local_minima(values)]
    nearest = np.abs(current[:, None] - minima[None, :]).argmin(axis=1)
    # Converged onto a grid minimum...
    assert np.all(np.abs(current - minima[nearest]) < 1e-3)
    # ...and every one of the three is reached from some start, in order of the start.
    assert set(nearest.tolist()) == {0, 1, 2}
    assert np.all(np.diff(nearest) >= 0)
    # The deepest minimum is not reached from the far left: naive descent gets stuck.
    assert nearest[0] == 0
