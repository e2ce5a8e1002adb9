"""Robots from URDF: dynamics against Pinocchio, exact Jacobians, integrators, options, the extra."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from typer.testing import CliRunner

pytest.importorskip("adam.casadi", reason="needs the robots extra: pip install 'cacto[robots]'")

from cacto_cli import plugins
from cacto_cli.app import app
from cacto_cli.building import system_from_plugin
from cacto_cli.config import load_config
from cacto_cli.contracts import PluginOptionError, System
from cacto_cli.errors import ConfigError, UserInputError
from cacto_cli.task import TASK_KEYS
from cacto_plugins import robots
from cacto_plugins import urdf_dynamics as ud

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
ARM_URDF = PLUGINS / "urdf" / "manipulator_3dof.urdf"
UR5_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint"]
UR5_JOINTS += ["wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
needs_ur5 = pytest.mark.skipif(
    ud.example_robot_data_dir() is None, reason="needs example-robot-data: pip install 'cacto[robots]'"
)


def ur5_urdf() -> Path:
    folder = ud.example_robot_data_dir()
    assert folder is not None
    return folder / robots.UR5_URDF


def options(plugin, **changes) -> dict:
    return {**plugin.options, **changes}


def build(plugin, **changes) -> System:
    """The system as a configuration naming it resolves it (task keys go to the task section)."""
    task = {k: v for k, v in changes.items() if k in TASK_KEYS}
    return system_from_plugin(plugin, {k: v for k, v in changes.items() if k not in TASK_KEYS}, task)


def pinocchio_model(path: Path, joints: list[str], gravity: np.ndarray) -> pin.Model:
    """The Pinocchio model of the URDF, joints outside ``joints`` locked at zero."""
    full = pin.buildModelFromUrdf(str(path))
    locked = [full.getJointId(name) for name in full.names[1:] if name not in joints]
    model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
    assert list(model.names[1:]) == joints
    model.gravity = pin.Motion(np.asarray(gravity, dtype=float), np.zeros(3))
    return model


def aba_error(path: Path, joints: list[str], gravity, damping, torque: float, seed: int = 0) -> float:
    """Largest |q̈ − pin.aba| over 100 random (q, q̇, τ)."""
    acceleration = ud.forward_dynamics(path, tuple(joints), tuple(gravity), tuple(damping))
    model = pinocchio_model(path, joints, np.asarray(gravity))
    data = model.createData()
    rng = np.random.default_rng(seed)
    n = len(joints)
    worst = 0.0
    for _ in range(100):
        q, v = rng.uniform(-math.pi, math.pi, n), rng.uniform(-3, 3, n)
        tau = rng.uniform(-torque, torque, n)
        expected = pin.aba(model, data, q, v, tau - np.asarray(damping) * v)
        ours = np.asarray(acceleration(q, v, tau)).ravel()
        worst = max(worst, float(np.max(np.abs(ours - expected))))
    return worst


# --------------------------------------------------------------------------------------------------
# Dynamics against Pinocchio (same gravity)


def test_arm_dynamics_match_pinocchio_aba() -> None:
    joints = ["shoulder", "elbow", "wrist"]
    assert aba_error(ARM_URDF, joints, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), 200.0) <= 1e-10
    # Gravity in the arm's plane and joint damping both enter the comparison.
    assert aba_error(ARM_URDF, joints, (0.0, -9.81, 0.0), (0.5, 1.0, 2.0), 200.0, seed=1) <= 1e-10


@needs_ur5
def test_ur5_dynamics_match_pinocchio_aba() -> None:
    assert aba_error(ur5_urdf(), UR5_JOINTS, (0.0, 0.0, -9.81), (0.0,) * 6, 150.0) <= 1e-10
    assert aba_error(ur5_urdf(), UR5_JOINTS, (0.0, 0.0, -9.81), (0.3,) * 6, 150.0, seed=1) <= 1e-10


@needs_ur5
def test_ur5_with_three_actuated_joints_holds_the_others_at_zero() -> None:
    assert aba_error(ur5_urdf(), UR5_JOINTS[:3], (0.0, 0.0, -9.81), (0.0,) * 3, 150.0) <= 1e-10


def test_gravity_option_reaches_the_dynamics() -> None:
    """adam's own default is −9.80665; the system uses the option (Pinocchio's −9.81 by default)."""
    joints = ("shoulder", "elbow", "wrist")
    in_plane = ud.forward_dynamics(ARM_URDF, joints, (0.0, -9.81, 0.0), (0.0,) * 3)
    other = ud.forward_dynamics(ARM_URDF, joints, (0.0, -9.80665, 0.0), (0.0,) * 3)
    q = np.array([0.3, -0.2, 0.1])
    a1 = np.asarray(in_plane(q, np.zeros(3), np.zeros(3))).ravel()
    a2 = np.asarray(other(q, np.zeros(3), np.zeros(3))).ravel()
    assert np.allclose(a1 * 9.80665 / 9.81, a2, rtol=1e-12, atol=1e-14)
    assert np.max(np.abs(a1 - a2)) > 1e-5


def test_end_effector_is_the_tip_of_the_three_links() -> None:
    system = build(robots.MANIPULATOR_3DOF)
    rng = np.random.default_rng(3)
    model = pin.buildModelFromUrdf(str(ARM_URDF))
    data = model.createData()
    frame = model.getFrameId("EE")
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 3)
        p = np.asarray(system.end_effector(np.r_[q, rng.uniform(-1, 1, 3)])).ravel()
        angles = np.cumsum(q)
        closed_form = np.array([-7 + 10 * np.cos(angles).sum(), 10 * np.sin(angles).sum()])
        assert np.allclose(p, closed_form, atol=1e-12)
        pin.framesForwardKinematics(model, data, q)
        assert np.allclose(p, data.oMf[frame].translation[:2], atol=1e-12)


# --------------------------------------------------------------------------------------------------
# The discrete step: exact Jacobians, integrators


def central_difference(f: ca.Function, x: np.ndarray, u: np.ndarray, step: float = 1e-6):
    def value(xx, uu):
        return np.asarray(f(xx, uu)).ravel()

    jx = np.column_stack(
        [(value(x + step * e, u) - value(x - step * e, u)) / (2 * step) for e in np.eye(x.size)]
    )
    ju = np.column_stack(
        [(value(x, u + step * e) - value(x, u - step * e)) / (2 * step) for e in np.eye(u.size)]
    )
    return jx, ju


@pytest.mark.parametrize(
    ("plugin", "integrator", "substeps"),
    [
        (robots.MANIPULATOR_3DOF, "semi_implicit_euler", 1),
        (robots.MANIPULATOR_3DOF, "euler", 1),
        (robots.MANIPULATOR_3DOF, "rk4", 2),
        pytest.param(robots.UR5, "semi_implicit_euler", 1, marks=needs_ur5),
        pytest.param(robots.UR5, "rk4", 1, marks=needs_ur5),
    ],
)
def test_step_jacobians_match_central_differences(plugin, integrator, substeps) -> None:
    system = build(plugin, integrator=integrator, substeps=substeps, damping=[0.2])
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    f = system.dynamics(x, u)
    jacobians = ca.Function("J", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)])
    rng = np.random.default_rng(0)
    for _ in range(5):
        x0 = rng.uniform(system.sampling_low, system.sampling_high) * 2
        u0 = rng.uniform(-system.control_max, system.control_max)
        a, b = (np.asarray(j) for j in jacobians(x0, u0))
        fd_a, fd_b = central_difference(system.dynamics, x0, u0)
        assert np.allclose(a, fd_a, rtol=1e-6, atol=1e-7 * max(1.0, np.abs(a).max()))
        assert np.allclose(b, fd_b, rtol=1e-6, atol=1e-7 * max(1.0, np.abs(b).max()))


def fine_euler(acceleration: ca.Function, x: np.ndarray, u: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """``steps`` explicit Euler steps over dt (one CasADi call: mapaccum), independent of the plugin."""
    n = u.size
    xs, us = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n)
    h = dt / steps
    step = ca.Function(
        "euler", [xs, us], [ca.vertcat(xs[:n] + h * xs[n:], xs[n:] + h * acceleration(xs[:n], xs[n:], us))]
    )
    trajectory = step.mapaccum("fine_euler", steps, [0], [0])(x, ca.repmat(ca.DM(u), 1, steps))
    return np.asarray(trajectory[:, -1]).ravel()


def test_rk4_is_fourth_order_against_a_fine_euler_reference() -> None:
    plugin = robots.MANIPULATOR_3DOF
    joints = ("shoulder", "elbow", "wrist")
    acceleration = ud.forward_dynamics(ARM_URDF, joints, (0.0, 0.0, -9.81), (0.0,) * 3)
    x0 = np.array([0.4, -0.9, 1.3, 0.6, -0.5, 0.7])
    u0 = np.array([60.0, -40.0, 20.0])
    dt = 0.2  # a long step, so that the RK4 error stands far above the reference's
    # Explicit Euler is first order: Richardson's 2·E(h) − E(2h) cancels its leading error term.
    fine = [fine_euler(acceleration, x0, u0, dt, steps) for steps in (5_000, 10_000, 20_000)]
    reference = 2 * fine[2] - fine[1]
    assert np.max(np.abs(reference - (2 * fine[1] - fine[0]))) < 1e-8

    def error(integrator: str, substeps: int) -> float:
        system = build(plugin, dt=dt, integrator=integrator, substeps=substeps)
        return float(np.max(np.abs(np.asarray(system.dynamics(x0, u0)).ravel() - reference)))

    rk4, rk4_halves = error("rk4", 1), error("rk4", 2)
    assert rk4 < 1e-3 and rk4 < error("euler", 1) / 100 and rk4 < error("semi_implicit_euler", 1) / 100
    # Fourth order: two steps of dt/2 leave 2·(1/2)^5 = 1/16 of one step's error.
    assert 12 < rk4 / rk4_halves < 21


def test_semi_implicit_euler_updates_the_velocity_first() -> None:
    plugin = robots.MANIPULATOR_3DOF
    acceleration = ud.forward_dynamics(
        ARM_URDF, ("shoulder", "elbow", "wrist"), (0.0, 0.0, -9.81), (0.0,) * 3
    )
    x0, u0, dt = np.array([0.2, 0.5, -0.4, 0.3, -0.2, 0.1]), np.array([10.0, -5.0, 3.0]), 0.05
    a = np.asarray(acceleration(x0[:3], x0[3:], u0)).ravel()
    semi = build(plugin, integrator="semi_implicit_euler")
    euler = build(plugin, integrator="euler")
    v_next = x0[3:] + dt * a
    assert np.allclose(
        np.asarray(semi.dynamics(x0, u0)).ravel(), np.r_[x0[:3] + dt * v_next, v_next], atol=1e-12
    )
    assert np.allclose(
        np.asarray(euler.dynamics(x0, u0)).ravel(), np.r_[x0[:3] + dt * x0[3:], v_next], atol=1e-12
    )


# --------------------------------------------------------------------------------------------------
# The systems, their options and their configs


def test_robot_systems_pass_the_contract_and_name_their_states() -> None:
    system = build(robots.MANIPULATOR_3DOF)
    assert system.state_names == ("q_shoulder", "q_elbow", "q_wrist", "v_shoulder", "v_elbow", "v_wrist")
    assert system.control_names == ("tau_shoulder", "tau_elbow", "tau_wrist")
    assert system.angle_states == ("q_shoulder", "q_elbow", "q_wrist")
    assert system.control_max.tolist() == [200.0, 200.0, 200.0]  # the URDF's effort limits
    assert system.sampling_high.tolist() == pytest.approx([math.pi] * 3 + [math.pi / 4] * 3)
    assert system.evaluation_states.shape == (9, 6)
    region = system.regions["joints"]
    assert region.initial_states(system.state_names).shape == (144, 6)
    generic = build(robots.URDF)
    assert generic.n == 6 and np.allclose(np.asarray(generic.end_effector(np.zeros(6))).ravel(), [23.0, 0.0])


@needs_ur5
def test_ur5_system_takes_its_limits_from_the_urdf() -> None:
    system = build(robots.UR5)
    assert system.n == 12 and system.m == 6 and system.dt == 0.01
    assert system.control_max.tolist() == [150.0, 150.0, 150.0, 28.0, 28.0, 28.0]
    assert system.control_names[0] == "tau_shoulder_pan_joint"


@pytest.mark.parametrize(
    ("changes", "key", "needle"),
    [
        ({"urdf": "/nonexistent/robot.urdf"}, "urdf", "file not found: /nonexistent/robot.urdf"),
        ({"urdf": "no_such_robot.urdf"}, "urdf", "no_such_robot.urdf is neither in"),
        (
            {"joints": ["shoulder", "elbw"]},
            "joints",
            "unknown joint 'elbw' in manipulator_3dof.urdf (did you mean 'elbow'?)",
        ),
        ({"joints": ["tip"]}, "joints", "joint 'tip' is fixed"),
        ({"end_effector": "tool0"}, "end_effector", "unknown frame 'tool0' in manipulator_3dof.urdf"),
        ({"damping": [-0.1]}, "damping", "must be >= 0"),
        ({"gravity": [0.0, -9.81]}, "gravity", "must have 3 entries"),
        (
            {"evaluation_positions": [[0.0, 1.0]]},
            "evaluation_positions[0]",
            "must be a list of 3 joint positions",
        ),
    ],
)
def test_option_errors_name_the_option(changes, key, needle) -> None:
    with pytest.raises(PluginOptionError) as info:
        robots.MANIPULATOR_3DOF.build(options(robots.MANIPULATOR_3DOF, **changes))
    assert info.value.key == key
    assert needle in info.value.message


@pytest.mark.parametrize(
    ("changes", "key", "needle"),
    [
        (
            {"control_max": [1.0, 2.0]},
            "task.control_max",
            "expected 3 numbers (one per control: tau_shoulder",
        ),
        ({"control_max": [-1.0, 1.0, 1.0]}, "task.control_max[0]", "must be > 0"),
        ({"integrator": "rk45"}, "task.integrator", "must be one of euler, semi_implicit_euler, rk4"),
        ({"substeps": 0}, "task.substeps", "must be an integer >= 1"),
        ({"sampling_low": [0.0] * 5}, "task.sampling_low", "expected 6 numbers (one per state: q_shoulder"),
    ],
)
def test_task_errors_name_the_task_key(changes, key, needle) -> None:
    with pytest.raises(ConfigError) as info:
        build(robots.MANIPULATOR_3DOF, **changes)
    assert info.value.key == key
    assert needle in info.value.message


def test_a_config_with_the_robot_options_before_the_task_section_loads(tmp_path: Path) -> None:
    """torque_max, integrator, sampling_low … were the robots' options: read as task keys."""
    config = tmp_path / "old.yaml"
    config.write_text(
        "system:\n  name: manipulator_3dof\n  dt: 0.02\n  integrator: rk4\n  torque_max: [90, 80, 70]\n"
        "  sampling_low: []\n  sampling_high: []\ncost:\n  name: reach_avoid\n"
    )
    loaded = load_config(config)
    assert loaded.data["task"]["control_max"] == [90, 80, 70] and loaded.data["task"]["integrator"] == "rk4"
    assert loaded.system.control_max.tolist() == [90.0, 80.0, 70.0] and loaded.system.dt == 0.02
    assert loaded.system.sampling_high.tolist() == pytest.approx([math.pi] * 3 + [math.pi / 4] * 3)
    assert set(loaded.data["system"]) == {"name", *robots.MANIPULATOR_3DOF.options}


def test_a_bad_option_on_the_command_line_is_one_line_and_exit_2() -> None:
    config = str(PLUGINS / "manipulator_3dof.yaml")
    for setting, needle in (
        ("system.urdf=/nonexistent/robot.urdf", "system.urdf: file not found"),
        ("system.joints=[shoulder,knee]", "system.joints: unknown joint 'knee'"),
        ("system.end_effector=hand_tip", "system.end_effector: unknown frame 'hand_tip'"),
    ):
        result = CliRunner().invoke(app, ["solve", config, "--x0", "0,0,0,0,0,0", "--set", setting])
        assert result.exit_code == 2, result.output
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], result.stderr


def test_reach_avoid_prices_the_end_effector() -> None:
    """The arm's terminal cost equals the planar cost at its end effector (the same options)."""
    from cacto_plugins.costs import REACH_AVOID
    from cacto_plugins.systems import SINGLE_INTEGRATOR

    arm = load_config(PLUGINS / "manipulator_3dof.yaml")
    planar_system = build(SINGLE_INTEGRATOR)
    cost_options = {k: v for k, v in arm.data["cost"].items() if k != "name"}
    planar = REACH_AVOID.build(planar_system, cost_options)
    rng = np.random.default_rng(5)
    for _ in range(10):
        x = np.r_[rng.uniform(-math.pi, math.pi, 3), rng.uniform(-1, 1, 3)]
        p = np.asarray(arm.system.end_effector(x)).ravel()
        assert float(arm.cost.terminal(x)) == pytest.approx(float(planar.terminal(p)), rel=1e-12)


@pytest.mark.parametrize("name", ["manipulator_3dof.yaml", pytest.param("ur5.yaml", marks=needs_ur5)])
def test_shipped_robot_configs_load(name: str) -> None:
    loaded = load_config(PLUGINS / name)
    assert loaded.system.name == name.removesuffix(".yaml")
    assert "joints" in loaded.regions


# --------------------------------------------------------------------------------------------------
# Without the extra


def test_without_adam_the_robots_are_listed_as_unavailable(monkeypatch) -> None:
    def missing() -> None:
        raise ud.PluginUnavailableError(f"needs adam-robotics: install the robots extra, {ud.ROBOTS_EXTRA}")

    monkeypatch.setattr(ud, "require_adam", missing)
    monkeypatch.setattr(
        ud, "adam_missing", lambda: f"needs adam-robotics: install the robots extra, {ud.ROBOTS_EXTRA}"
    )
    registry = plugins.build_registry(plugins.create_plugin_manager(autoload=False))
    for name in ("urdf", "manipulator_3dof", "ur5"):
        entry = registry.systems[name]
        assert entry.status.startswith("unavailable: ") and "cacto[robots]" in entry.unavailable
        with pytest.raises(UserInputError, match=rf"system '{name}' is not available: .*cacto\[robots\]"):
            registry.system(name)
    assert registry.system("double_integrator").name == "double_integrator"  # the rest is untouched

    from cacto_cli.commands.systems import list_plugins

    rows = {row["name"]: row for row in list_plugins(registry, check=True)}
    assert rows["ur5"]["status"].startswith("unavailable: needs adam-robotics")
    assert rows["double_integrator"]["status"] == "ok"


def test_without_example_robot_data_the_ur5_names_the_extra(monkeypatch) -> None:
    monkeypatch.setattr(ud, "example_robot_data_dir", lambda: None)
    registry = plugins.build_registry(plugins.create_plugin_manager(autoload=False))
    assert "example-robot-data" in registry.systems["ur5"].unavailable
    assert registry.systems["manipulator_3dof"].unavailable == ""
    assert registry.check_system("manipulator_3dof").n == 6
    with pytest.raises(PluginOptionError, match=r"example-robot-data is not installed .*cacto\[robots\]"):
        robots.URDF.build(options(robots.URDF, urdf=robots.UR5_URDF))


def test_without_adam_a_robot_config_is_one_line_naming_the_extra_and_exit_2(monkeypatch) -> None:
    def missing() -> None:
        raise ud.PluginUnavailableError(f"needs adam-robotics: install the robots extra, {ud.ROBOTS_EXTRA}")

    monkeypatch.setattr(ud, "require_adam", missing)
    monkeypatch.setattr(
        ud, "adam_missing", lambda: f"needs adam-robotics: install the robots extra, {ud.ROBOTS_EXTRA}"
    )
    plugins.clear_registry_cache()
    try:
        result = CliRunner().invoke(app, ["solve", str(PLUGINS / "ur5.yaml"), "--x0", ",".join(["0"] * 12)])
        double = CliRunner().invoke(app, ["solve", str(PLUGINS / "quickstart.yaml"), "--x0", "1,0,0,0"])
    finally:
        plugins.clear_registry_cache()
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "system 'ur5' is not available" in lines[0] and "cacto[robots]" in lines[0]
    assert double.exit_code == 0, double.output
