"""Robots from URDF: the generic ``urdf`` system, the 3-DOF planar manipulator and the UR5.

State x = [q, q̇] of the actuated joints (names ``q_<joint>``, ``v_<joint>``), control u = τ
(``tau_<joint>``); the continuous dynamics ẋ = [q̇, q̈] come from ``urdf_dynamics`` (adam-robotics,
CasADi; the task's integrator discretizes them) and the end effector is the (x, y) position of a
link frame. Each suggests the URDF's effort limits as control limits and q ∈ [−π, π],
q̇ ∈ [−π/4, π/4] as the sampling box. All three need the ``robots`` extra; without it
they are registered as unavailable and using one says what to install.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli.contracts import (
    Drawing,
    Dynamics,
    PluginOptionError,
    PluginUnavailableError,
    Region,
    SystemPlugin,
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
) -> Dynamics:
    """The dynamics from the URDF options shared by every robot plugin (see the README's table)."""
    path = ud.resolve_urdf(str(options["urdf"]))
    description = ud.read_urdf(path)
    joints = options["joints"]
    if not isinstance(joints, list):
        raise PluginOptionError("joints", f"must be a list of joint names, got {joints!r}")
    joints = ud.select_joints(description, joints)
    frame = ud.check_frame(description, str(options["end_effector"]))
    n = len(joints)

    # The URDF's effort limits, suggested as the task's control limits (none if one is missing).
    efforts = [description.joint(j).effort for j in joints]
    torque_max = efforts if all(e and e > 0 for e in efforts) else None
    damping = _numbers(options, "damping", n)
    if damping is None:
        damping = np.asarray([description.joint(j).damping for j in joints], dtype=float)
    if np.any(damping < 0):
        raise PluginOptionError("damping", f"must be >= 0, got {damping.tolist()}")
    gravity = _numbers(options, "gravity", 3, allow_empty=False)
    assert gravity is not None

    ud.require_adam()
    acceleration = ud.forward_dynamics(path, tuple(joints), tuple(gravity.tolist()), tuple(damping.tolist()))
    position = ud.frame_position(path, tuple(joints), frame)

    x, u = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n)
    continuous = ca.Function(
        "f", [x, u], [ca.vertcat(x[n:], acceleration(x[:n], x[n:], u))], ["x", "u"], ["x_dot"]
    )
    end_effector = ca.Function("p", [x], [position(x[:n])[0:2]], ["x"], ["p"])
    position_names = [f"q_{j}" for j in joints]
    state_names = (*position_names, *(f"v_{j}" for j in joints))
    angles = tuple(f"q_{j}" for j in joints if description.joint(j).kind in ud.ANGLE_TYPES)
    drawing = chain_drawing(path, description, joints, frame)
    box = np.r_[np.full(n, DEFAULT_POSITION_RANGE), np.full(n, DEFAULT_VELOCITY_RANGE)]
    return Dynamics(
        state_names=state_names,
        control_names=tuple(f"tau_{j}" for j in joints),
        continuous=continuous,
        second_order=True,
        end_effector=end_effector,
        angle_states=angles,
        sampling_low=-box,
        sampling_high=box,
        control_max=torque_max,
        evaluation_states=_evaluation_states(options, n),
        regions=regions(position_names),
        drawing=drawing,
    )


def chain_drawing(path: Any, description: ud.UrdfDescription, joints: list[str], frame: str) -> Drawing:
    """The robot as links between its frames: the first joint's parent, each joint's child link and
    the end-effector frame, placed by forward kinematics (3-D world positions)."""
    names = [description.joint(joints[0]).parent, *(description.joint(j).child for j in joints)]
    if frame not in names:
        names.append(frame)
    n = len(joints)
    q = ca.SX.sym("q", n)
    stacked = ca.horzcat(*(ud.frame_position(path, tuple(joints), name)(q) for name in names))
    positions = ca.Function("frame_positions", [q], [stacked])

    def points(x: np.ndarray) -> dict[str, tuple[float, ...]]:
        matrix = np.asarray(positions(np.asarray(x, dtype=float)[:n]), dtype=float)
        return {name: tuple(float(c) for c in matrix[:, k]) for k, name in enumerate(names)}

    links = tuple(itertools.pairwise(names))
    return Drawing(points=points, links=links, trace=names[-1])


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
    "urdf": "manipulator_3dof.urdf",
    "joints": [],
    "end_effector": "",
    "damping": [],
    "gravity": [0.0, 0.0, -9.81],
    "evaluation_positions": [],
}
# The task the robots suggest; the sampling box and the control limits come from the build.
URDF_TASK: dict[str, Any] = {"dt": 0.05, "horizon": 100, "integrator": "semi_implicit_euler", "substeps": 1}
# Before the task section, the control limits were the robots' option torque_max.
URDF_LEGACY = {"torque_max": "control_max"}


def build_urdf(options: Mapping[str, Any]) -> Dynamics:
    """Any fixed-base URDF robot."""
    ud.require_adam()
    return build_robot(options, "urdf", joint_regions)


URDF = SystemPlugin(
    name="urdf",
    description="any fixed-base robot from a URDF (adam-robotics dynamics); state [q, q̇], control τ",
    options=URDF_OPTIONS,
    build=build_urdf,
    availability=lambda: ud.adam_missing(),
    task_defaults=URDF_TASK,
    legacy_task_options=URDF_LEGACY,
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


def build_manipulator_3dof(options: Mapping[str, Any]) -> Dynamics:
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
    task_defaults=URDF_TASK,
    legacy_task_options=URDF_LEGACY,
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


def build_ur5(options: Mapping[str, Any]) -> Dynamics:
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
        "urdf": UR5_URDF,
        "end_effector": "tool0",
        "evaluation_positions": UR5_EVALUATION_POSITIONS,
    },
    build=build_ur5,
    availability=lambda: ur5_missing(),
    task_defaults={**URDF_TASK, "dt": 0.01},
    legacy_task_options=URDF_LEGACY,
)

ROBOT_SYSTEMS = [URDF, MANIPULATOR_3DOF, UR5]
