"""Robots from URDF: the generic ``urdf`` system, the 3-DOF planar manipulator and the UR5.

State x = [q, q̇] of the actuated joints (names ``q_<joint>``, ``v_<joint>``), control u = τ
(``tau_<joint>``); the dynamics come from ``urdf_dynamics`` (adam-robotics, CasADi) and the end
effector is the (x, y) position of a link frame. All three need the ``robots`` extra; without it
they are registered as unavailable and using one says what to install.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli.contracts import (
    PluginOptionError,
    PluginUnavailableError,
    Region,
    System,
    SystemPlugin,
    check_sampling_box,
    check_time_grid,
)
from cacto_cli.errors import brief
from cacto_plugins import urdf_dynamics as ud

# The reference's sampling box for both arms: q ∈ [−π, π], q̇ ∈ [−π/4, π/4].
DEFAULT_POSITION_RANGE = math.pi
DEFAULT_VELOCITY_RANGE = math.pi / 4
# Region meshes: a 30° grid of the first two joints over one turn (−π … 5π/6: π and −π coincide).
JOINT_REGION_MESH = math.pi / 6


def _numbers(options: Mapping[str, Any], key: str, size: int, allow_empty: bool = True) -> np.ndarray | None:
    """A list of ``size`` finite numbers (one number stands for all); None for an allowed []."""
    value = options[key]
    if not isinstance(value, (list, tuple)):
        raise PluginOptionError(key, f"must be a list of numbers, got {brief(value)}")
    if not value and allow_empty:
        return None
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        raise PluginOptionError(key, f"must be a list of numbers, got {brief(value)}")
    if len(value) == 1 and size > 1:
        value = list(value) * size
    if len(value) != size:
        raise PluginOptionError(key, f"must have {size} entries (or one for all), got {len(value)}")
    return np.asarray(value, dtype=float)


def _common(options: Mapping[str, Any]) -> tuple[float, int]:
    dt = float(options["dt"])
    horizon = options["horizon"]
    check_time_grid(dt, horizon)  # the contract's rules, named by option
    return dt, horizon


def joint_region(name: str, position_names: list[str], mesh: float = JOINT_REGION_MESH) -> Region:
    """One turn of the first two joints (or the only one) on a grid, other joints and velocities 0."""
    axes = tuple(position_names[:2])
    return Region(
        name,
        axes,
        tuple(-math.pi for _ in axes),
        tuple(math.pi - mesh for _ in axes),
        mesh,
    )


def build_robot(
    options: Mapping[str, Any],
    name: str,
    regions: Callable[[list[str]], dict[str, Region]],
) -> System:
    """A System from the URDF options shared by every robot plugin (see the README's table)."""
    dt, horizon = _common(options)
    path = ud.resolve_urdf(str(options["urdf"]))
    description = ud.read_urdf(path)
    joints = options["joints"]
    if not isinstance(joints, list):
        raise PluginOptionError("joints", f"must be a list of joint names, got {joints!r}")
    joints = ud.select_joints(description, joints)
    frame = ud.check_frame(description, str(options["end_effector"]))
    n = len(joints)

    torque_max = _numbers(options, "torque_max", n)
    if torque_max is None:
        efforts = [description.joint(j).effort for j in joints]
        missing = [j for j, e in zip(joints, efforts, strict=True) if not e or e <= 0]
        if missing:
            raise PluginOptionError(
                "torque_max", f"the URDF gives no positive effort limit for {', '.join(missing)}: set it"
            )
        torque_max = np.asarray(efforts, dtype=float)
    if np.any(torque_max <= 0):
        raise PluginOptionError("torque_max", f"must be positive, got {torque_max.tolist()}")
    damping = _numbers(options, "damping", n)
    if damping is None:
        damping = np.asarray([description.joint(j).damping for j in joints], dtype=float)
    if np.any(damping < 0):
        raise PluginOptionError("damping", f"must be >= 0, got {damping.tolist()}")
    gravity = _numbers(options, "gravity", 3, allow_empty=False)
    assert gravity is not None
    integrator = options["integrator"]
    if integrator not in ud.INTEGRATORS:
        raise PluginOptionError(
            "integrator", f"must be one of {', '.join(ud.INTEGRATORS)}, got {integrator!r}"
        )
    substeps = options["substeps"]
    if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
        raise PluginOptionError("substeps", f"must be an integer >= 1, got {substeps!r}")

    low = _numbers(options, "sampling_low", 2 * n)
    high = _numbers(options, "sampling_high", 2 * n)
    default_high = np.r_[np.full(n, DEFAULT_POSITION_RANGE), np.full(n, DEFAULT_VELOCITY_RANGE)]
    low = -default_high if low is None else low
    high = default_high if high is None else high
    check_sampling_box(low, high)

    ud.require_adam()
    acceleration = ud.forward_dynamics(path, tuple(joints), tuple(gravity.tolist()), tuple(damping.tolist()))
    dynamics = ud.discretize(acceleration, dt, integrator, substeps)
    position = ud.frame_position(path, tuple(joints), frame)

    x = ca.SX.sym("x", 2 * n)
    end_effector = ca.Function("p", [x], [position(x[:n])[0:2]], ["x"], ["p"])
    position_names = [f"q_{j}" for j in joints]
    state_names = (*position_names, *(f"v_{j}" for j in joints))
    angles = tuple(f"q_{j}" for j in joints if description.joint(j).kind in ud.ANGLE_TYPES)
    return System(
        name=name,
        state_names=state_names,
        control_names=tuple(f"tau_{j}" for j in joints),
        dt=dt,
        horizon=horizon,
        dynamics=dynamics,
        end_effector=end_effector,
        sampling_low=low,
        sampling_high=high,
        state_scale=np.maximum(np.abs(low), np.abs(high)),
        control_max=torque_max,
        regions=regions(position_names),
        evaluation_states=_evaluation_states(options, n),
        angle_states=angles,
    )


def _evaluation_states(options: Mapping[str, Any], n: int) -> np.ndarray | None:
    raw = options["evaluation_positions"]
    if not isinstance(raw, list):
        raise PluginOptionError(
            "evaluation_positions", f"must be a list of joint-position lists, got {raw!r}"
        )
    if not raw:
        return None
    states = np.zeros((len(raw), 2 * n))
    for i, row in enumerate(raw):
        key = f"evaluation_positions[{i}]"
        if (
            not isinstance(row, list)
            or len(row) != n
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in row)
        ):
            raise PluginOptionError(key, f"must be a list of {n} joint positions, got {row!r}")
        states[i, :n] = row
    return states


def joint_regions(position_names: list[str]) -> dict[str, Region]:
    """Every robot's region ``joints``: one turn of its first two joints, 12 × 12 points at 30°."""
    return {"joints": joint_region("joints", position_names)}


# Options shared by the three robots; each plugin overrides the defaults it needs.
URDF_OPTIONS: dict[str, Any] = {
    "dt": 0.05,
    "horizon": 100,
    "urdf": "manipulator_3dof.urdf",
    "joints": [],
    "end_effector": "",
    "torque_max": [],
    "damping": [],
    "gravity": [0.0, 0.0, -9.81],
    "integrator": "semi_implicit_euler",
    "substeps": 1,
    "sampling_low": [],
    "sampling_high": [],
    "evaluation_positions": [],
}


def build_urdf(options: Mapping[str, Any]) -> System:
    """Any fixed-base URDF robot."""
    ud.require_adam()
    return build_robot(options, "urdf", joint_regions)


URDF = SystemPlugin(
    name="urdf",
    description="any fixed-base robot from a URDF (adam-robotics dynamics); state [q, q̇], control τ",
    options=URDF_OPTIONS,
    build=build_urdf,
    availability=lambda: ud.adam_missing(),
)


# --- The 3-DOF planar manipulator of the reference implementation --------------------------------

# Configurations of `cacto evaluate` (zero velocities): the arm stretched along the axes and folded.
MANIPULATOR_EVALUATION_POSITIONS = [
    [math.pi / 4, -math.pi / 8, -math.pi / 8],
    [-math.pi / 4, math.pi / 8, math.pi / 8],
    [math.pi / 2, 0.0, 0.0],
    [-math.pi / 2, 0.0, 0.0],
    [3 * math.pi / 4, 0.0, 0.0],
    [-3 * math.pi / 4, 0.0, 0.0],
    [math.pi / 4, 0.0, 0.0],
    [-math.pi / 4, 0.0, 0.0],
    [0.0, 0.0, 0.0],
]


def build_manipulator_3dof(options: Mapping[str, Any]) -> System:
    """The planar 3-link arm of plugins/urdf/manipulator_3dof.urdf."""
    ud.require_adam()
    return build_robot(options, "manipulator_3dof", joint_regions)


MANIPULATOR_3DOF = SystemPlugin(
    name="manipulator_3dof",
    description="planar 3-link arm (10 m, 0.5 kg links, base at (-7, 0)) from urdf/manipulator_3dof.urdf",
    options={
        **URDF_OPTIONS,
        "end_effector": "EE",
        "evaluation_positions": MANIPULATOR_EVALUATION_POSITIONS,
    },
    build=build_manipulator_3dof,
    availability=lambda: ud.adam_missing(),
)


# --- The UR5 from example-robot-data --------------------------------------------------------------

UR5_URDF = "ur_description/urdf/ur5_robot.urdf"
UR5_EVALUATION_POSITIONS = [
    [0.0, -math.pi / 2, 0.0, 0.0, 0.0, 0.0],
    [math.pi / 2, -math.pi / 2, 0.0, 0.0, 0.0, 0.0],
    [-math.pi / 2, -math.pi / 2, 0.0, 0.0, 0.0, 0.0],
    [math.pi / 4, -math.pi / 4, math.pi / 4, 0.0, 0.0, 0.0],
    [-math.pi / 4, -3 * math.pi / 4, -math.pi / 4, 0.0, 0.0, 0.0],
]


def ur5_missing() -> str:
    """Why the UR5 cannot be used here: adam-robotics or example-robot-data missing ("" if neither)."""
    if ud.adam_missing():
        return ud.adam_missing()
    if ud.example_robot_data_dir() is None:
        return f"needs example-robot-data (the UR5's URDF): install the robots extra, {ud.ROBOTS_EXTRA}"
    return ""


def build_ur5(options: Mapping[str, Any]) -> System:
    """Universal Robots UR5 (six revolute joints) from the example-robot-data package."""
    ud.require_adam()
    if options["urdf"] == UR5_URDF and ud.example_robot_data_dir() is None:
        raise PluginUnavailableError(
            f"needs example-robot-data (the UR5's URDF): install the robots extra, {ud.ROBOTS_EXTRA}"
        )
    return build_robot(options, "ur5", joint_regions)


UR5 = SystemPlugin(
    name="ur5",
    description="UR5 arm from example-robot-data (adam-robotics dynamics, gravity); end effector tool0",
    options={
        **URDF_OPTIONS,
        "dt": 0.01,
        "urdf": UR5_URDF,
        "end_effector": "tool0",
        "evaluation_positions": UR5_EVALUATION_POSITIONS,
    },
    build=build_ur5,
    availability=lambda: ur5_missing(),
)

ROBOT_SYSTEMS = [URDF, MANIPULATOR_3DOF, UR5]
