"""Rigid-body dynamics of a fixed-base robot from its URDF, as CasADi expressions.

The mass matrix M(q) and the bias forces h(q, q̇) (Coriolis, centrifugal, gravity) come from
adam-robotics' CasADi backend, so the forward dynamics q̈ = M(q)⁻¹(τ − h(q, q̇) − D·q̇) is one SX
expression that CasADi differentiates exactly (IPOPT and fatrop get exact first derivatives).
M⁻¹ is never formed: the expression solves with an LDLᵀ factorization of M. Joints of the URDF
that are not actuated are held at zero. Nothing here knows about plugins: every function takes a
URDF path and plain options, and a bad option raises ``PluginOptionError`` naming it.
"""

from __future__ import annotations

import difflib
import importlib.metadata
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli.contracts import PluginOptionError, PluginUnavailableError

ROBOTS_EXTRA = "pip install 'cacto[robots]'"
PACKAGE_URDF_DIR = Path(__file__).parent / "urdf"
MOVABLE_TYPES = ("revolute", "continuous", "prismatic")
ANGLE_TYPES = ("revolute", "continuous")
EXAMPLE_ROBOT_DATA = "example-robot-data"
EXAMPLE_ROBOT_DATA_ROBOTS = "cmeel.prefix/share/example-robot-data/robots"


def _did_you_mean(name: str, candidates: list[str]) -> str:
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def example_robot_data_dir() -> Path | None:
    """The ``robots`` folder of the installed example-robot-data wheel, or None without it."""
    try:
        dist = importlib.metadata.distribution(EXAMPLE_ROBOT_DATA)
    except importlib.metadata.PackageNotFoundError:
        return None
    folder = Path(str(dist.locate_file(EXAMPLE_ROBOT_DATA_ROBOTS)))
    return folder if folder.is_dir() else None


def resolve_urdf(path: str, key: str = "urdf") -> Path:
    """An absolute path as it is; a relative one inside cacto_plugins/urdf/ or example-robot-data."""
    if not path:
        raise PluginOptionError(key, "must name a URDF file")
    given = Path(path)
    if given.is_absolute():
        if not given.is_file():
            raise PluginOptionError(key, f"file not found: {given}")
        return given
    robots = example_robot_data_dir()
    for folder in (PACKAGE_URDF_DIR, robots):
        if folder is not None and (folder / given).is_file():
            return folder / given
    if robots is None:
        raise PluginOptionError(
            key,
            f"{path} is not among cacto's URDFs ({PACKAGE_URDF_DIR}) and example-robot-data is not "
            f"installed (its robots, e.g. ur_description/urdf/ur5_robot.urdf, need {ROBOTS_EXTRA}); "
            "give an absolute path for a URDF of your own",
        )
    raise PluginOptionError(
        key, f"{path} is neither in {PACKAGE_URDF_DIR} nor in {robots}; give an absolute path"
    )


def adam_missing() -> str:
    """Why the URDF systems cannot be used here ("" when adam-robotics is installed), without
    importing it (that takes a second)."""
    import importlib.util

    if importlib.util.find_spec("adam") is None:
        return f"needs adam-robotics: install the robots extra, {ROBOTS_EXTRA}"
    return ""


def require_adam() -> None:
    """Raise PluginUnavailableError naming the extra when adam-robotics is not installed."""
    try:
        import adam.casadi  # noqa: F401
    except ImportError as exc:
        raise PluginUnavailableError(
            f"needs adam-robotics ({exc}): install the robots extra, {ROBOTS_EXTRA}"
        ) from None


@dataclass(frozen=True)
class UrdfJoint:
    """What the URDF says about one joint."""

    name: str
    kind: str
    parent: str
    child: str
    effort: float | None
    damping: float


@dataclass(frozen=True)
class UrdfDescription:
    """The joints and links of a URDF file."""

    path: Path
    robot: str
    joints: tuple[UrdfJoint, ...]
    links: tuple[str, ...]

    @property
    def movable(self) -> list[str]:
        """Names of the joints that can be actuated, in file order."""
        return [j.name for j in self.joints if j.kind in MOVABLE_TYPES]

    def joint(self, name: str) -> UrdfJoint:
        """The joint called ``name`` (KeyError if absent)."""
        return {j.name: j for j in self.joints}[name]

    @property
    def leaves(self) -> list[str]:
        """Links that are no joint's parent (the tips of the kinematic tree)."""
        parents = {j.parent for j in self.joints}
        return [link for link in self.links if link not in parents]


@lru_cache(maxsize=16)
def read_urdf(path: Path) -> UrdfDescription:
    """Parse a URDF's joints and links (no meshes are read)."""
    from urdf_parser_py.urdf import URDF

    try:
        model = URDF.from_xml_string(path.read_bytes())
    except Exception as exc:  # urdf_parser_py raises bare exceptions on malformed XML
        raise PluginOptionError("urdf", f"{path}: not a readable URDF ({exc})") from None
    joints = []
    for joint in model.joints:
        effort = None
        if joint.limit is not None and joint.limit.effort is not None:
            effort = float(joint.limit.effort)
        damping = 0.0
        if joint.dynamics is not None and joint.dynamics.damping is not None:
            damping = float(joint.dynamics.damping)
        joints.append(UrdfJoint(joint.name, joint.type, joint.parent, joint.child, effort, damping))
    return UrdfDescription(path, model.name, tuple(joints), tuple(link.name for link in model.links))


def select_joints(description: UrdfDescription, names: list[str], key: str = "joints") -> list[str]:
    """The actuated joints: ``names`` checked against the URDF, or every movable joint when empty."""
    if not names:
        movable = description.movable
        if not movable:
            raise PluginOptionError(key, f"{description.path.name} has no movable joint")
        return movable
    known = [j.name for j in description.joints]
    for name in names:
        if not isinstance(name, str) or name not in known:
            raise PluginOptionError(
                key,
                f"unknown joint {name!r} in {description.path.name}{_did_you_mean(str(name), known)} "
                f"(movable joints: {', '.join(description.movable)})",
            )
        kind = description.joint(name).kind
        if kind not in MOVABLE_TYPES:
            raise PluginOptionError(
                key, f"joint {name!r} is {kind}; actuated joints must be one of {', '.join(MOVABLE_TYPES)}"
            )
    if len(set(names)) != len(names):
        raise PluginOptionError(key, f"names a joint twice: {names}")
    return list(names)


def check_frame(description: UrdfDescription, frame: str, key: str = "end_effector") -> str:
    """``frame`` if it is a link of the URDF; empty means the single tip link of the tree."""
    if not frame:
        leaves = description.leaves
        if len(leaves) != 1:
            raise PluginOptionError(
                key, f"{description.path.name} has several tip links ({', '.join(leaves)}): name one"
            )
        return leaves[0]
    if frame not in description.links:
        links = list(description.links)
        raise PluginOptionError(
            key,
            f"unknown frame {frame!r} in {description.path.name}{_did_you_mean(frame, links)} "
            f"(links: {', '.join(links)})",
        )
    return frame


@lru_cache(maxsize=16)
def _kinematics(path: Path, joints: tuple[str, ...], gravity: tuple[float, float, float]) -> Any:
    require_adam()
    from adam.casadi import KinDynComputations

    # adam's default gravity is -9.80665; the caller's value (Pinocchio's -9.81 by default) wins.
    return KinDynComputations(str(path), list(joints), gravity=np.array([*gravity, 0.0, 0.0, 0.0]))


def solve_symmetric_positive_definite(matrix: Any, rhs: Any) -> Any:
    """x with matrix·x = rhs through an LDLᵀ factorization written out in SX (no pivoting: the
    matrix is symmetric positive definite). For the UR5 its expression and Hessian are about a
    quarter smaller than ``ca.solve``'s (symbolic QR), which is what TO evaluates every iteration."""
    n = matrix.shape[0]
    lower = [[None] * n for _ in range(n)]
    diagonal = [None] * n
    for j in range(n):
        diagonal[j] = matrix[j, j] - sum((lower[j][k] ** 2 * diagonal[k] for k in range(j)), 0)
        for i in range(j + 1, n):
            off = matrix[i, j] - sum((lower[i][k] * lower[j][k] * diagonal[k] for k in range(j)), 0)
            lower[i][j] = off / diagonal[j]
    forward = [None] * n
    for i in range(n):
        forward[i] = rhs[i] - sum((lower[i][k] * forward[k] for k in range(i)), 0)
    solution = [None] * n
    for i in reversed(range(n)):
        tail = sum((lower[k][i] * solution[k] for k in range(i + 1, n)), 0)
        solution[i] = forward[i] / diagonal[i] - tail
    return ca.vertcat(*solution)


@lru_cache(maxsize=16)
def forward_dynamics(
    path: Path,
    joints: tuple[str, ...],
    gravity: tuple[float, float, float],
    damping: tuple[float, ...],
) -> ca.Function:
    """(q, q̇, τ) -> q̈ = M(q)⁻¹(τ − h(q, q̇) − diag(damping)·q̇) for the fixed-base robot."""
    kindyn = _kinematics(path, joints, gravity)
    n = len(joints)
    q, v, tau = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("tau", n)
    base = ca.SX.eye(4)
    # adam models a floating base: with the base fixed (identity pose, zero velocity and
    # acceleration) the joint rows of M ν̇ + h = [0; τ] are the fixed-base dynamics.
    mass_matrix = kindyn.mass_matrix(base, q)[6:, 6:]
    bias = kindyn.bias_force(base, q, ca.SX.zeros(6), v)[6:]
    rhs = tau - bias - ca.DM(np.asarray(damping, dtype=float)) * v
    acceleration = solve_symmetric_positive_definite(mass_matrix, rhs)
    return ca.Function("forward_dynamics", [q, v, tau], [acceleration], ["q", "v", "tau"], ["a"])


@lru_cache(maxsize=16)
def frame_position(path: Path, joints: tuple[str, ...], frame: str) -> ca.Function:
    """q -> the world position (3×1) of a link frame."""
    kindyn = _kinematics(path, joints, (0.0, 0.0, 0.0))
    q = ca.SX.sym("q", len(joints))
    transform = kindyn.forward_kinematics(frame, ca.SX.eye(4), q)
    return ca.Function("frame_position", [q], [transform[0:3, 3]], ["q"], ["p"])
