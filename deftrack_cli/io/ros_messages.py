"""ROS message types <-> canonical streams, shared by the MCAP, ROS 1 bag and ROS 2 bag readers and writers.

Reading happens in two steps.  A format reader collects, per topic, the raw messages (or decoded
JSON dicts) and their log times into :class:`TopicData`; :func:`build_run` then decodes the types
deftrack understands, picks one topic per role (auto-detected from type and name, or the
``--pose-topic`` / ``--wrench-topic`` / ``--cmd-topic`` overrides), chooses header stamps or log
time, and applies the shared clean-up of :mod:`deftrack_cli.io.cleanup`.  Every assumption lands
in ``Run.notes``.

Writing is the inverse: :func:`encode_run` turns each stream of a run into the message type of
its role (PoseStamped, WrenchStamped, JointState, Vector3Stamped, String, Float64), one batch per
topic and no object per message: the fixed layouts and JointState as
:class:`~deftrack_cli.io.fast.batches.Templated` (one message layout, its stamps and doubles), Strings
from a table of the labels (:class:`~deftrack_cli.io.fast.batches.Packed`).  The bytes are those of
rosbags' serialiser (:func:`encode_joint_states_reference`, tests/io/test_write_fast.py).

Run metadata travels as: an MCAP metadata record named ``deftrack``; ROS 2 bag ``custom_data``;
in ROS 1 bags a ``/deftrack/metadata`` std_msgs/String topic holding one JSON object
``{"key": "value", ...}`` (the last message wins).  The writers also store the run's frames
under the reserved keys ``deftrack.io.base_frame`` / ``deftrack.io.tool_frame``; readers take them
out of the metadata again.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from deftrack_cli.errors import ConfigError, LogError, MissingStreamError, OutputError
from deftrack_cli.io import ros_objects, tf_tree
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.cleanup import clean_samples, express_wrench_in_base, normalise_quaternions, offset_warning
from deftrack_cli.io.fast import codec
from deftrack_cli.io.fast.batches import Batch, Encoding, Packed, Templated
from deftrack_cli.io.ros_fields import Definition, FieldError, numeric_fields, parse_definition, read_binary, read_json
from deftrack_cli.io.ros_select import (
    POSE_ARRAY,
    FieldSpec,
    franka_specs,
    is_franka_state,
    parse_topic_option,
    pose_values,
    wrench_values,
)
from deftrack_cli.model import (
    PHASE_LABELS,
    POSE_COLUMNS,
    POSE_UNITS,
    VECTOR_COLUMNS,
    WRENCH_COLUMNS,
    WRENCH_UNITS,
    FloatArray,
    IntArray,
    Role,
    Run,
    Stream,
    handed_over,
)
from deftrack_cli.progress import decoding_topic

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE = "geometry_msgs/msg/Pose"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF1_MESSAGE = "tf/msg/tfMessage"  # ROS 1 before tf2: the same array of TransformStamped
TF_TYPES = (TF_MESSAGE, TF1_MESSAGE)
ODOMETRY = "nav_msgs/msg/Odometry"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
WRENCH = "geometry_msgs/msg/Wrench"
JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT64 = "std_msgs/msg/Float64"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
STRING = "std_msgs/msg/String"

POSE_TYPES = (POSE_STAMPED, ODOMETRY, TRANSFORM_STAMPED, TF_MESSAGE, TF1_MESSAGE, POSE)  # preference order
WRENCH_TYPES = (WRENCH_STAMPED, WRENCH)
SUPPORTED_TYPES = frozenset((*POSE_TYPES, *WRENCH_TYPES, JOINT_STATE, FLOAT64, VECTOR3_STAMPED, STRING))

METADATA_TOPIC = "/deftrack/metadata"
METADATA_RECORD = "deftrack"
FRAME_KEYS = ("deftrack.io.base_frame", "deftrack.io.tool_frame")

CANONICAL_TOPICS: dict[Role, str] = {
    Role.POSE: "/robot/tcp_pose",
    Role.WRENCH: "/robot/wrench",
    Role.CMD_POSE: "/robot/cmd_pose",
    Role.JOINT_STATES: "/robot/joint_states",
    Role.TRUTH_STIFFNESS: "/deftrack/truth/stiffness",
    Role.TRUTH_DAMPING: "/deftrack/truth/damping",
    Role.TRUTH_PHASE: "/deftrack/truth/phase",
}
_TRUTH_TOPICS = {
    "/deftrack/truth/stiffness": (VECTOR3_STAMPED, Role.TRUTH_STIFFNESS, "N/m"),
    "/deftrack/truth/damping": (VECTOR3_STAMPED, Role.TRUTH_DAMPING, "N·s/m"),
    "/deftrack/truth/phase": (STRING, Role.TRUTH_PHASE, ""),
}
_CMD_NAME = re.compile(r"cmd|command|desired|goal|ref", re.IGNORECASE)
_TOOL_TOKENS = ("tcp", "tool", "ee", "eef", "end_effector", "endeffector", "flange", "hand", "gripper")
HEADER_MARGIN_NS = 60 * 1_000_000_000  # header stamps may lead/lag the recording clock by this much
WALL_CLOCK_NS = 946_684_800 * 1_000_000_000  # 2000-01-01: log times after it are wall clock


def normalise_type(name: str) -> str:
    """``geometry_msgs/PoseStamped`` and ``geometry_msgs/msg/PoseStamped`` -> the ROS 2 spelling."""
    parts = name.strip("/").split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def same_topic(a: str, b: str) -> bool:
    return a.strip("/") == b.strip("/")


@dataclass(frozen=True)
class Decoded:
    """Decoded content of one topic (or of one TF child frame).

    stamp_ns : (N,) int64 header stamps, 0 where the message has none
    values : (N, C) float64 in SI units
    rows : (N,) int64 index of the message each row came from (TF has several rows per message)
    """

    stamp_ns: IntArray
    values: FloatArray
    columns: tuple[str, ...]
    units: tuple[str, ...]
    frame_id: str = ""
    child_frame_id: str = ""
    labels: tuple[str, ...] = ()
    has_header: bool = True
    rows: IntArray | None = None
    notes: tuple[str, ...] = ()
    frame_ids_vary: bool = False


@dataclass
class TopicData:
    """What a format reader collected for one topic: log times and raw or JSON-decoded messages.

    ``msgdef`` / ``msgdef_format``: the message definition the log embeds (``ros1msg``, ``ros2msg``,
    ``ros2idl``, ``jsonschema``), used for the fields of types deftrack does not convert itself.
    ``wanted``: collect the messages of this topic although deftrack does not convert its type (a
    FrankaState, a topic named with ``--pose-topic TOPIC:FIELDS``); see :func:`new_topic`.
    """

    topic: str
    msg_type: str
    log_ns: Any = field(default_factory=list)  # list[int] or (N,) int64 array
    raws: list[Any] = field(default_factory=list)  # bytes (CDR / ROS 1) or dicts (JSON); empty if unsupported
    encoding: str = "cdr"  # "cdr", "ros1" or "json"
    pieces: list[Packed] = field(default_factory=list)  # raw messages cut from chunks (scanners)
    msgdef: str = ""
    msgdef_format: str = ""
    wanted: bool = False

    @property
    def supported(self) -> bool:
        """Its messages are collected: a type deftrack converts, or ``wanted``."""
        return self.wanted or self.msg_type in SUPPORTED_TYPES

    @property
    def converted(self) -> bool:
        """A type deftrack decodes by itself (no definition needed)."""
        return self.msg_type in SUPPORTED_TYPES

    @property
    def has_messages(self) -> bool:
        """Message content was collected (``raws`` or ``pieces``)."""
        return bool(self.raws) or any(len(p) for p in self.pieces)

    def messages(self) -> list[Any]:
        """The raw messages as Packed batches (JSON: the messages one by one), in collection order."""
        if self.encoding == "json":
            return [m for p in self.pieces for m in p.to_list()] + list(self.raws)
        return [p for p in self.pieces if len(p)] + ([Packed.from_bytes(self.raws)] if self.raws else [])


def field_topics(options: ReadOptions | None) -> list[str]:
    """Topics named with ``TOPIC:FIELDS`` in the topic options (their messages are collected whatever their type)."""
    if options is None:
        return []
    names = (options.pose_topic, options.wrench_topic, options.cmd_topic)
    return [n.partition(":")[0].strip() for n in names if n]


def collects(topic: str, msg_type: str, options: ReadOptions | None) -> bool:
    """Whether a reader keeps the messages of a topic (log times are kept for every topic).

    ``msg_type`` in either spelling (``pkg/Type`` or ``pkg/msg/Type``).
    """
    msg_type = normalise_type(msg_type)
    return msg_type in SUPPORTED_TYPES or is_franka_state(msg_type) or \
        any(same_topic(topic, t) for t in field_topics(options))


def new_topic(topic: str, msg_type: str, encoding: str, options: ReadOptions | None, msgdef: str = "",
              msgdef_format: str = "") -> TopicData:
    """A :class:`TopicData` whose ``wanted`` flag says whether its messages are collected."""
    msg_type = normalise_type(msg_type)
    return TopicData(topic, msg_type, encoding=encoding, msgdef=msgdef, msgdef_format=msgdef_format,
                     wanted=collects(topic, msg_type, options))


# ------------------------------------------------------------------------------------ decoding


def _f(obj: Any, name: str) -> Any:
    """Field of a rosbags message object or of a JSON dict."""
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name, None)


def _num(obj: Any, name: str) -> float:
    value = _f(obj, name)
    return float(value) if value is not None else float("nan")


def _stamp(header: Any) -> int:
    stamp = _f(header, "stamp") if header is not None else None
    if stamp is None:
        return 0
    sec = _f(stamp, "sec")
    if sec is None:
        sec = _f(stamp, "secs")
    nsec = _f(stamp, "nanosec")
    if nsec is None:
        nsec = _f(stamp, "nsec")
    if nsec is None:
        nsec = _f(stamp, "nsecs")
    return int(sec or 0) * 1_000_000_000 + int(nsec or 0)


def _pose_values(pose: Any) -> list[float]:
    pos, ori = _f(pose, "position"), _f(pose, "orientation")
    return [_num(pos, "x"), _num(pos, "y"), _num(pos, "z"),
            _num(ori, "x"), _num(ori, "y"), _num(ori, "z"), _num(ori, "w")]


def _transform_values(tf: Any) -> list[float]:
    tr, rot = _f(tf, "translation"), _f(tf, "rotation")
    return [_num(tr, "x"), _num(tr, "y"), _num(tr, "z"),
            _num(rot, "x"), _num(rot, "y"), _num(rot, "z"), _num(rot, "w")]


def _wrench_values(wrench: Any) -> list[float]:
    force, torque = _f(wrench, "force"), _f(wrench, "torque")
    return [_num(force, "x"), _num(force, "y"), _num(force, "z"),
            _num(torque, "x"), _num(torque, "y"), _num(torque, "z")]


def _vec(v: Any) -> list[float]:
    return [_num(v, "x"), _num(v, "y"), _num(v, "z")]


_FIXED_COLUMNS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    POSE_STAMPED: (POSE_COLUMNS, POSE_UNITS),
    POSE: (POSE_COLUMNS, POSE_UNITS),
    TRANSFORM_STAMPED: (POSE_COLUMNS, POSE_UNITS),
    ODOMETRY: (POSE_COLUMNS, POSE_UNITS),
    WRENCH_STAMPED: (WRENCH_COLUMNS, WRENCH_UNITS),
    WRENCH: (WRENCH_COLUMNS, WRENCH_UNITS),
    VECTOR3_STAMPED: (VECTOR_COLUMNS, ("", "", "")),
    FLOAT64: (("data",), ("",)),
}


def decode_objects(msg_type: str, objs: Sequence[Any]) -> Decoded:
    """Decode rosbags message objects or JSON dicts of a fixed-layout or JointState/String type."""
    n = len(objs)
    if msg_type == JOINT_STATE:
        return _decode_joint_states(objs)
    if msg_type == STRING:
        return _decode_strings([str(_f(o, "data") or "") for o in objs], has_header=False)
    cols, units = _FIXED_COLUMNS[msg_type]
    values = np.empty((n, len(cols)))
    stamps = np.zeros(n, np.int64)
    frame = child = ""
    for i, o in enumerate(objs):
        header = _f(o, "header")
        stamps[i] = _stamp(header)
        if msg_type in (POSE_STAMPED, ODOMETRY):
            pose = _f(o, "pose")
            values[i] = _pose_values(_f(pose, "pose") if msg_type == ODOMETRY else pose)
        elif msg_type == POSE:
            values[i] = _pose_values(o)
        elif msg_type == TRANSFORM_STAMPED:
            values[i] = _transform_values(_f(o, "transform"))
        elif msg_type == WRENCH_STAMPED:
            values[i] = _wrench_values(_f(o, "wrench"))
        elif msg_type == WRENCH:
            values[i] = _wrench_values(o)
        elif msg_type == VECTOR3_STAMPED:
            values[i] = _vec(_f(o, "vector"))
        else:  # FLOAT64
            values[i] = [_num(o, "data")]
    vary = False
    if n:
        frame = str(_f(_f(objs[0], "header"), "frame_id") or "") if _f(objs[0], "header") is not None else ""
        child = str(_f(objs[0], "child_frame_id") or "")
        vary = _f(objs[0], "header") is not None and any(
            str(_f(_f(o, "header"), "frame_id") or "") != frame for o in objs)
    has_header = msg_type not in (POSE, WRENCH, FLOAT64)
    return Decoded(stamps, values, cols, units, frame, child, has_header=has_header, frame_ids_vary=vary)


def _decode_strings(texts: Sequence[str], *, has_header: bool, base: Sequence[str] = ()) -> Decoded:
    labels = list(base)
    index: dict[str, int] = {s: i for i, s in enumerate(labels)}
    values = np.empty((len(texts), 1))
    for i, text in enumerate(texts):
        if text not in index:
            index[text] = len(labels)
            labels.append(text)
        values[i, 0] = index[text]
    return Decoded(np.zeros(len(texts), np.int64), values, ("label",), ("",), labels=tuple(labels),
                   has_header=has_header)


def _decode_joint_states(objs: Sequence[Any]) -> Decoded:
    names: list[str] = []
    fields: dict[str, set[str]] = {}
    per_msg = []
    for o in objs:
        msg_names = [str(x) for x in (_f(o, "name") or [])]
        arrays = {}
        for fld in ("position", "velocity", "effort"):
            arr = _f(o, fld)
            arr = np.asarray(arr if arr is not None else [], dtype=np.float64)
            if len(arr) == len(msg_names) and len(arr):
                arrays[fld] = arr
        for name in msg_names:
            if name not in fields:
                names.append(name)
                fields[name] = set()
            fields[name].update(arrays)
        per_msg.append((msg_names, arrays))
    order = ("position", "velocity", "effort")
    columns = [f"{name}/{fld}" for name in names for fld in order if fld in fields[name]]
    unit_of = {"position": "rad", "velocity": "rad/s", "effort": "N·m"}
    units = [unit_of[c.rsplit("/", 1)[1]] for c in columns]
    col_index = {c: i for i, c in enumerate(columns)}
    values = np.full((len(objs), len(columns)), np.nan)
    stamps = np.zeros(len(objs), np.int64)
    for i, (o, (msg_names, arrays)) in enumerate(zip(objs, per_msg, strict=True)):
        stamps[i] = _stamp(_f(o, "header"))
        for fld, arr in arrays.items():
            idx = [col_index[f"{name}/{fld}"] for name in msg_names]
            values[i, idx] = arr
    frame = str(_f(_f(objs[0], "header"), "frame_id") or "") if objs and _f(objs[0], "header") is not None else ""
    return Decoded(stamps, values, tuple(columns), tuple(units), frame)


def _joint_states_from_arrays(dec: codec.JointStatesDecoded) -> Decoded:
    """Same columns as :func:`_decode_joint_states`: per joint, position / velocity / effort."""
    unit_of = {"position": "rad", "velocity": "rad/s", "effort": "N·m"}
    order = [fld for fld in ("position", "velocity", "effort") if fld in dec.arrays]
    columns = tuple(f"{name}/{fld}" for name in dec.names for fld in order)
    units = tuple(unit_of[fld] for _name in dec.names for fld in order)
    n = len(dec.stamp_ns)
    if not order:
        return Decoded(dec.stamp_ns, np.zeros((n, 0)), (), (), dec.frame_id)
    stacked = np.stack([dec.arrays[fld] for fld in order], axis=2)  # (N, J, F): joint-major columns
    return Decoded(dec.stamp_ns, stacked.reshape(n, -1), columns, units, dec.frame_id)


def _decode_tf(objs: Sequence[Any]) -> dict[str, Decoded]:
    """TFMessage -> one Decoded per child frame (frame_id = its parent), rows index the messages."""
    per_child: dict[str, tuple[str, list[int], list[int], list[list[float]]]] = {}
    for i, o in enumerate(objs):
        for tf in _f(o, "transforms") or []:
            child = str(_f(tf, "child_frame_id") or "").strip("/")
            header = _f(tf, "header")
            parent = str(_f(header, "frame_id") or "").strip("/")
            entry = per_child.setdefault(child, (parent, [], [], []))
            entry[1].append(i)
            entry[2].append(_stamp(header))
            entry[3].append(_transform_values(_f(tf, "transform")))
    out = {}
    for child, (parent, rows, stamps, values) in per_child.items():
        out[child] = Decoded(np.asarray(stamps, np.int64), np.asarray(values, np.float64).reshape(-1, 7),
                             POSE_COLUMNS, POSE_UNITS, parent, child, rows=np.asarray(rows, np.int64))
    return out


_SLOW = False  # tests: decode every message with rosbags' typestore (the reference path)


def decode_topic(data: TopicData) -> Decoded | dict[str, Decoded]:
    """Decode the messages of one supported topic (a dict per child frame for TFMessage).

    Column-wise (:mod:`deftrack_cli.io.fast.codec`) when the layout allows, else one rosbags object
    per message; both give the same arrays.
    """
    msg_type = TF_MESSAGE if data.msg_type in TF_TYPES else data.msg_type  # tf/tfMessage: the same layout
    dec: Decoded | None = None
    if data.encoding == "json":
        objs: Sequence[Any] = [json.loads(raw) for raw in data.messages()]
    else:
        enc: Encoding = "cdr" if data.encoding == "cdr" else "ros1"
        batches = data.messages()
        if not _SLOW and msg_type in codec.LAYOUTS:
            fixed = codec.decode_fixed(batches, msg_type, enc)
            if fixed is not None:
                cols, units = _FIXED_COLUMNS[msg_type]
                dec = Decoded(fixed.stamp_ns, fixed.values, cols, units, fixed.frame_id, fixed.child_frame_id,
                              has_header=codec.LAYOUTS[msg_type].has_header, frame_ids_vary=fixed.frame_ids_vary)
        elif not _SLOW and msg_type == JOINT_STATE:
            joints = codec.decode_joint_states_fixed(batches, enc)
            if joints is not None:
                dec = _joint_states_from_arrays(joints)
        elif not _SLOW and msg_type == STRING:
            texts = codec.decode_strings(batches, enc)
            if texts is not None:
                dec = _decode_strings(texts, has_header=False)
        elif not _SLOW and msg_type == TF_MESSAGE:
            transforms = codec.decode_tf(batches, enc)
            if transforms is not None:
                return {t.child: Decoded(t.stamp_ns, t.values, POSE_COLUMNS, POSE_UNITS, t.parent, t.child,
                                         rows=t.rows) for t in transforms}
        objs = [] if dec is not None else ros_objects.deserialize_all(
            [m for b in batches for m in b.to_list()], msg_type, enc)
    if msg_type == TF_MESSAGE:
        return _decode_tf(objs)
    if dec is None:
        dec = decode_objects(msg_type, objs)
    if dec.frame_ids_vary:
        note = f"{data.topic}: frame_id changes between messages; {dec.frame_id!r} (the first) is used"
        dec = Decoded(dec.stamp_ns, dec.values, dec.columns, dec.units, dec.frame_id, dec.child_frame_id,
                      dec.labels, dec.has_header, dec.rows, (*dec.notes, note), False)
    return dec


# ------------------------------------------------------------------------------------ time choice


@dataclass(frozen=True)
class _Clock:
    lo_ns: int | None  # range of the (non-zero) log times of the whole file
    hi_ns: int | None

    @property
    def wall(self) -> bool:
        return self.hi_ns is not None and self.hi_ns > WALL_CLOCK_NS


def _clock(topics: Iterable[TopicData]) -> _Clock:
    lo: int | None = None
    hi: int | None = None
    for t in topics:
        if not len(t.log_ns):
            continue
        arr = np.asarray(t.log_ns, np.int64)
        arr = arr[arr != 0]
        if len(arr):
            lo = int(arr.min()) if lo is None else min(lo, int(arr.min()))
            hi = int(arr.max()) if hi is None else max(hi, int(arr.max()))
    return _Clock(lo, hi)


def _choose_time(topic: str, stamp_ns: IntArray, log_ns: IntArray, has_header: bool,
                 clock: _Clock) -> tuple[IntArray, np.ndarray[Any, np.dtype[np.bool_]], str, list[str]]:
    """Header stamps when present and sane (non-zero, within the log's range ± 60 s), else log time.

    Returns stamps (N,), a keep mask (N,) (rows with no usable time are dropped), the time source
    and notes.
    """
    notes: list[str] = []
    if has_header and len(stamp_ns) and clock.lo_ns is not None and clock.hi_ns is not None:
        low, high = clock.lo_ns - HEADER_MARGIN_NS, clock.hi_ns + HEADER_MARGIN_NS
        if low <= int(stamp_ns.min()) and int(stamp_ns.max()) <= high and (low > 0 or bool((stamp_ns != 0).all())):
            # every stamp usable (the usual case): what the masks below give, without their (N,) temporaries
            return np.asarray(stamp_ns, np.int64), np.ones(len(stamp_ns), bool), "header", notes
    log_ok = (log_ns != 0) | (not clock.wall)
    nonzero = stamp_ns != 0
    if clock.lo_ns is not None and clock.hi_ns is not None:
        sane = nonzero & (stamp_ns >= clock.lo_ns - HEADER_MARGIN_NS) & (stamp_ns <= clock.hi_ns + HEADER_MARGIN_NS)
    else:
        sane = nonzero
    if has_header and sane.any() and bool((sane == nonzero).all()):
        t = np.where(nonzero, stamp_ns, log_ns)
        keep = nonzero | log_ok
        zero = int((~nonzero & log_ok).sum())
        if zero:
            notes.append(f"{topic}: {zero} messages with a zero header stamp took their log time")
        source = "header"
    else:
        if has_header and nonzero.any():
            notes.append(f"{topic}: header stamps are outside the recording's time range, log time used")
        elif has_header and len(stamp_ns):
            notes.append(f"{topic}: header stamps are zero, log time used")
        t, keep, source = log_ns, log_ok, "log"
    dropped = int((~keep).sum())
    if dropped:
        notes.append(f"{topic}: {dropped} messages with log time 0 and no header stamp dropped")
    return np.asarray(t, np.int64), np.asarray(keep, bool), source, notes


# ------------------------------------------------------------------------------------ TF handling


def _tool_rank(name: str) -> int | None:
    tokens = [t for t in re.split(r"[_/\-.]", name.lower()) if t]
    low = name.lower()
    for rank, tok in enumerate(_TOOL_TOKENS):
        if tok in tokens or (len(tok) > 3 and tok in low):
            return rank
    return None


def _choose_tool_frame(source: str, tree: tf_tree.Tree, options: ReadOptions) -> tuple[str | None, str]:
    """The tool frame of the TF pose and why; None (with the reason) when no frame moves."""
    frames = tree.links
    candidates = sorted(frames)
    listing = ", ".join(candidates)
    if options.tool_frame:
        want = options.tool_frame.strip("/")
        if want not in frames:
            raise MissingStreamError(f"{source}: --tool-frame {options.tool_frame!r} is not a child frame in the "
                                     f"TF tree (child frames: {listing}); pass one of those")
        return want, "--tool-frame"
    moving = [c for c in candidates if tree.dynamic_links(c)]
    if not moving:
        return None, (f"no TF transform changes over the log (child frames: {listing}), so TF gives no tool pose; "
                      "pass --tool-frame to take one anyway")
    if len(moving) == 1 and len(candidates) == 1:
        return moving[0], "it is the only child frame"
    parents = tree.parents
    ranked = [(r, -len(tree.chain(c)), c) for c in moving if (r := _tool_rank(c)) is not None]
    if ranked:
        best = min(ranked)[2]
        return best, f"its name looks like a tool frame (candidates: {listing}; pass --tool-frame to choose)"
    parent_set = set(parents.values())
    leaves = [c for c in moving if c not in parent_set] or moving
    best = max(leaves, key=lambda c: (len(tree.chain(c)), len(frames[c].t_ns)))
    return best, f"it is the deepest leaf of the TF tree (candidates: {listing}; pass --tool-frame to choose)"


# ------------------------------------------------------------------------------------ build run


def _guess_role(topic: str, msg_type: str) -> Role:
    for truth_topic, (truth_type, role, _unit) in _TRUTH_TOPICS.items():
        if same_topic(topic, truth_topic) and msg_type == truth_type:
            return role
    if msg_type in POSE_TYPES:
        return Role.CMD_POSE if _CMD_NAME.search(topic) else Role.POSE
    if msg_type in WRENCH_TYPES:
        return Role.WRENCH
    if msg_type == JOINT_STATE:
        return Role.JOINT_STATES
    return Role.OTHER


def _override(source: str, topics: Sequence[TopicData], name: str | None, flag: str, types: Sequence[str],
              spec: FieldSpec | None = None, role: Role = Role.OTHER) -> str | None:
    """The topic a ``--pose-topic`` / ``--wrench-topic`` / ``--cmd-topic`` names (its type checked unless it
    names fields).

    Raises
    ------
    MissingStreamError
        No such topic, or a type that needs fields named.
    """
    if name is None:
        return None
    for t in topics:
        if same_topic(t.topic, name):
            if spec is None and t.msg_type not in types and not (is_franka_state(t.msg_type)
                                                                 and role in (Role.POSE, Role.WRENCH)):
                if t.msg_type == POSE_ARRAY:
                    raise MissingStreamError(f"{source}: {flag} {name} is a {t.msg_type}; pick one of its poses "
                                             f"with {flag} {name}:INDEX (0 for the first)")
                raise MissingStreamError(f"{source}: {flag} {name} is a {t.msg_type}, not one of "
                                         f"{', '.join(types)}; pass a topic of one of those types, or name the "
                                         f"fields to read: {flag} {name}:FIELDS{_fields_hint(t)}")
            return t.topic
    listing = ", ".join(f"{t.topic} ({t.msg_type})" for t in topics) or "none"
    raise MissingStreamError(f"{source}: {flag} {name} is not in the log (topics: {listing})")


def _sort_key(topic: TopicData, role: Role) -> tuple[int, int, str]:
    canonical = 0 if role in CANONICAL_TOPICS and same_topic(topic.topic, CANONICAL_TOPICS[role]) else 1
    types = POSE_TYPES if role in (Role.POSE, Role.CMD_POSE) else WRENCH_TYPES if role is Role.WRENCH else ()
    pref = types.index(topic.msg_type) if topic.msg_type in types else 0
    return canonical, pref, topic.topic


_NORM_BLOCK_ROWS = 1 << 16  # rows checked at once: the temporaries stay in the cache, not hundreds of MB


def _normalise_pose_rows(source: str, topic: str, values: FloatArray) -> FloatArray:
    """Normalise quaternions that are not unit already (unit ones are left bit-exact)."""
    off = []
    for start in range(0, len(values), _NORM_BLOCK_ROWS):
        quat = values[start:start + _NORM_BLOCK_ROWS, 3:7]
        rows = np.flatnonzero(np.abs(np.sqrt(np.einsum("ij,ij->i", quat, quat)) - 1.0) > 1e-9)
        if len(rows):
            off.append(start + rows)
    if not off:
        return values
    rows = np.concatenate(off)
    out = values.copy()
    out[rows, 3:7] = normalise_quaternions(source, topic, values[rows, 3:7])
    return out


def build_run(source: str, fmt: str, topics: Sequence[TopicData], options: ReadOptions,
              metadata: Mapping[str, str] | None = None, notes: Sequence[str] = ()) -> Run:
    """Turn collected topics into a canonical :class:`Run` (roles, time source, clean-up, frames)."""
    all_notes = list(notes)
    meta = dict(metadata or {})
    clock = _clock(topics)
    pose_name, pose_spec = parse_topic_option(options.pose_topic, "--pose-topic", Role.POSE)
    wrench_name, wrench_spec = parse_topic_option(options.wrench_topic, "--wrench-topic", Role.WRENCH)
    cmd_name, cmd_spec = parse_topic_option(options.cmd_topic, "--cmd-topic", Role.CMD_POSE)
    _refuse_csv_options(source, fmt, options, any(s is not None for s in (pose_spec, wrench_spec, cmd_spec)))
    pose_override = _override(source, topics, pose_name, "--pose-topic", POSE_TYPES, pose_spec, Role.POSE)
    wrench_override = _override(source, topics, wrench_name, "--wrench-topic", WRENCH_TYPES, wrench_spec,
                                Role.WRENCH)
    cmd_override = _override(source, topics, cmd_name, "--cmd-topic", POSE_TYPES, cmd_spec, Role.CMD_POSE)
    specs = _field_specs(source, topics, {Role.POSE: (pose_override, pose_spec),
                                          Role.WRENCH: (wrench_override, wrench_spec),
                                          Role.CMD_POSE: (cmd_override, cmd_spec)}, all_notes)

    roles: dict[str, Role] = {}
    for t in topics:
        role = _guess_role(t.topic, t.msg_type) if t.converted else Role.OTHER
        if t.topic in specs:
            role = Role.OTHER  # its streams come from the field specs
        elif t.topic == pose_override:
            role = Role.POSE
        elif t.topic == cmd_override:
            role = Role.CMD_POSE
        elif t.topic == wrench_override:
            role = Role.WRENCH
        elif (role is Role.POSE and pose_override) or (role is Role.CMD_POSE and cmd_override) \
                or (role is Role.WRENCH and wrench_override):
            role = Role.OTHER
        roles[t.topic] = role

    # TF: merge every TFMessage topic into one tree, take the tool frame's pose from it.
    tf_topics = [t for t in topics if t.msg_type in TF_TYPES and t.has_messages]
    tf_stream: tuple[str, Stream] | None = None
    tool_frame = ""
    tf_base = ""
    pose_candidates = [t.msg_type for t in topics if roles[t.topic] is Role.POSE]
    pose_candidates += [t.msg_type for t in topics for spec in specs.get(t.topic, ()) if spec.role is Role.POSE]
    tf_wanted = tf_topics and (not pose_candidates or all(m in TF_TYPES for m in pose_candidates)
                               or options.tool_frame or (pose_override and
                                                         any(t.topic == pose_override for t in tf_topics)))
    tree, tree_notes = _tf_tree(source, tf_topics, clock) if tf_topics else (tf_tree.Tree(), [])
    if tf_wanted:
        all_notes.extend(tree_notes)
        tf_stream, tool_frame, tf_base, tf_notes = _tf_pose(source, tree, tf_topics, options, pose_override)
        all_notes.extend(tf_notes)
    elif options.tool_frame and not tf_topics:
        all_notes.append(f"--tool-frame {options.tool_frame} ignored: the log has no TF (tf2_msgs/TFMessage) topic")

    built: list[tuple[tuple[int, int, int, str], Stream]] = []
    children: dict[str, str] = {}  # topic -> child_frame_id of its first message
    n_messages, decoded = sum(len(t.log_ns) for t in topics), 0
    for t in topics:
        role = roles[t.topic]
        log_ns = np.asarray(t.log_ns, np.int64)
        decoding_topic(decoded, len(log_ns), n_messages)  # the progress bar's reading stage
        decoded += len(log_ns)
        if same_topic(t.topic, METADATA_TOPIC) and t.msg_type == STRING:
            continue  # consumed by the ROS 1 reader as metadata
        if t.topic in specs:
            for spec in specs[t.topic]:
                stream, s_notes = _field_stream(source, t, spec, log_ns, clock, options)
                all_notes.extend(s_notes)
                if spec.role is Role.POSE:
                    children[t.topic] = spec.tool_frame
                built.append(((1, 0, 0, t.topic), stream))
            t.pieces, t.raws = [], []
            continue
        if t.msg_type in TF_TYPES:
            if tf_stream is not None and tf_stream[0] == t.topic:
                built.append(((0, 0, 0, t.topic), tf_stream[1]))
            else:
                built.append(((2, 0, 0, t.topic), _other_stream(t, log_ns, clock, all_notes)))
            continue
        if not t.converted or not t.has_messages:
            built.append(((2, 0, 0, t.topic), _other_stream(t, log_ns, clock, all_notes)))
            continue
        dec = decode_topic(t)
        assert isinstance(dec, Decoded)
        children[t.topic] = dec.child_frame_id
        t.pieces, t.raws = [], []  # the columns are all that is needed from here on (frees the raw bytes)
        all_notes.extend(dec.notes)
        stream, s_notes = _stream_from_decoded(source, t, dec, log_ns, role, clock, options)
        all_notes.extend(s_notes)
        canon, pref, _ = _sort_key(t, role)
        built.append(((1 if role is not Role.OTHER else 2, canon, pref, t.topic), stream))

    built.sort(key=lambda kv: kv[0])
    streams = _unique_roles([s for _, s in built], all_notes)
    order = {t.topic: i for i, t in enumerate(topics)}
    streams.sort(key=lambda s: order.get(s.topic, 0))

    base_frame = meta.pop(FRAME_KEYS[0], "")
    stored_tool = meta.pop(FRAME_KEYS[1], "")
    pose = next((s for s in streams if s.role is Role.POSE), None)
    if pose is not None:
        if pose.msg_type in TF_TYPES:
            base_frame, stored_tool = tf_base, tool_frame
        else:
            base_frame = pose.frame_id or base_frame
            if pose.msg_type in (ODOMETRY, TRANSFORM_STAMPED) or pose.topic in specs:
                stored_tool = children.get(pose.topic, "") or stored_tool
    run = Run(source=source, format=fmt, streams=tuple(streams), base_frame=base_frame, tool_frame=stored_tool,
              metadata=meta, notes=tuple(dict.fromkeys(all_notes)))  # (a topic giving two streams: one note)
    if pose is None and options.urdf is None:
        run = run.with_notes("no measured pose stream (PoseStamped, Pose, TransformStamped, TF, Odometry or "
                             "FrankaState) found; name one with --pose-topic TOPIC or TOPIC:FIELDS")
    elif pose is not None and pose.msg_type not in TF_TYPES:
        run = _inverted_pose(run, pose, tree, options)
    return offset_warning(express_wrench_in_base(run, options, tree if tree.links else None))


def _inverted_pose(run: Run, pose: Stream, tree: tf_tree.Tree, options: ReadOptions) -> Run:
    """Invert a pose published the wrong way round (the base in the tool frame), with a note saying why."""
    parent, child = run.base_frame.strip("/"), run.tool_frame.strip("/")
    reason = ""
    if options.invert_pose:
        reason = "--invert-pose"
    elif parent and child and child in tree.chain(parent)[1:]:
        reason = f"its child frame {child!r} is an ancestor of its frame {parent!r} in the TF tree"
    elif parent and child and tf_tree.looks_like_base(child) and _tool_rank(parent) is not None:
        reason = f"its child frame {child!r} is named like a robot base and its frame {parent!r} like a tool"
    if not reason:
        return run
    values = pose.values.copy()
    values[:, 0:7] = tf_tree.invert(pose.values[:, 0:7])
    inverted = replace(pose, values=values, frame_id=child)
    frames = f"{child!r} -> {parent!r}" if parent and child else "the other way round"
    return replace(run, streams=tuple(inverted if s is pose else s for s in run.streams), base_frame=child,
                   tool_frame=parent, notes=(*run.notes, f"pose {pose.topic}: inverted ({frames}: the tool in the "
                                                        f"base frame), because {reason}"))


def _refuse_csv_options(source: str, fmt: str, options: ReadOptions, has_fields: bool) -> None:
    """``--columns``, ``--rate`` and (without ``TOPIC:FIELDS``) ``--units`` mean nothing for a bag or MCAP.

    Raises
    ------
    ConfigError
    """
    what = {"mcap": "an MCAP file", "ros1bag": "a ROS 1 bag", "ros2bag": "a ROS 2 bag"}.get(fmt, f"a {fmt} log")
    if options.columns:
        raise ConfigError(f"{source}: --columns maps the columns of a CSV file, but this is {what}; name its topics "
                          "with --pose-topic / --wrench-topic (TOPIC, or TOPIC:FIELDS for fields of any message)")
    if options.rate_hz is not None:
        raise ConfigError(f"{source}: --rate is for CSV files without a time column, but this is {what}, whose "
                          "messages carry their own timestamps; drop --rate")
    if "time" in options.units:
        raise ConfigError(f"{source}: --units time=... is for the time column of a CSV file, but this is {what}, "
                          "whose timestamps are nanoseconds; drop it")
    if options.units and not has_fields:
        raise ConfigError(f"{source}: --units converts CSV columns and the fields named with --pose-topic / "
                          f"--wrench-topic TOPIC:FIELDS, but none are named and the standard messages of {what} "
                          "are in SI units; drop --units or name the fields")


def _definition(source: str, t: TopicData) -> Definition:
    """The parsed definition of a topic's type (embedded in the log, or rosbags' standard types).

    Raises
    ------
    LogError
        No usable definition.
    """
    try:
        return parse_definition(t.msg_type, t.msgdef, t.msgdef_format, t.encoding)
    except FieldError as err:
        raise LogError(f"{source}: {t.topic} ({t.msg_type}): {err}") from err


def _fields_hint(t: TopicData) -> str:
    try:
        names = numeric_fields(parse_definition(t.msg_type, t.msgdef, t.msgdef_format, t.encoding), limit=40)
    except FieldError:
        return ""
    return f" (numeric fields: {', '.join(names)})" if names else ""


def _field_specs(source: str, topics: Sequence[TopicData],
                 wanted: Mapping[Role, tuple[str | None, FieldSpec | None]], notes: list[str]
                 ) -> dict[str, list[FieldSpec]]:
    """Topic -> the streams its fields make: ``TOPIC:FIELDS`` options, FrankaState (pose and wrench)."""
    out: dict[str, list[FieldSpec]] = {}
    for topic, spec in wanted.values():
        if topic is not None and spec is not None:
            out.setdefault(topic, []).append(replace(spec, topic=topic))
    for t in topics:
        if not is_franka_state(t.msg_type) or not t.has_messages:
            continue
        pose, wrench = franka_specs(t.topic, _definition(source, t))
        taken = []
        for role, spec in ((Role.POSE, pose), (Role.WRENCH, wrench)):
            override, own = wanted[role]
            if spec is not None and (override is None or (override == t.topic and own is None)):
                out.setdefault(t.topic, []).append(spec)
                taken.append(f"{role.value} from {spec.paths[0]}")
        if taken:
            notes.append(f"{t.topic}: franka_msgs FrankaState read as {' and '.join(taken)} (O_T_EE: the end effector "
                         "frame EE in the robot base frame O, column-major 4×4; O_F_ext_hat_K: the estimated "
                         "external wrench on the stiffness frame K, expressed in O); name other fields with "
                         "--pose-topic / --wrench-topic TOPIC:FIELDS")
    return out


def _field_stream(source: str, t: TopicData, spec: FieldSpec, log_ns: IntArray, clock: _Clock,
                  options: ReadOptions) -> tuple[Stream, list[str]]:
    """The pose or wrench stream that ``spec`` makes of the fields of topic ``t``."""
    defn = _definition(source, t)
    notes: list[str] = []
    units = {} if spec.origin == "FrankaState" else options.units
    try:
        if t.encoding == "json":
            fv = read_json([json.loads(raw) for raw in t.messages()], spec.paths)
        else:
            fv = read_binary(t.messages(), defn, t.encoding, spec.paths)
        if spec.role is Role.WRENCH:
            values, cols, unit_names = wrench_values(spec, fv, units, notes), WRENCH_COLUMNS, WRENCH_UNITS
        else:
            values, cols, unit_names = pose_values(spec, fv, units, notes), POSE_COLUMNS, POSE_UNITS
    except FieldError as err:
        raise MissingStreamError(f"{source}: {spec.origin} {spec.text}: {err} in {t.topic} ({t.msg_type})"
                                 f"{_fields_hint(t)}") from err
    if fv.frame_ids_vary:
        notes.append(f"{t.topic}: frame_id changes between messages; {fv.frame_id!r} (the first) is used")
    dec = Decoded(fv.stamp_ns, values, cols, unit_names, fv.frame_id or spec.frame_id, spec.tool_frame,
                  has_header=fv.has_stamp)
    stream, s_notes = _stream_from_decoded(source, t, dec, log_ns, spec.role, clock, options)
    return stream, notes + s_notes


def _unique_roles(streams: list[Stream], notes: list[str]) -> list[Stream]:
    seen: dict[Role, str] = {}
    out = []
    for s in streams:
        if s.role is not Role.OTHER and s.role in seen:
            notes.append(f"{s.topic}: also looks like {s.role.value}, but {seen[s.role]} is used "
                         f"(choose with --pose-topic / --wrench-topic / --cmd-topic)")
            out.append(s.with_role(Role.OTHER))
        else:
            if s.role is not Role.OTHER:
                seen[s.role] = s.topic
            out.append(s)
    return out


def _other_stream(t: TopicData, log_ns: IntArray, clock: _Clock, notes: list[str]) -> Stream:
    """A topic deftrack does not convert: real log times (sorted) for ``info``, no value columns, and the
    numeric fields its definition names (what ``--pose-topic TOPIC:FIELDS`` can read)."""
    stamps = np.sort(log_ns)
    if clock.wall and len(stamps) and stamps[0] == 0:
        zero = int((stamps == 0).sum())
        stamps = stamps[stamps != 0]
        notes.append(f"{t.topic}: {zero} messages with log time 0 not counted (the recording's clock is wall time)")
    fields: tuple[str, ...] = ()
    if not t.converted and (t.msgdef or t.msgdef_format == "jsonschema"):
        try:
            fields = tuple(numeric_fields(parse_definition(t.msg_type, t.msgdef, t.msgdef_format, t.encoding)))
        except FieldError:
            fields = ()
    return Stream(t.topic, t.msg_type, Role.OTHER, stamps, np.zeros((len(stamps), 0)), (), (), time_source="log",
                  fields=fields)


def _stream_from_decoded(source: str, t: TopicData, dec: Decoded, log_ns: IntArray, role: Role, clock: _Clock,
                         options: ReadOptions) -> tuple[Stream, list[str]]:
    rows_log = log_ns if dec.rows is None else log_ns[dec.rows]
    stamps, keep, time_source, notes = _choose_time(t.topic, dec.stamp_ns, rows_log, dec.has_header, clock)
    if time_source == "header" and role in (Role.POSE, Role.WRENCH) and len(stamps) == len(rows_log) and len(stamps):
        step = max(1, len(stamps) // 10_000)  # a sample of the messages tells the lead
        lead_s = float(np.median((stamps[::step] - rows_log[::step]).astype(np.float64))) * 1e-9
        if abs(lead_s) > 0.1 and bool((rows_log[::step] > 0).all()):
            where = "ahead of" if lead_s > 0 else "behind"
            notes.append(f"{t.topic}: its header stamps are {abs(lead_s):.3f} s {where} its log time (median; the "
                         "sender's clock differs from the recorder's); header stamps used")
    if not bool(keep.all()):  # usually all rows have a time: no copy
        values = dec.values[keep]
        stamps = stamps[keep]
    else:
        values = dec.values
    units = dec.units
    labels = dec.labels
    if t.msg_type == STRING and role is Role.TRUTH_PHASE:
        texts = [dec.labels[int(i)] for i in values[:, 0]]
        relabel = _decode_strings(texts, has_header=False, base=PHASE_LABELS)
        values, labels = relabel.values, relabel.labels
    if t.msg_type == VECTOR3_STAMPED:
        for truth_topic, (_typ, truth_role, unit) in _TRUTH_TOPICS.items():
            if truth_role is role and same_topic(t.topic, truth_topic):
                units = (unit, unit, unit)
    if len(stamps):
        # the simulator's truth is NaN where it is not observable: a value, not a corrupted sample
        stamps, values, clean_notes = clean_samples(source, t.topic, stamps, values, options,
                                                    keep_nan=role in (Role.TRUTH_STIFFNESS, Role.TRUTH_DAMPING))
        notes.extend(clean_notes)
    # Measured/commanded poses must have an orientation; other pose topics are normalised when they can be.
    if dec.columns == POSE_COLUMNS and len(values) and (
            role in (Role.POSE, Role.CMD_POSE) or (np.linalg.norm(values[:, 3:7], axis=1) > 1e-9).all()):
        values = _normalise_pose_rows(source, t.topic, values)
    # the decoded columns are this reader's own, written no more: the stream keeps them without a copy
    stream = Stream(t.topic, t.msg_type, role, handed_over(stamps), handed_over(values), dec.columns, units,
                    frame_id=dec.frame_id, labels=labels, time_source=time_source)
    return stream, notes


def _tf_tree(source: str, tf_topics: Sequence[TopicData], clock: _Clock) -> tuple[tf_tree.Tree, list[str]]:
    """Every TF topic merged into one tree (a child frame on /tf is taken from there, /tf_static fills the rest)."""
    notes: list[str] = []
    tree = tf_tree.Tree()
    for t in sorted(tf_topics, key=lambda t: "static" in t.topic):
        decoded = decode_topic(t)
        assert isinstance(decoded, dict)
        log_ns = np.asarray(t.log_ns, np.int64)
        static_topic = "static" in t.topic
        for child, dec in decoded.items():
            if not child:
                continue
            assert dec.rows is not None
            rows_log = log_ns[dec.rows]
            stamps, keep, time_source, time_notes = _choose_time(f"{t.topic} {child}", dec.stamp_ns, rows_log,
                                                                  True, clock)
            if not static_topic:
                notes.extend(time_notes)
            if child in tree.links:
                continue  # first topic that carries the child wins
            if static_topic:
                keep = np.ones(len(stamps), bool)  # static transforms hold whatever their stamp
            order = np.argsort(stamps[keep], kind="stable")
            values = dec.values[keep][order]
            if not len(values):
                continue
            lead = rows_log[keep][order]
            lead_s = float(np.max(stamps[keep][order] - lead)) * 1e-9 if len(lead) and bool((lead > 0).all()) else 0.0
            tree.links[child] = tf_tree.Link(child, dec.frame_id, stamps[keep][order], values, t.topic,
                                             static_topic or tf_tree.is_constant(values), static_topic, lead_s,
                                             time_source)
    return tree, notes


def _tf_pose(source: str, tree: tf_tree.Tree, tf_topics: Sequence[TopicData], options: ReadOptions,
             pose_override: str | None) -> tuple[tuple[str, Stream] | None, str, str, list[str]]:
    """The tool frame's pose in the root of its TF chain, at the stamps of the chain's moving links."""
    notes: list[str] = []
    if not tree.links:
        return None, "", "", ["TF topics carry no transforms"]
    tool, reason = _choose_tool_frame(source, tree, options)
    if tool is None:
        return None, "", "", [reason]
    chain = tree.chain(tool)
    moving = tree.dynamic_links(tool)
    # The pose's stamps: those of the moving link nearest the tool (the others are interpolated at them);
    # static links hold at any time, so a future-dated static transform moves no stamp.
    stamp_link = tree.links[moving[0] if moving else tool]
    topic = stamp_link.topic
    if pose_override and not same_topic(pose_override, topic):
        topic = next(t.topic for t in tf_topics if same_topic(t.topic, pose_override))
    msg_type = next((t.msg_type for t in tf_topics if t.topic == topic), TF_MESSAGE)
    t_ns = stamp_link.t_ns
    values, held = tree.in_root(tool, t_ns)
    t_ns, values, clean_notes = clean_samples(source, topic, t_ns, values, options)
    notes.extend(clean_notes)
    values = _normalise_pose_rows(source, topic, values)
    root = chain[-1]
    chain_txt = " -> ".join(reversed(chain))
    statics = [c for c in chain[:-1] if tree.links[c].static]
    how = f"stamps of {stamp_link.parent} -> {stamp_link.child}"
    if len(moving) > 1:
        how += ", the other moving links interpolated at them"
    if statics:
        how += f"; static links held at any time: {', '.join(statics)}"
    notes.append(f"{topic}: tool frame {tool!r} chosen because {reason}; pose expressed in {root!r} "
                 f"through the TF chain {chain_txt} ({how})")
    for c in statics:
        link = tree.links[c]
        if not link.from_static_topic and len(link.t_ns) > 1:
            lead = f", stamped up to {link.lead_s:.3f} s after their log time" if link.lead_s > 0.01 else ""
            notes.append(f"{link.topic}: {link.parent} -> {c} never changes over its {len(link.t_ns)} messages"
                         f"{lead}; taken as a static transform (timeless)")
    if held:
        notes.append(f"{topic}: {held} TF lookups fell outside a moving link's samples and were held at its "
                     "first / last sample")
    stream = Stream(topic, msg_type, Role.POSE, t_ns, values, POSE_COLUMNS, POSE_UNITS, frame_id=root,
                    time_source=stamp_link.time_source)
    return (topic, stream), tool, root, notes


def parse_metadata_json(source: str, texts: Sequence[str]) -> tuple[dict[str, str], list[str]]:
    """Metadata of the ``/deftrack/metadata`` topic: the last message's JSON object."""
    if not texts:
        return {}, []
    try:
        obj = json.loads(texts[-1])
    except json.JSONDecodeError as err:
        return {}, [f"{METADATA_TOPIC}: not JSON ({err}); metadata ignored"]
    if not isinstance(obj, dict):
        return {}, [f"{METADATA_TOPIC}: not a JSON object; metadata ignored"]
    return {str(k): str(v) for k, v in obj.items()}, []


# ------------------------------------------------------------------------------------ encoding


@dataclass(frozen=True)
class OutTopic:
    """One topic to write: name, ROS 2 type name, log times (N,) and serialised messages.

    ``raws``: N messages, as a list or as one batch (:class:`~deftrack_cli.io.fast.batches.Packed` or
    :class:`~deftrack_cli.io.fast.batches.Templated`, what :func:`encode_run` gives: no bytes object per
    message; indexing it gives message i).
    """

    topic: str
    msg_type: str
    t_ns: IntArray
    raws: Sequence[bytes] | Batch

    def messages(self) -> list[bytes]:
        """The messages as a list of bytes (for writers that take them one at a time)."""
        if isinstance(self.raws, Packed | Templated):
            return self.raws.to_list()
        return list(self.raws)


_ROLE_TYPES = {
    Role.POSE: POSE_STAMPED,
    Role.CMD_POSE: POSE_STAMPED,
    Role.WRENCH: WRENCH_STAMPED,
    Role.JOINT_STATES: JOINT_STATE,
    Role.TRUTH_STIFFNESS: VECTOR3_STAMPED,
    Role.TRUTH_DAMPING: VECTOR3_STAMPED,
    Role.TRUTH_PHASE: STRING,
}
_TOPIC_NAME = re.compile(r"^/?[A-Za-z][A-Za-z0-9_/]*$")


# The ros2msg schemas of the types encode_run writes, as rosbags' ``generate_msgdef(type, ros_version=2)``
# gives them (tests/io/test_write_fast.py compares): the MCAP writer then needs no typestore, whose
# loading costs ~0.2 s of CPU per process.  Each is the type's definition, then every type it uses.
_MSG_BODIES = {
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/Wrench": "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
}
_HEADER_DEPS = ("std_msgs/Header", "builtin_interfaces/Time")
_SCHEMAS: dict[str, tuple[str, tuple[str, ...]]] = {
    POSE_STAMPED: ("std_msgs/Header header\ngeometry_msgs/Pose pose\n",
                   (*_HEADER_DEPS, "geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion")),
    WRENCH_STAMPED: ("std_msgs/Header header\ngeometry_msgs/Wrench wrench\n",
                     (*_HEADER_DEPS, "geometry_msgs/Wrench", "geometry_msgs/Vector3")),
    VECTOR3_STAMPED: ("std_msgs/Header header\ngeometry_msgs/Vector3 vector\n",
                      (*_HEADER_DEPS, "geometry_msgs/Vector3")),
    JOINT_STATE: ("std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
                  _HEADER_DEPS),
    STRING: ("string data\n", ()),
    FLOAT64: ("float64 data\n", ()),
}


def ros2_schema(msg_type: str) -> bytes:
    """The ros2msg schema text of ``msg_type`` (UTF-8), as MCAP files of ROS 2 messages carry it."""
    if msg_type not in _SCHEMAS:
        msgdef: str = ros_objects.typestore("cdr").generate_msgdef(msg_type, ros_version=2)[0]
        return msgdef.encode("utf-8")
    body, uses = _SCHEMAS[msg_type]
    return (body + "".join(f"{'=' * 80}\nMSG: {name}\n{_MSG_BODIES[name]}" for name in uses)).encode("utf-8")


def output_type(stream: Stream) -> str | None:
    """Message type a stream is written as, or None when it is skipped."""
    if stream.role in _ROLE_TYPES:
        return _ROLE_TYPES[stream.role]
    if stream.columns == POSE_COLUMNS:
        return POSE_STAMPED
    if stream.columns == WRENCH_COLUMNS:
        return WRENCH_STAMPED
    if stream.columns == VECTOR_COLUMNS:
        return VECTOR3_STAMPED
    if stream.columns == ("data",):
        return FLOAT64
    if stream.columns == ("label",):
        return STRING
    if stream.columns and all("/" in c for c in stream.columns) and stream.msg_type == JOINT_STATE:
        return JOINT_STATE
    return None


def output_topic(stream: Stream, msg_type: str) -> str:
    """The stream's own topic when it is a ROS name carrying the same type, else the canonical topic."""
    topic = stream.topic
    if normalise_type(stream.msg_type) != msg_type and stream.role in CANONICAL_TOPICS:
        return CANONICAL_TOPICS[stream.role]  # e.g. a pose taken from /tf is not written back onto /tf
    if _TOPIC_NAME.match(topic):
        return topic if topic.startswith("/") else f"/{topic}"
    return CANONICAL_TOPICS.get(stream.role, "/" + re.sub(r"[^A-Za-z0-9_]", "_", topic).strip("_"))


def output_metadata(run: Run) -> dict[str, str]:
    """Run metadata plus the reserved frame keys."""
    meta = {str(k): str(v) for k, v in run.metadata.items()}
    if run.base_frame:
        meta[FRAME_KEYS[0]] = run.base_frame
    if run.tool_frame:
        meta[FRAME_KEYS[1]] = run.tool_frame
    return meta


CUSTOM_DATA_ESCAPE = "deftrack.json:"


def escape_custom_data(value: str) -> str:
    """ROS 2 bag custom_data lives in YAML, which folds some characters (\\x85, \\u2028, control
    characters); such values are stored as ``deftrack.json:"<JSON string>"`` instead."""
    if value.startswith(CUSTOM_DATA_ESCAPE) or any(not c.isprintable() and c != "\n" for c in value):
        return CUSTOM_DATA_ESCAPE + json.dumps(value)
    return value


def unescape_custom_data(value: str) -> str:
    if value.startswith(CUSTOM_DATA_ESCAPE):
        try:
            decoded = json.loads(value[len(CUSTOM_DATA_ESCAPE):])
        except json.JSONDecodeError:
            return value
        return str(decoded)
    return value


def encode_run(run: Run, encoding: Encoding) -> list[OutTopic]:
    """Serialise every writable stream of ``run``; header stamps and log times are ``t_ns``."""
    out = []
    used: set[str] = set()
    for stream in run.streams:
        msg_type = output_type(stream)
        if msg_type is None or (len(stream) == 0 and stream.role is Role.OTHER):
            continue
        if len(stream) and int(stream.t_ns[0]) < 0:
            raise OutputError(f"{run.source}: {stream.topic} has timestamps before 1970, which MCAP and ROS bags "
                              "cannot store; write CSV instead or shift the time origin")
        topic = output_topic(stream, msg_type)
        if topic in used:
            continue
        used.add(topic)
        frame = stream.frame_id
        if not frame and stream.role in (Role.POSE, Role.CMD_POSE, Role.WRENCH):
            frame = run.base_frame
        raws: Sequence[bytes] | Batch
        if msg_type in (POSE_STAMPED, WRENCH_STAMPED, VECTOR3_STAMPED, FLOAT64):
            raws = codec.encode_fixed_batch(msg_type, encoding, stream.t_ns, stream.values, frame)
        elif msg_type == STRING:
            raws = encode_labels(stream, encoding)
        else:
            raws = encode_joint_states(stream, frame, encoding)
        out.append(OutTopic(topic, msg_type, stream.t_ns, raws))
    return out


def encode_strings(texts: Sequence[str], encoding: Encoding) -> list[bytes]:
    """std_msgs/String messages one by one (also the reference :func:`encode_labels` is tested against)."""
    return [codec.encode_string(text, encoding) for text in texts]


def encode_labels(stream: Stream, encoding: Encoding) -> Sequence[bytes] | Packed:
    """String messages of a label stream (``values[:, 0]`` indexes ``labels``): each label encoded once.

    The messages of ``stream.label_at(i)`` for every i; codes that are not indices of a label
    (NaN, out of range, negative: ``label_at`` raises or wraps) take that per-message path.
    """
    n = len(stream)
    codes_f = stream.values[:, 0] if stream.values.ndim == 2 and stream.values.shape[1] else np.zeros(0)
    codes = codes_f.astype(np.int64) if len(codes_f) == n and bool(np.isfinite(codes_f).all()) else None
    if codes is None or not stream.labels or (n and (int(codes.min()) < 0 or int(codes.max()) >= len(stream.labels))):
        return encode_strings([stream.label_at(i) for i in range(n)], encoding)
    return codec.encode_strings_packed(stream.labels, codes, encoding)


def _joint_layout(stream: Stream) -> tuple[list[str], dict[str, list[int]]]:
    """Joint names in column order and, per field present for every joint, its column of each joint."""
    joints: list[str] = []
    fields: dict[str, list[int]] = {"position": [], "velocity": [], "effort": []}
    for i, col in enumerate(stream.columns):
        joint, fld = col.rsplit("/", 1)
        if joint not in joints:
            joints.append(joint)
        if fld in fields:
            fields[fld].append(i)
    return joints, {fld: idx for fld, idx in fields.items() if len(idx) == len(joints)}


def encode_joint_states(stream: Stream, frame: str, encoding: Encoding) -> Batch:
    """JointState messages of a joint stream (columns ``joint/field``) in one batch, without rosbags
    objects per message (:func:`deftrack_cli.io.fast.codec.encode_joint_states`); the bytes of
    :func:`encode_joint_states_reference`."""
    joints, usable = _joint_layout(stream)
    arrays = {fld: stream.values[:, idx] for fld, idx in usable.items()}
    return codec.encode_joint_states(joints, frame, stream.t_ns, arrays, encoding)


def encode_joint_states_reference(stream: Stream, frame: str, encoding: Encoding) -> list[bytes]:
    """One rosbags JointState object serialised per message (the slow path; tests and benchmarks)."""
    store = ros_objects.typestore(encoding)
    joint_state = store.types[JOINT_STATE]
    header_t = store.types["std_msgs/msg/Header"]
    time_t = store.types["builtin_interfaces/msg/Time"]
    joints, usable = _joint_layout(stream)
    empty = np.zeros(0, np.float64)
    out = []
    for i in range(len(stream)):
        t = int(stream.t_ns[i])
        stamp = time_t(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)
        header = header_t(seq=i, stamp=stamp, frame_id=frame) if encoding == "ros1" else \
            header_t(stamp=stamp, frame_id=frame)
        row = stream.values[i]
        msg = joint_state(header=header, name=list(joints),
                          position=row[usable["position"]] if "position" in usable else empty,
                          velocity=row[usable["velocity"]] if "velocity" in usable else empty,
                          effort=row[usable["effort"]] if "effort" in usable else empty)
        out.append(ros_objects.serialize(msg, JOINT_STATE, encoding))
    return out


def merged_order(topics: Sequence[OutTopic]) -> list[tuple[int, int]]:
    """(topic index, message index) pairs in log-time order across topics (stable)."""
    if not topics:
        return []
    times = np.concatenate([t.t_ns for t in topics])
    which = np.concatenate([np.full(len(t.t_ns), i, np.int64) for i, t in enumerate(topics)])
    index = np.concatenate([np.arange(len(t.t_ns), dtype=np.int64) for t in topics])
    order = np.argsort(times, kind="stable")
    return list(zip(which[order].tolist(), index[order].tolist(), strict=True))
