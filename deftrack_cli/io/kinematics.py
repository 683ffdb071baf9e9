"""Forward kinematics of a URDF's serial chain, vectorised over samples: the tool pose from joint states.

Most ros2_control recordings log only ``sensor_msgs/JointState``.  ``--urdf FILE|NAME`` (``NAME``:
``kuka_iiwa`` or ``franka_panda``, the URDFs that pybullet_data ships) and ``--tip-link LINK``
turn the joint positions into the pose of the tip link in the URDF's root frame.  The URDF is
parsed here with the standard library (no pybullet): joints of type revolute, continuous,
prismatic and fixed, each ``T = Trans(xyz) · Rot(rpy) · motion(q)`` with URDF's fixed-axis
roll-pitch-yaw ``Rot = Rz(yaw)·Ry(pitch)·Rx(roll)`` and the motion a rotation about (revolute) or
a translation along (prismatic) the joint's unit ``axis``.  Every joint is applied to all N
samples at once ((N, 3, 3) rotations, (N, 3) positions).

Logs written by ``deftrack simulate`` record their URDF, tool link and tool offset in the metadata
(``deftrack.urdf``, ``deftrack.tool_link``, ``deftrack.tool_offset_xyz_m``,
``deftrack.tool_offset_rpy_rad``); without ``--tip-link`` that tool link and offset are used.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ElementTree
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from deftrack_cli.errors import ConfigError, MissingStreamError
from deftrack_cli.model import POSE_COLUMNS, POSE_UNITS, FloatArray, Role, Run, Stream

BUNDLED = {"kuka_iiwa": "kuka_iiwa/model.urdf", "franka_panda": "franka_panda/panda.urdf"}
MOVABLE = ("revolute", "continuous", "prismatic")
META_URDF, META_TOOL_LINK = "deftrack.urdf", "deftrack.tool_link"
META_TOOL_XYZ, META_TOOL_RPY = "deftrack.tool_offset_xyz_m", "deftrack.tool_offset_rpy_rad"


@dataclass(frozen=True)
class Joint:
    """One URDF joint: origin (xyz [m], rpy [rad]) in its parent link, unit axis in its own frame."""

    name: str
    kind: str  # revolute, continuous, prismatic, fixed
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]


@dataclass(frozen=True)
class Robot:
    """The joints of a URDF (by child link) and where it came from."""

    source: str
    joints: Mapping[str, Joint]  # child link -> the joint that moves it
    links: tuple[str, ...]

    @property
    def root(self) -> str:
        roots = [link for link in self.links if link not in self.joints]
        return roots[0]

    def children(self, link: str) -> list[str]:
        return [j.child for j in self.joints.values() if j.parent == link]

    def chain(self, tip: str) -> list[Joint]:
        """The joints from the root to ``tip``, root first."""
        out: list[Joint] = []
        link = tip
        while link in self.joints:
            joint = self.joints[link]
            out.append(joint)
            link = joint.parent
        return out[::-1]

    def default_tip(self) -> tuple[str, str]:
        """The end of the chain from the root: down while a link has one child; (link, why)."""
        link = self.root
        while True:
            kids = self.children(link)
            if len(kids) == 1:
                link = kids[0]
                continue
            if kids:
                return link, f"the end of the URDF's chain before it branches into {', '.join(sorted(kids))}"
            return link, "the end of the URDF's chain"


def urdf_path(spec: str) -> Path:
    """A URDF file, or ``kuka_iiwa`` / ``franka_panda``: the URDF pybullet_data ships.

    Raises
    ------
    ConfigError
        Neither a file nor a known name.
    """
    path = Path(spec).expanduser()
    if path.is_file():
        return path
    if spec in BUNDLED:
        import importlib.util

        found = importlib.util.find_spec("pybullet_data")  # the data folder only; pybullet is not imported
        locations = list(found.submodule_search_locations or []) if found is not None else []
        for where in locations:
            candidate = Path(where) / BUNDLED[spec]
            if candidate.is_file():
                return candidate
        raise ConfigError(f"--urdf {spec}: pybullet_data (installed with pybullet) is not available, so its "
                          f"{BUNDLED[spec]} cannot be found; pass the URDF file instead")
    raise ConfigError(f"--urdf {spec}: no such file, and not one of the bundled names ({', '.join(BUNDLED)})")


def _floats(text: str | None, default: tuple[float, float, float], what: str) -> tuple[float, float, float]:
    if text is None:
        return default
    parts = text.split()
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{what}: {text!r} is not three numbers")
    return values[0], values[1], values[2]


def load_urdf(spec: str) -> Robot:
    """Parse a URDF (file or bundled name) into its joints.

    Raises
    ------
    ConfigError
        Not XML, not a URDF tree (a link with two parents, no single root), unknown joint types.
    """
    path = urdf_path(spec)
    try:
        root = ElementTree.parse(path).getroot()
    except (ElementTree.ParseError, OSError) as err:
        raise ConfigError(f"--urdf {spec}: {path} is not a readable URDF ({err})") from err
    if root.tag != "robot":
        raise ConfigError(f"--urdf {spec}: {path} is not a URDF (its root element is <{root.tag}>, not <robot>)")
    links = tuple(str(link.get("name")) for link in root.findall("link"))
    joints: dict[str, Joint] = {}
    for element in root.findall("joint"):
        name, kind = str(element.get("name")), str(element.get("type"))
        parent, child = element.find("parent"), element.find("child")
        if parent is None or child is None:
            raise ConfigError(f"--urdf {spec}: joint {name!r} has no parent or child link")
        if kind not in (*MOVABLE, "fixed"):
            raise ConfigError(f"--urdf {spec}: joint {name!r} is of type {kind!r}; only revolute, continuous, "
                              "prismatic and fixed joints are supported")
        origin, axis_el = element.find("origin"), element.find("axis")
        xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0), f"joint {name} origin xyz")
        rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0), f"joint {name} origin rpy")
        axis = _floats(axis_el.get("xyz") if axis_el is not None else None, (1.0, 0.0, 0.0), f"joint {name} axis")
        norm = math.sqrt(sum(a * a for a in axis))
        if kind in MOVABLE and norm < 1e-12:
            raise ConfigError(f"--urdf {spec}: joint {name!r} has a zero axis")
        unit = (axis[0] / norm, axis[1] / norm, axis[2] / norm) if norm else axis
        child_link = str(child.get("link"))
        if child_link in joints:
            raise ConfigError(f"--urdf {spec}: link {child_link!r} has two parent joints; a URDF is a tree")
        joints[child_link] = Joint(name, kind, str(parent.get("link")), child_link, xyz, rpy, unit)
    roots = [link for link in links if link not in joints]
    if len(roots) != 1:
        raise ConfigError(f"--urdf {spec}: expected one root link, found {len(roots)} ({', '.join(roots)})")
    return Robot(str(path), joints, links)


def rpy_matrix(rpy: Sequence[float]) -> FloatArray:
    """URDF fixed-axis roll, pitch, yaw -> (3, 3) Rz(yaw)·Ry(pitch)·Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _axis_rotations(axis: Sequence[float], angle_rad: FloatArray) -> FloatArray:
    """(N, 3, 3) rotations by ``angle_rad`` (N,) about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    s, c = np.sin(angle_rad), np.cos(angle_rad)
    out: FloatArray = np.eye(3) + s[:, None, None] * k + (1.0 - c)[:, None, None] * (k @ k)
    return out


def forward_kinematics(chain: Sequence[Joint], q: FloatArray, offset_xyz: Sequence[float] = (0.0, 0.0, 0.0),
                       offset_rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[FloatArray, FloatArray]:
    """Tip pose in the root frame for every sample.

    Parameters
    ----------
    chain : joints from the root to the tip (:meth:`Robot.chain`)
    q : (N, M) joint positions [rad or m] of the chain's M movable joints, in chain order
    offset_xyz, offset_rpy : a fixed tool frame on the tip link [m], [rad]

    Returns
    -------
    position_m : (N, 3), rotation : (N, 3, 3) base-from-tip
    """
    n = len(q)
    position = np.zeros((n, 3))
    rotation = np.tile(np.eye(3), (n, 1, 1))
    k = 0
    for joint in chain:
        position = position + rotation @ np.asarray(joint.xyz)
        rotation = rotation @ rpy_matrix(joint.rpy)
        if joint.kind in ("revolute", "continuous"):
            rotation = rotation @ _axis_rotations(joint.axis, q[:, k])
            k += 1
        elif joint.kind == "prismatic":
            position = position + np.einsum("nij,j->ni", rotation, np.asarray(joint.axis)) * q[:, k:k + 1]
            k += 1
    position = position + rotation @ np.asarray(offset_xyz, dtype=np.float64)
    rotation = rotation @ rpy_matrix(offset_rpy)
    return position, rotation


def _vector(text: str, key: str) -> tuple[float, float, float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3:
        raise ConfigError(f"log metadata {key}={text!r} is not three numbers")
    return values[0], values[1], values[2]


def pose_from_joint_states(run: Run, urdf: str, tip_link: str | None = None) -> Run:
    """``run`` with its pose computed from its joint states by forward kinematics of ``urdf``.

    The tip is ``tip_link``, else the tool link the log's metadata names (with its tool offset),
    else the end of the URDF's chain.  A measured pose stream the log had is kept as another stream.

    Raises
    ------
    MissingStreamError
        No joint states, or joints of the chain missing from them.
    ConfigError
        A bad URDF or an unknown tip link.
    """
    from deftrack_cli.io.cleanup import matrix_to_quaternion

    joints_stream = run.get(Role.JOINT_STATES)
    if joints_stream is None or len(joints_stream) == 0:
        raise MissingStreamError(f"{run.source}: --urdf needs joint states (sensor_msgs/JointState), but the log "
                                 "has none")
    robot = load_urdf(urdf)
    notes: list[str] = []
    offset_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    meta_tool = run.metadata.get(META_TOOL_LINK, "")
    if tip_link is not None:
        if tip_link not in robot.links:
            raise ConfigError(f"--tip-link {tip_link}: {robot.source} has no such link (links: "
                              f"{', '.join(robot.links)})")
        tip, why = tip_link, "--tip-link"
    elif meta_tool and meta_tool in robot.links:
        tip = meta_tool
        offset_xyz = _vector(run.metadata.get(META_TOOL_XYZ, "0,0,0"), META_TOOL_XYZ)
        offset_rpy = _vector(run.metadata.get(META_TOOL_RPY, "0,0,0"), META_TOOL_RPY)
        xyz_text, rpy_text = (", ".join(f"{v:g}" for v in vec) for vec in (offset_xyz, offset_rpy))
        why = f"the log's metadata ({META_TOOL_LINK}), with its tool offset xyz ({xyz_text}) m, rpy ({rpy_text}) rad"
    else:
        tip, why = robot.default_tip()
    chain = robot.chain(tip)
    movable = [j.name for j in chain if j.kind in MOVABLE]
    columns = {c.rsplit("/", 1)[0]: i for i, c in enumerate(joints_stream.columns) if c.endswith("/position")}
    missing = [name for name in movable if name not in columns]
    if missing:
        raise MissingStreamError(f"{run.source}: --urdf {urdf}: the joint states {joints_stream.topic} have no "
                                 f"position of {', '.join(missing)} (they have {', '.join(columns) or 'none'}); pass "
                                 "the robot's own URDF")
    q = joints_stream.values[:, [columns[name] for name in movable]]
    finite = np.isfinite(q).all(axis=1)
    if not finite.all():
        notes.append(f"pose from joint states: {int((~finite).sum())} joint-state samples without every chain "
                     "joint's position skipped")
    position, rotation = forward_kinematics(chain, q[finite], offset_xyz, offset_rpy)
    values = np.concatenate([position, matrix_to_quaternion(rotation)], axis=1)
    base = run.base_frame or robot.root
    pose = Stream(joints_stream.topic, joints_stream.msg_type, Role.POSE, joints_stream.t_ns[finite], values,
                  POSE_COLUMNS, POSE_UNITS, frame_id=base, time_source=joints_stream.time_source)
    root_note = "" if base == robot.root else f" (its root {robot.root!r} taken as the log's base frame {base!r})"
    shown = f"{urdf} (pybullet_data's {BUNDLED[urdf]})" if urdf in BUNDLED and not Path(urdf).is_file() else \
        robot.source
    over = ", ".join(movable) if len(movable) <= 3 else f"{movable[0]} ... {movable[-1]}"
    notes.append(f"pose from joint states {joints_stream.topic}: forward kinematics of {shown} from "
                 f"{robot.root!r} to the tip link {tip!r} ({why}) over its {len(movable)} joints ({over})"
                 f"{root_note}")
    streams = []
    for s in run.streams:
        if s.role is Role.POSE:
            notes.append(f"{s.topic}: not used as the pose (--urdf takes it from the joint states)")
            streams.append(s.with_role(Role.OTHER))
        else:
            streams.append(s)
    streams.insert(0, pose)
    tool = tip if offset_xyz == (0.0, 0.0, 0.0) and offset_rpy == (0.0, 0.0, 0.0) else f"{tip}+tool"
    return replace(run, streams=tuple(streams), base_frame=base, tool_frame=tool, notes=(*run.notes, *notes))
