"""Byte-level codecs for the ROS message types deftrack converts (CDR for ROS 2, ROS 1 serialisation).

The fixed-layout types (``PoseStamped``, ``WrenchStamped``, ``Vector3Stamped``, ``TransformStamped``,
``Odometry``, ``Pose``, ``Wrench``, ``Float64``) are decoded without building one Python object per
message: when every message of a topic has the same length and the same frame strings (the usual
case), the raw messages are joined into one ``(N, L)`` byte matrix and the stamps and doubles are
read as numpy views.  Otherwise a ``struct`` loop is used.  Variable-length types (JointState,
TFMessage, String) go through rosbags' typestore.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from deftrack_cli.model import FloatArray, IntArray

Encoding = Literal["cdr", "ros1"]


@dataclass(frozen=True)
class Layout:
    """Wire layout of a fixed-size message: optional header, frame strings, then doubles."""

    has_header: bool
    n_strings: int  # strings after the header (child_frame_id)
    n_doubles: int  # doubles taken right after the strings (aligned to 8 in CDR)


# Message type -> layout of the values deftrack takes from it.
LAYOUTS: dict[str, Layout] = {
    "geometry_msgs/msg/PoseStamped": Layout(True, 0, 7),
    "geometry_msgs/msg/WrenchStamped": Layout(True, 0, 6),
    "geometry_msgs/msg/Vector3Stamped": Layout(True, 0, 3),
    "geometry_msgs/msg/TransformStamped": Layout(True, 1, 7),
    "nav_msgs/msg/Odometry": Layout(True, 1, 7),  # header, child_frame_id, pose.pose
    "geometry_msgs/msg/Pose": Layout(False, 0, 7),
    "geometry_msgs/msg/Wrench": Layout(False, 0, 6),
    "std_msgs/msg/Float64": Layout(False, 0, 1),
}


@dataclass(frozen=True)
class FixedDecoded:
    """Result of decoding N fixed-layout messages.

    stamp_ns : (N,) int64 header stamps (0 when the type has no header)
    values : (N, n_doubles) float64
    frame_id, child_frame_id : str of the first message (``frame_ids_vary`` says if they change)
    """

    stamp_ns: IntArray
    values: FloatArray
    frame_id: str
    child_frame_id: str
    frame_ids_vary: bool


@functools.cache
def typestore(encoding: Encoding) -> Any:
    """rosbags typestore with the standard message types (layouts stable across distros)."""
    from rosbags.typesys import Stores, get_typestore

    ros2 = get_typestore(Stores.ROS2_HUMBLE)
    if encoding == "cdr":
        return ros2
    ros1 = get_typestore(Stores.ROS1_NOETIC)
    # Noetic's store lacks tf2_msgs; its layout is the same array of TransformStamped as in ROS 2.
    missing = {k: v for k, v in ros2.fielddefs.items() if k.startswith("tf2_msgs/") and k not in ros1.fielddefs}
    if missing:
        ros1.register(missing)
    return ros1


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) // size * size


def _offsets(first: bytes, layout: Layout, encoding: Encoding) -> tuple[list[tuple[int, int]], int]:
    """Byte ranges of the frame strings and offset of the first double, from one message."""
    base = 4 if encoding == "cdr" else 0  # CDR encapsulation header
    strings: list[tuple[int, int]] = []
    pos = 0
    n_strings = layout.n_strings + (1 if layout.has_header else 0)
    if layout.has_header:
        pos = 8 if encoding == "cdr" else 12  # sec+nanosec (CDR) or seq+sec+nsec (ROS 1)
    for _ in range(n_strings):
        if encoding == "cdr":
            pos = _align(pos, 4)
        (length,) = struct.unpack_from("<I", first, base + pos)
        start = base + pos + 4
        text_len = length - 1 if encoding == "cdr" and length > 0 else length  # CDR counts the NUL
        strings.append((start, start + text_len))
        pos += 4 + length
    if encoding == "cdr":
        pos = _align(pos, 8)
    return strings, base + pos


def decode_fixed(raws: Sequence[bytes | memoryview], msg_type: str, encoding: Encoding) -> FixedDecoded:
    """Decode N messages of a fixed-layout type into stamps and doubles.

    Raises
    ------
    struct.error
        A message is shorter than its layout says (corrupted data); callers wrap it in LogError.
    """
    layout = LAYOUTS[msg_type]
    n = len(raws)
    k = layout.n_doubles
    if n == 0:
        return FixedDecoded(np.zeros(0, np.int64), np.zeros((0, k)), "", "", False)
    first = bytes(raws[0])
    if encoding == "cdr" and len(first) >= 2 and first[1] != 1:
        return _decode_generic_fixed(raws, msg_type, encoding)  # big-endian CDR: rare, let rosbags do it
    strings, dbl = _offsets(first, layout, encoding)
    texts = [first[a:b].decode("utf-8", errors="replace") for a, b in strings]
    frame = texts[0] if layout.has_header else ""
    child = texts[1] if len(texts) > 1 else ""
    length = len(first)
    if dbl + 8 * k > length:
        raise struct.error(f"message of {length} bytes is too short for {msg_type}")
    if all(len(r) == length for r in raws):
        mat = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(n, length)
        # Compare everything between the stamp and the doubles (length prefixes, text, padding): two
        # frame ids of different length can still give messages of the same length.
        s0 = strings[0][0] - 4 if strings else dbl
        same = bool((mat[:, s0:dbl] == mat[0, s0:dbl]).all())
        if same:
            values = np.ascontiguousarray(mat[:, dbl:dbl + 8 * k]).view("<f8").reshape(n, k).astype(np.float64)
            stamp = _stamps_from_matrix(mat, layout, encoding)
            return FixedDecoded(stamp, values, frame, child, False)
    return _decode_loop(raws, layout, encoding, frame, child)


def _stamps_from_matrix(mat: Any, layout: Layout, encoding: Encoding) -> IntArray:
    n = mat.shape[0]
    if not layout.has_header:
        return np.zeros(n, np.int64)
    start = 4  # CDR: after the encapsulation header; ROS 1: after seq
    sec_dtype = "<i4" if encoding == "cdr" else "<u4"
    sec = np.ascontiguousarray(mat[:, start:start + 4]).view(sec_dtype).reshape(n).astype(np.int64)
    nsec = np.ascontiguousarray(mat[:, start + 4:start + 8]).view("<u4").reshape(n).astype(np.int64)
    out: IntArray = sec * 1_000_000_000 + nsec
    return out


def _decode_loop(raws: Sequence[bytes | memoryview], layout: Layout, encoding: Encoding,
                 frame: str, child: str) -> FixedDecoded:
    n, k = len(raws), layout.n_doubles
    stamp = np.zeros(n, np.int64)
    values = np.empty((n, k))
    fmt = f"<{k}d"
    sec_fmt = "<iI" if encoding == "cdr" else "<II"
    vary = False
    for i, raw in enumerate(raws):
        data = bytes(raw)
        strings, dbl = _offsets(data, layout, encoding)
        if layout.has_header:
            sec, nsec = struct.unpack_from(sec_fmt, data, 4)
            stamp[i] = sec * 1_000_000_000 + nsec
            if not vary and data[strings[0][0]:strings[0][1]].decode("utf-8", errors="replace") != frame:
                vary = True
        values[i] = struct.unpack_from(fmt, data, dbl)
    return FixedDecoded(stamp, values, frame, child, vary)


def _decode_generic_fixed(raws: Sequence[bytes | memoryview], msg_type: str, encoding: Encoding) -> FixedDecoded:
    from deftrack_cli.io import ros_messages

    objs = deserialize_all(raws, msg_type, encoding)
    dec = ros_messages.decode_objects(msg_type, objs)
    return FixedDecoded(dec.stamp_ns, dec.values, dec.frame_id, dec.child_frame_id, False)


def deserialize_all(raws: Sequence[bytes | memoryview], msg_type: str, encoding: Encoding) -> list[Any]:
    """Deserialize with rosbags' typestore (one object per message)."""
    store = typestore(encoding)
    func = store.deserialize_cdr if encoding == "cdr" else store.deserialize_ros1
    return [func(raw, msg_type) for raw in raws]


# --------------------------------------------------------------------------------------- encoding


def encode_fixed(msg_type: str, encoding: Encoding, t_ns: IntArray, values: FloatArray,
                 frame_id: str = "") -> list[bytes]:
    """Serialise N fixed-layout messages (header stamp = ``t_ns``) without per-message objects.

    Only types with no strings after the header (PoseStamped, WrenchStamped, Vector3Stamped,
    Pose, Wrench, Float64) are supported here.
    """
    layout = LAYOUTS[msg_type]
    if layout.n_strings:
        raise ValueError(f"encode_fixed does not support {msg_type}")
    n, k = len(t_ns), layout.n_doubles
    head = b""
    if encoding == "cdr":
        head = b"\x00\x01\x00\x00"
    if layout.has_header:
        fid = frame_id.encode("utf-8")
        if encoding == "cdr":
            string = struct.pack("<I", len(fid) + 1) + fid + b"\x00"
            pad = _align(8 + len(string), 8) - (8 + len(string))
            prefix_len = 8  # stamp
            string += b"\x00" * pad
        else:
            string = struct.pack("<I", len(fid)) + fid
            prefix_len = 12  # seq + stamp
    else:
        string, prefix_len = b"", 0
    width = len(head) + prefix_len + len(string) + 8 * k
    mat = np.zeros((n, width), dtype=np.uint8)
    if head:
        mat[:, :4] = np.frombuffer(head, np.uint8)
    pos = len(head)
    if layout.has_header:
        t = np.asarray(t_ns, dtype=np.int64)
        sec = np.floor_divide(t, 1_000_000_000)
        nsec = (t - sec * 1_000_000_000).astype("<u4")
        if encoding == "ros1":
            mat[:, 0:4] = np.arange(n, dtype="<u4").view(np.uint8).reshape(n, 4)  # seq
            pos = 4
        mat[:, pos:pos + 4] = sec.astype("<i4" if encoding == "cdr" else "<u4").view(np.uint8).reshape(n, 4)
        mat[:, pos + 4:pos + 8] = nsec.view(np.uint8).reshape(n, 4)
        pos += 8
        mat[:, pos:pos + len(string)] = np.frombuffer(string, np.uint8)
        pos += len(string)
    mat[:, pos:pos + 8 * k] = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(n, 8 * k)
    flat = mat.tobytes()
    return [flat[i * width:(i + 1) * width] for i in range(n)]


def serialize(obj: Any, msg_type: str, encoding: Encoding) -> bytes:
    store = typestore(encoding)
    func = store.serialize_cdr if encoding == "cdr" else store.serialize_ros1
    return bytes(func(obj, msg_type))


@dataclass(frozen=True)
class JointStatesDecoded:
    """N JointState messages with the same joint names: stamps (N,), names (J,), arrays (N, J) per field."""

    stamp_ns: IntArray
    frame_id: str
    names: tuple[str, ...]
    arrays: dict[str, FloatArray]  # "position" / "velocity" / "effort", only the fields present


def decode_joint_states_fixed(raws: Sequence[bytes | memoryview], encoding: Encoding) -> JointStatesDecoded | None:
    """Vectorised JointState decoding when every message has the same length, frame and names, else None."""
    n = len(raws)
    if n == 0:
        return None
    first = bytes(raws[0])
    if encoding == "cdr" and (len(first) < 4 or first[1] != 1):
        return None
    base = 4 if encoding == "cdr" else 0
    cdr = encoding == "cdr"

    def u32(pos: int) -> int:
        value: int = struct.unpack_from("<I", first, base + pos)[0]
        return value

    pos = 8 if cdr else 12
    frame_start = pos
    length = u32(pos)
    frame = first[base + pos + 4:base + pos + 4 + (length - 1 if cdr and length else length)].decode(
        "utf-8", errors="replace")
    pos += 4 + length
    if cdr:
        pos = _align(pos, 4)
    count = u32(pos)
    pos += 4
    names = []
    for _ in range(count):
        if cdr:
            pos = _align(pos, 4)
        length = u32(pos)
        names.append(first[base + pos + 4:base + pos + 4 + (length - 1 if cdr and length else length)].decode(
            "utf-8", errors="replace"))
        pos += 4 + length
    names_end = pos
    fields: dict[str, tuple[int, int]] = {}
    for fld in ("position", "velocity", "effort"):
        if cdr:
            pos = _align(pos, 4)
        k = u32(pos)
        pos += 4
        if cdr and k:
            pos = _align(pos, 8)
        if k == count and k:
            fields[fld] = (base + pos, k)
        elif k not in (0, count):
            return None
        pos += 8 * k
    if base + pos != len(first) or not all(len(r) == len(first) for r in raws):
        return None
    mat = np.frombuffer(b"".join(raws), dtype=np.uint8).reshape(n, len(first))
    if not bool((mat[:, base + frame_start:base + names_end] == mat[0, base + frame_start:base + names_end]).all()):
        return None
    stamp = _stamps_from_matrix(mat, Layout(True, 0, 0), encoding)
    arrays = {fld: np.ascontiguousarray(mat[:, off:off + 8 * k]).view("<f8").reshape(n, k).astype(np.float64)
              for fld, (off, k) in fields.items()}
    return JointStatesDecoded(stamp, frame, tuple(names), arrays)
