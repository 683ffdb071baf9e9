"""Which fields of which message become the pose or the wrench.

``--pose-topic TOPIC:FIELDS`` / ``--wrench-topic TOPIC:FIELDS`` name any numeric fields of any
message whose definition the log embeds (read by :mod:`deftrack_cli.io.ros_fields`).  FIELDS is

* one path to a 16-array: a 4×4 homogeneous transform; its layout is found from the values (the
  row 0 0 0 1 at entries 3, 7, 11, 15 is column-major, at 12-15 row-major) or given with a
  trailing ``:column-major`` / ``:row-major``, and always said in the notes;
* one path to a 7-array or message (``x y z qx qy qz qw``: a Pose, a Transform), 6 values
  (``x y z roll pitch yaw``, ROS RPY) or 3 (a position, identity orientation);
* several paths, taken in that order (``x,y,z,qx,qy,qz,q0``: the 7th is qw), or with their role
  keys (``x=pos.x,...,qw=q0``; also ``roll``, ``pitch``, ``yaw``);
* a number for a ``geometry_msgs/PoseArray``: the pose at that index.

For the wrench: 6 values ``fx fy fz tx ty tz`` or 3 (a force, zero torque), the same ways.  Units
are SI unless ``--units position=mm,angle=deg,force=N,torque=N·mm`` says otherwise.

``franka_msgs/FrankaState`` needs no options: ``O_T_EE`` (the end effector EE in the robot base
frame O, a column-major 4×4) is the pose, ``O_F_ext_hat_K`` (the estimated external wrench on the
stiffness frame K, expressed in O) the wrench.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from deftrack_cli.errors import ConfigError, DataError
from deftrack_cli.io.cleanup import euler_to_quaternion, matrix_to_quaternion
from deftrack_cli.io.ros_fields import Definition, FieldValues, compact_names
from deftrack_cli.io.units import SI_NAMES, unit_override
from deftrack_cli.model import FloatArray, Role

POSE_ARRAY = "geometry_msgs/msg/PoseArray"
POSE_KEYS = ("x", "y", "z", "qx", "qy", "qz", "qw")
EULER_KEYS = ("roll", "pitch", "yaw")
WRENCH_KEYS = ("fx", "fy", "fz", "tx", "ty", "tz")
_LAYOUTS = {"column-major": "column-major", "col-major": "column-major", "col": "column-major",
            "column": "column-major", "colmajor": "column-major", "row-major": "row-major", "row": "row-major",
            "rowmajor": "row-major"}
FRANKA_BASE, FRANKA_TOOL = "O", "EE"  # libfranka's names: robot base frame O, end effector EE


@dataclass(frozen=True)
class FieldSpec:
    """Fields of one topic that make one stream.

    paths : field paths in the order given; keys : their role keys when given (``x=...``), else ""
    layout : "column-major", "row-major" or "" (found from the values) for a 4×4 transform
    frame_id : frame the values are in when the message does not say (FrankaState: O)
    tool_frame : the pose's child frame when the message does not say (FrankaState: EE)
    origin : what asked for it, for the notes (``--pose-topic``, ``FrankaState``)
    """

    topic: str
    role: Role
    paths: tuple[str, ...]
    keys: tuple[str, ...]
    layout: str = ""
    frame_id: str = ""
    tool_frame: str = ""
    origin: str = ""

    @property
    def text(self) -> str:
        fields = ",".join(f"{k}={p}" if k else p for k, p in zip(self.keys, self.paths, strict=True))
        return f"{self.topic}:{fields}" + (f":{self.layout}" if self.layout else "")


def parse_topic_option(text: str | None, flag: str, role: Role) -> tuple[str | None, FieldSpec | None]:
    """``--pose-topic`` value -> (topic, spec); the spec is None for a plain topic name.

    Raises
    ------
    ConfigError
        Empty fields, an unknown role key or layout word.
    """
    if text is None:
        return None, None
    topic, sep, rest = text.partition(":")
    topic = topic.strip()
    if not sep:
        return topic, None
    if not topic:
        raise ConfigError(f"{flag} {text!r}: no topic before the ':'; use TOPIC:FIELDS")
    layout = ""
    fields_text, sep2, layout_text = rest.partition(":")
    if sep2:
        word = layout_text.strip().lower()
        if word not in _LAYOUTS:
            raise ConfigError(f"{flag} {text!r}: {layout_text!r} is not a matrix layout; use column-major or "
                              "row-major")
        layout = _LAYOUTS[word]
    items = [item.strip() for item in fields_text.split(",")]
    if not fields_text.strip() or not all(items):
        raise ConfigError(f"{flag} {text!r}: name the fields after the ':' separated by commas, "
                          "e.g. TOPIC:x,y,z,qx,qy,qz,qw")
    if len(items) == 1 and items[0].isdigit():
        if role is Role.WRENCH:
            raise ConfigError(f"{flag} {text!r}: an index selects a pose of a PoseArray; name the wrench's fields")
        return topic, FieldSpec(topic, role, (f"poses[{int(items[0])}]",), ("",), layout, origin=flag)
    allowed = (*POSE_KEYS, *EULER_KEYS) if role is not Role.WRENCH else WRENCH_KEYS
    keys, paths = [], []
    for item in items:
        key, eq, path = item.partition("=")
        if eq:
            key = key.strip()
            if key not in allowed:
                raise ConfigError(f"{flag} {text!r}: unknown key {key!r}; use {', '.join(allowed)}")
            keys.append(key)
            paths.append(path.strip())
        else:
            keys.append("")
            paths.append(item)
    if any(keys) and not all(keys):
        raise ConfigError(f"{flag} {text!r}: give every field a key (x=..., y=...) or none")
    return topic, FieldSpec(topic, role, tuple(paths), tuple(keys), layout, origin=flag)


def is_franka_state(msg_type: str) -> bool:
    return msg_type.rsplit("/", 1)[-1] in ("FrankaState", "FrankaRobotState") and msg_type.startswith("franka_msgs/")


def franka_specs(topic: str, defn: Definition) -> tuple[FieldSpec | None, FieldSpec | None]:
    """Pose (O_T_EE) and wrench (O_F_ext_hat_K) of a FrankaState, in whatever form its version has them."""
    root = dict(defn.types.get(defn.msg_type, ()))
    by_lower = {name.lower(): name for name in root}

    def path_of(name: str, inner: str) -> str | None:
        actual = by_lower.get(name)
        if actual is None:
            return None
        node = root[actual]
        if node[0] == "name":  # franka_ros2: a PoseStamped / WrenchStamped
            sub = dict(defn.types.get(node[1], ()))
            return f"{actual}.{inner}" if inner in sub else actual
        return actual

    pose_path, wrench_path = path_of("o_t_ee", "pose"), path_of("o_f_ext_hat_k", "wrench")
    pose = None if pose_path is None else FieldSpec(topic, Role.POSE, (pose_path,), ("",), "column-major",
                                                    FRANKA_BASE, FRANKA_TOOL, "FrankaState")
    wrench = None if wrench_path is None else FieldSpec(topic, Role.WRENCH, (wrench_path,), ("",), "",
                                                        FRANKA_BASE, "", "FrankaState")
    return pose, wrench


def _factor(units: Mapping[str, str], family: str) -> tuple[float, str]:
    found = unit_override(units, family)
    return found if found is not None else (1.0, SI_NAMES[family])


def _names(fv: FieldValues, cols: Sequence[int]) -> str:
    return compact_names([fv.names[i] for i in cols])


def _keyed(spec: FieldSpec, fv: FieldValues, what: str) -> dict[str, int]:
    """Role key -> column, for specs with keys (each path must be one value) or positional ones."""
    if not any(spec.keys):
        return {}
    if len(fv.names) != len(spec.paths):
        raise ConfigError(f"{spec.origin} {spec.text}: with keys, each field must be one number, but they give "
                          f"{len(fv.names)} values ({', '.join(fv.names[:8])}); index arrays, e.g. x=pos[0]")
    return {k: i for i, k in enumerate(spec.keys)}


def pose_values(spec: FieldSpec, fv: FieldValues, units: Mapping[str, str], notes: list[str]) -> FloatArray:
    """(N, 7) x y z [m] qx qy qz qw from the fields of ``spec``; notes say what was read how.

    Raises
    ------
    ConfigError, DataError
        Fields that are not a pose (wrong count, not a homogeneous transform).
    """
    what = f"{spec.role.value} {spec.topic}"
    values = fv.values
    n, k = values.shape
    length, length_unit = _factor(units, "length")
    unit_text = f" in {length_unit}, converted to m" if length != 1.0 else " in m"
    keyed = _keyed(spec, fv, what)
    out = np.empty((n, 7))
    if keyed:
        missing = [c for c in ("x", "y", "z") if c not in keyed]
        if missing:
            raise ConfigError(f"{spec.origin} {spec.text}: no field for {', '.join(missing)}")
        pos_cols = [keyed[c] for c in ("x", "y", "z")]
        quat_cols = [keyed[c] for c in ("qx", "qy", "qz", "qw") if c in keyed]
        euler_cols = [keyed[c] for c in EULER_KEYS if c in keyed]
        layout_k = 7 if len(quat_cols) == 4 else 6 if len(euler_cols) == 3 else 3
        if len(quat_cols) not in (0, 4) or len(euler_cols) not in (0, 3) or (quat_cols and euler_cols):
            raise ConfigError(f"{spec.origin} {spec.text}: give all four of qx, qy, qz, qw, or roll, pitch, yaw, "
                              "or no orientation")
        order = pos_cols + (quat_cols or euler_cols)
    elif k == 16:
        return _matrix_pose(spec, fv, length, unit_text, notes)
    elif k in (7, 6, 3):
        layout_k, order = k, list(range(k))
    else:
        raise ConfigError(f"{spec.origin} {spec.text}: the fields give {k} values ({', '.join(fv.names[:8])}"
                          f"{', ...' if k > 8 else ''}); a pose needs 16 (a 4×4 transform), 7 (x y z qx qy qz qw), "
                          "6 (x y z roll pitch yaw) or 3 (x y z)")
    out[:, 0:3] = values[:, order[0:3]] * length
    notes.append(f"{what}: position from {_names(fv, order[0:3])}{unit_text}")
    _check_size(what, out[:, 0:3], units, notes)
    if layout_k == 7:
        out[:, 3:7] = values[:, order[3:7]]
        notes.append(f"{what}: quaternion x, y, z, w from {_names(fv, order[3:7])}")
    elif layout_k == 6:
        angle, angle_unit = _factor(units, "angle")
        angles = values[:, order[3:6]] * angle
        finite = np.isfinite(angles).all(axis=1)
        out[:, 3:7] = np.nan
        out[finite, 3:7] = euler_to_quaternion(angles[finite])
        notes.append(f"{what}: orientation from roll, pitch, yaw = {_names(fv, order[3:6])} in {angle_unit} as "
                     "extrinsic x-y-z angles (ROS RPY, R = Rz(yaw)·Ry(pitch)·Rx(roll)), converted to quaternions")
    else:
        out[:, 3:7] = (0.0, 0.0, 0.0, 1.0)
        notes.append(f"{what}: no orientation fields; identity orientation assumed")
    return out


def _check_size(what: str, position_m: FloatArray, units: Mapping[str, str], notes: list[str]) -> None:
    """Positions beyond 5 m with no ``--units`` are most likely millimetres: say so (a warning)."""
    finite = np.abs(position_m[np.isfinite(position_m)])
    peak = float(finite.max()) if finite.size else 0.0
    if "position" not in units and peak > 5.0:
        notes.append(f"warning: {what}: positions reach {peak:.4g} m, large for a robot; if the fields are in mm "
                     "pass --units position=mm")


def _matrix_pose(spec: FieldSpec, fv: FieldValues, length: float, unit_text: str, notes: list[str]) -> FloatArray:
    what = f"{spec.role.value} {spec.topic}"
    values = fv.values
    finite = values[np.isfinite(values).all(axis=1)]

    def bottom_ok(cols: list[int]) -> bool:
        if not len(finite):
            return False
        bottom = finite[:, cols]
        return bool(np.abs(bottom[:, 0:3]).max() < 1e-6) and bool(np.abs(bottom[:, 3] - 1.0).max() < 1e-6)

    col_ok, row_ok = bottom_ok([3, 7, 11, 15]), bottom_ok([12, 13, 14, 15])
    layout = spec.layout
    name = spec.paths[0] if len(spec.paths) == 1 else "the 16 values"
    if layout:
        if not (col_ok if layout == "column-major" else row_ok):
            entries = "3, 7, 11, 15" if layout == "column-major" else "12, 13, 14, 15"
            raise DataError(f"{what}: the 16 values of {name} are not a homogeneous transform in {layout} order "
                            f"(entries {entries} are not 0, 0, 0, 1); check the layout")
        why = "FrankaState's O_T_EE is column-major" if spec.origin == "FrankaState" else f"as given ({spec.text})"
    elif col_ok and not row_ok:
        layout, why = "column-major", "its entries 3, 7, 11, 15 are 0, 0, 0, 1"
    elif row_ok and not col_ok:
        layout, why = "row-major", "its entries 12, 13, 14, 15 are 0, 0, 0, 1"
    elif col_ok and row_ok:
        raise ConfigError(f"{spec.origin} {spec.text}: the 4×4 transform {name} has no translation, so its layout "
                          "cannot be told from the values; add :column-major or :row-major")
    else:
        raise DataError(f"{what}: the 16 values of {name} are not a 4×4 homogeneous transform (no row 0 0 0 1 in "
                        "either layout); name other fields")
    matrix = values.reshape(-1, 4, 4)
    if layout == "column-major":
        matrix = matrix.transpose(0, 2, 1)
    out = np.full((len(values), 7), np.nan)
    ok = np.isfinite(values).all(axis=1)
    out[ok, 0:3] = matrix[ok, 0:3, 3] * length
    out[ok, 3:7] = matrix_to_quaternion(matrix[ok, 0:3, 0:3]) if ok.any() else np.zeros((0, 4))
    notes.append(f"{what}: pose from the 4×4 transform {name}, read {layout} because {why}; position{unit_text}")
    _check_size(what, out[:, 0:3], {"position": "given"} if length != 1.0 else {}, notes)
    return out


def wrench_values(spec: FieldSpec, fv: FieldValues, units: Mapping[str, str], notes: list[str]) -> FloatArray:
    """(N, 6) fx fy fz [N] tx ty tz [N·m] from the fields of ``spec``.

    Raises
    ------
    ConfigError
        Not 6 or 3 values.
    """
    what = f"wrench {spec.topic}"
    values = fv.values
    n, k = values.shape
    keyed = _keyed(spec, fv, what)
    if keyed:
        missing = [c for c in ("fx", "fy", "fz") if c not in keyed]
        torques = [c for c in ("tx", "ty", "tz") if c in keyed]
        if missing or len(torques) not in (0, 3):
            raise ConfigError(f"{spec.origin} {spec.text}: give fx, fy, fz and all or none of tx, ty, tz")
        order = [keyed[c] for c in ("fx", "fy", "fz", *torques)]
    elif k in (6, 3):
        order = list(range(k))
    else:
        raise ConfigError(f"{spec.origin} {spec.text}: the fields give {k} values ({', '.join(fv.names[:8])}"
                          f"{', ...' if k > 8 else ''}); a wrench needs 6 (fx fy fz tx ty tz) or 3 (fx fy fz)")
    force, force_unit = _factor(units, "force")
    torque, torque_unit = _factor(units, "torque")
    out = np.zeros((n, 6))
    out[:, 0:3] = values[:, order[0:3]] * force
    conv = ", converted to N" if force != 1.0 else ""
    notes.append(f"{what}: force from {_names(fv, order[0:3])} in {force_unit}{conv}")
    if len(order) == 6:
        out[:, 3:6] = values[:, order[3:6]] * torque
        conv = ", converted to N·m" if torque != 1.0 else ""
        notes.append(f"{what}: torque from {_names(fv, order[3:6])} in {torque_unit}{conv}")
    else:
        notes.append(f"{what}: no torque fields; zero torque assumed")
    return out

