"""Any numeric field of any message whose definition the log embeds: listing and column-wise reading.

A definition (a ROS 1 bag connection's ``message_definition``, an MCAP schema in ros1msg, ros2msg,
ros2idl or jsonschema encoding) is parsed once into a :class:`Definition`: per message type its
fields as small tuples (``("base", "float64")``, ``("name", "pkg/msg/T")``, ``("array", node, n)``,
``("sequence", node)``).  Standard types a definition leaves out come from rosbags' typestore.

Field paths are dotted, with indices for arrays and sequences: ``O_T_EE`` (all 16 values),
``O_T_EE[12]``, ``pose.position``, ``poses[2].orientation.w``.  A path names every numeric leaf
under it, in wire order.

Reading works like the fixed layouts of :mod:`deftrack_cli.io.fast.codec`: one message of a batch is
walked with its definition into a :class:`_Walked` layout (byte offset and dtype of every numeric
leaf, the bytes that fix the layout: the CDR encapsulation and every string length and sequence
count); all messages of the same length whose fixing bytes equal the walked one's share its
offsets, so the chosen fields of the whole group are numpy column views of an ``(n, L)`` byte
matrix.  The rest of the batch gets its own walk.  JSON messages (dicts) are looked up by path.
"""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from deftrack_cli.io.fast.batches import Packed, column, equal_ranges
from deftrack_cli.io.ros_objects import typestore
from deftrack_cli.model import FloatArray, IntArray

Node = tuple[Any, ...]
HEADER = "std_msgs/msg/Header"
TIME_TYPES = frozenset(("builtin_interfaces/msg/Time", "builtin_interfaces/msg/Duration"))
_NUMERIC = {"bool": "u1", "byte": "u1", "char": "u1", "octet": "u1", "int8": "i1", "uint8": "u1", "int16": "i2",
            "uint16": "u2", "int32": "i4", "uint32": "u4", "int64": "i8", "uint64": "u8", "float32": "f4",
            "float64": "f8", "float": "f4", "double": "f8"}
_STRINGS = frozenset(("string", "wstring"))
_BLOCK = 64  # numeric arrays longer than this stay one block (an image's data is never walked element-wise)
_MAX_WALKS = 64  # layouts per batch walked for the group; past that, each message is walked alone
_STAMP_FIELDS = ("header.stamp", "stamp", "timestamp", "header.timestamp")


class FieldError(ValueError):
    """A field path that the definition does not have, or a message that does not fit its definition."""


@dataclass(frozen=True)
class Definition:
    """The fields of a message type and of every type it uses (``types``), or a JSON schema."""

    msg_type: str
    types: Mapping[str, tuple[tuple[str, Node], ...]] = field(default_factory=dict)
    json_schema: Any = None

    def fields_of(self, type_name: str) -> tuple[tuple[str, Node], ...]:
        if type_name in TIME_TYPES:
            return (("sec", ("base", "int32")), ("nanosec", ("base", "uint32")))
        if type_name not in self.types:
            raise FieldError(f"the definition of {self.msg_type} does not define {type_name}")
        return self.types[type_name]


def _convert(raw: Any) -> Node:
    """rosbags' ``(Nodetype, detail)`` field description -> our tuple node."""
    kind, detail = raw
    code = int(kind)
    if code == 1:
        return ("base", str(detail[0]))
    if code == 2:
        return ("name", str(detail))
    if code == 3:
        return ("array", _convert(detail[0]), int(detail[1]))
    if code == 4:
        return ("sequence", _convert(detail[0]))
    raise FieldError(f"unknown field kind {kind!r}")


def _used_names(node: Node) -> list[str]:
    if node[0] == "name":
        return [node[1]]
    if node[0] in ("array", "sequence"):
        return _used_names(node[1])
    return []


def parse_definition(msg_type: str, text: str, fmt: str, encoding: str) -> Definition:
    """Parse the definition a log embeds for ``msg_type`` (ROS 2 spelling).

    ``fmt``: ``ros1msg`` / ``ros2msg`` (message text, dependencies after ``MSG:`` lines), ``ros2idl``,
    ``jsonschema`` or ``""`` (none embedded: the standard types of rosbags' typestore).

    Raises
    ------
    FieldError
        The text cannot be parsed.
    """
    if fmt == "jsonschema" or encoding == "json":
        try:
            schema = json.loads(text) if text else {}
        except json.JSONDecodeError as err:
            raise FieldError(f"the JSON schema of {msg_type} is not JSON ({err})") from err
        return Definition(msg_type, json_schema=schema)
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    raw: dict[str, Any] = {}
    if text:
        try:
            raw = dict(get_types_from_idl(text) if fmt == "ros2idl" else get_types_from_msg(text, msg_type))
        except Exception as err:  # rosbags' parser errors carry no common base class
            raise FieldError(f"the embedded definition of {msg_type} cannot be parsed ({err})") from err
    store = typestore("ros1" if encoding == "ros1" else "cdr")
    types: dict[str, tuple[tuple[str, Node], ...]] = {}
    pending = [msg_type]
    while pending:
        name = pending.pop()
        if name in types or name in TIME_TYPES:
            continue
        if name in raw:
            fields = raw[name][1]
        elif name in store.fielddefs:
            fields = store.fielddefs[name][1]
        else:
            raise FieldError(f"the log does not embed the definition of {name}" +
                             (f" (used by {msg_type})" if name != msg_type else ""))
        converted = tuple((str(fname), _convert(fnode)) for fname, fnode in fields)
        types[name] = converted
        pending.extend(n for _f, node in converted for n in _used_names(node))
    return Definition(msg_type, types)


# ------------------------------------------------------------------------------------ listing


def numeric_fields(defn: Definition, limit: int = 400) -> list[str]:
    """Paths of the numeric fields a user can name (no header, strings or booleans).

    Arrays show their length (``O_T_EE[16]``), sequences ``[]``; fields of message sequences are
    listed once (``poses[].position.x``).
    """
    out: list[str] = []
    if defn.json_schema is not None:
        _json_fields(defn.json_schema, "", out, limit)
        return out
    _type_fields(defn, defn.msg_type, "", out, limit, 0)
    return out


def _type_fields(defn: Definition, type_name: str, prefix: str, out: list[str], limit: int, depth: int) -> None:
    if depth > 16:
        return
    for name, node in defn.fields_of(type_name):
        path = f"{prefix}{name}"
        if node == ("name", HEADER) or len(out) >= limit:
            continue
        _node_fields(defn, node, path, out, limit, depth)


def _node_fields(defn: Definition, node: Node, path: str, out: list[str], limit: int, depth: int) -> None:
    kind = node[0]
    if kind == "base":
        if node[1] in _NUMERIC and node[1] != "bool":
            out.append(path)
    elif kind == "name":
        if node[1] not in TIME_TYPES:
            _type_fields(defn, node[1], path + ".", out, limit, depth + 1)
    else:
        inner = node[1]
        shape = f"[{node[2]}]" if kind == "array" else "[]"
        if inner[0] == "base":
            if inner[1] in _NUMERIC and _NUMERIC[inner[1]][1] != "1":  # not bytes (images, raw data) or flags
                out.append(path + shape)
        elif inner[0] == "name" and inner[1] not in TIME_TYPES:
            _type_fields(defn, inner[1], path + shape + ".", out, limit, depth + 1)


def _json_fields(schema: Any, path: str, out: list[str], limit: int) -> None:
    if not isinstance(schema, dict) or len(out) >= limit:
        return
    kind = schema.get("type")
    kinds = kind if isinstance(kind, list) else [kind]
    if "object" in kinds and isinstance(schema.get("properties"), dict):
        for name, sub in schema["properties"].items():
            if name not in ("header", "timestamp", "stamp"):
                _json_fields(sub, f"{path}.{name}" if path else str(name), out, limit)
    elif "array" in kinds:
        items = schema.get("items")
        if isinstance(items, dict) and items.get("type") in ("number", "integer"):
            out.append(f"{path}[]")
        elif isinstance(items, dict):
            _json_fields(items, f"{path}[]", out, limit)
    elif "number" in kinds or "integer" in kinds:
        out.append(path)


# ------------------------------------------------------------------------------------ paths

_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]|(\.)")


def split_path(path: str) -> list[str | int]:
    """``poses[2].position`` -> ``["poses", 2, "position"]``.

    Raises
    ------
    FieldError
        Not a field path.
    """
    parts: list[str | int] = []
    pos = 0
    text = path.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise FieldError(f"{path!r} is not a field path (names with dots, indices in brackets: a.b[2].c)")
        if m.group(1) is not None:
            parts.append(m.group(1))
        elif m.group(2) is not None:
            parts.append(int(m.group(2)))
        pos = m.end()
    if not parts or not isinstance(parts[0], str):
        raise FieldError(f"{path!r} is not a field path (names with dots, indices in brackets: a.b[2].c)")
    return parts


def compact_names(names: Sequence[str]) -> str:
    """``a[0], a[1], a[2], b`` -> ``a[0:3], b``: leaf names for notes, consecutive array entries as a range."""
    out: list[str] = []
    i = 0
    while i < len(names):
        m = re.fullmatch(r"(.*)\[(\d+)\]", names[i])
        j = i + 1
        if m is not None:
            stem, first = m.group(1), int(m.group(2))
            while j < len(names) and names[j] == f"{stem}[{first + j - i}]":
                j += 1
            if j - i > 1:
                out.append(f"{stem}[{first}:{first + j - i}]")
                i = j
                continue
        out.append(names[i])
        i += 1
    return ", ".join(out)


def join_path(parts: Sequence[str | int]) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


# ------------------------------------------------------------------------------------ binary walk


@dataclass
class _Walked:
    """Layout of one binary message: numeric leaves (path, byte offset, dtype) in wire order, etc."""

    message: bytes
    fixed: list[tuple[int, int]]  # byte ranges another message must share to have this layout
    leaves: list[tuple[tuple[str | int, ...], int, str]]
    blocks: list[tuple[tuple[str | int, ...], int, str, int]]  # long numeric arrays: path, offset, dtype, count
    stamps: dict[tuple[str | int, ...], int]  # Time fields: path -> offset of sec
    texts: dict[tuple[str | int, ...], str]


class _Walker:
    def __init__(self, defn: Definition, data: bytes, encoding: str) -> None:
        self.defn = defn
        self.data = data
        self.cdr = encoding == "cdr"
        self.base = 4 if self.cdr else 0
        self.pos = 0
        self.order = "<"
        fixed: list[tuple[int, int]] = []
        if self.cdr:
            if len(data) < 4:
                raise FieldError("a message is shorter than its CDR header")
            self.order = ">" if data[1] in (0, 2) else "<"  # CDR_BE / PL_CDR_BE
            fixed.append((0, 4))
        self.out = _Walked(data, fixed, [], [], {}, {})

    def _take(self, size: int, align: int) -> int:
        if self.cdr and align > 1:
            self.pos = (self.pos + align - 1) // align * align
        at = self.base + self.pos
        if at + size > len(self.data):
            raise FieldError("a message is shorter than its definition says (corrupted data, or the definition "
                             "does not match the messages)")
        self.pos += size
        return at

    def _u32(self) -> int:
        at = self._take(4, 4)
        self.out.fixed.append((at, at + 4))
        (value,) = struct.unpack_from(self.order + "I", self.data, at)
        return int(value)

    def walk(self) -> _Walked:
        self._message(self.defn.msg_type, (), 0)
        return self.out

    def _message(self, type_name: str, path: tuple[str | int, ...], depth: int) -> None:
        if depth > 32:
            raise FieldError(f"the definition of {self.defn.msg_type} nests too deep")
        if type_name in TIME_TYPES:
            at = self._take(4, 4)
            self._take(4, 4)
            self.out.stamps[path] = at
            sec_type = "u4" if not self.cdr else "i4"
            self.out.leaves.append(((*path, "sec"), at, self.order + sec_type))
            self.out.leaves.append(((*path, "nanosec"), at + 4, self.order + "u4"))
            return
        for name, node in self.defn.fields_of(type_name):
            self._node(node, (*path, name), depth)

    def _string(self, path: tuple[str | int, ...]) -> None:
        length = self._u32()
        at = self._take(length, 1)
        raw = self.data[at:at + length]
        self.out.texts[path] = raw.rstrip(b"\x00").decode("utf-8", errors="replace")

    def _node(self, node: Node, path: tuple[str | int, ...], depth: int) -> None:
        kind = node[0]
        if kind == "base":
            typ = node[1]
            if typ in _STRINGS:
                if typ == "wstring":
                    raise FieldError("wstring fields are not supported")
                self._string(path)
                return
            if typ not in _NUMERIC:
                raise FieldError(f"unknown field type {typ!r}")
            dtype = _NUMERIC[typ]
            size = int(dtype[1])
            at = self._take(size, size)
            self.out.leaves.append((path, at, (self.order if size > 1 else "") + dtype))
        elif kind == "name":
            self._message(node[1], path, depth + 1)
        else:
            count = int(node[2]) if kind == "array" else self._u32()
            inner = node[1]
            if inner[0] == "base" and inner[1] in _NUMERIC:
                dtype = _NUMERIC[inner[1]]
                size = int(dtype[1])
                full = (self.order if size > 1 else "") + dtype
                at = self._take(size * count, size) if count else self._take(0, size)
                if count > _BLOCK:
                    self.out.blocks.append((path, at, full, count))
                else:
                    self.out.leaves.extend(((*path, i), at + i * size, full) for i in range(count))
            else:
                for i in range(count):
                    self._node(inner, (*path, i), depth)


def _matches(prefix: Sequence[str | int], path: tuple[str | int, ...]) -> bool:
    return len(path) >= len(prefix) and tuple(path[:len(prefix)]) == tuple(prefix)


def check_path(defn: Definition, parts: Sequence[str | int]) -> None:
    """Raise :class:`FieldError` unless ``parts`` names a field (or array entry) of the definition."""
    node: Node = ("name", defn.msg_type)
    for k, part in enumerate(parts):
        where = join_path(parts[:k + 1])
        if isinstance(part, int):
            if node[0] not in ("array", "sequence"):
                raise FieldError(f"no numeric field {join_path(parts)!r} ({join_path(parts[:k])} is not an array)")
            if node[0] == "array" and part >= node[2]:
                raise FieldError(f"no numeric field {join_path(parts)!r} ({join_path(parts[:k])} has {node[2]} "
                                 "entries)")
            node = node[1]
        else:
            if node[0] != "name":
                raise FieldError(f"no numeric field {join_path(parts)!r}")
            fields = dict(defn.fields_of(node[1]))
            if part not in fields:
                raise FieldError(f"no numeric field {join_path(parts)!r}" +
                                 (f" ({where} is not a field)" if k else ""))
            node = fields[part]


def _select(walked: _Walked, paths: Sequence[Sequence[str | int]]) -> list[tuple[str, int, str]]:
    """(leaf name, offset, dtype) of every numeric leaf under each path, paths in the order given; a path
    into a sequence this message has fewer entries of gives nothing."""
    out: list[tuple[str, int, str]] = []
    for want in paths:
        found = [(join_path(p), at, dt) for p, at, dt in walked.leaves if _matches(want, p)]
        for p, at, dt, count in walked.blocks:
            if _matches(want, p):
                size = np.dtype(dt).itemsize
                found += [(join_path((*p, i)), at + i * size, dt) for i in range(count)]
            elif _matches(p, tuple(want)) and len(want) == len(p) + 1 and isinstance(want[-1], int) \
                    and want[-1] < count:
                found.append((join_path(want), at + int(want[-1]) * np.dtype(dt).itemsize, dt))
        out += found
    return out


@dataclass(frozen=True)
class FieldValues:
    """The chosen fields of N messages.

    stamp_ns : (N,) int64 header (or ``stamp`` / ``timestamp`` field) stamps, 0 when the type has none
    values : (N, K) float64 as stored (no unit conversion)
    names : K leaf paths (``O_T_EE[0]`` ...)
    """

    stamp_ns: IntArray
    values: FloatArray
    names: tuple[str, ...]
    frame_id: str
    has_stamp: bool
    frame_ids_vary: bool = False


def _stamp_path(defn: Definition) -> tuple[str, ...] | None:
    """The stamp a message carries: ``header.stamp`` first, then a top-level ``stamp`` / ``timestamp``."""
    for candidate in _STAMP_FIELDS:
        parts = candidate.split(".")
        type_name = defn.msg_type
        ok = True
        for i, part in enumerate(parts):
            node = dict(defn.types.get(type_name, ())).get(part)
            if node is None or node[0] != "name":
                ok = False
                break
            type_name = node[1]
            if i == len(parts) - 1 and type_name not in TIME_TYPES:
                ok = False
        if ok:
            return tuple(parts)
    return None


def read_binary(pieces: Sequence[Packed], defn: Definition, encoding: str,
                paths: Sequence[str]) -> FieldValues:
    """Read the fields ``paths`` of every message in ``pieces`` (CDR or ROS 1), in message order.

    Raises
    ------
    FieldError
        A path the messages do not have, a field whose length varies between messages, or a
        message that does not fit its definition.
    """
    wanted = [split_path(p) for p in paths]
    for parts in wanted:
        check_path(defn, parts)
    stamp_path = _stamp_path(defn)
    frame_path = ("header", "frame_id")
    n_total = sum(len(p) for p in pieces)
    stamps = np.zeros(n_total, np.int64)
    values: FloatArray | None = None
    names: tuple[str, ...] = ()
    frame = ""
    frames: set[str] = set()
    offset = 0

    def store(walked: _Walked, rows: IntArray, mat: Any) -> None:
        nonlocal values, names, frame
        chosen = _select(walked, wanted)
        if values is None:
            values = np.empty((n_total, len(chosen)))
            names = tuple(c[0] for c in chosen)
            frame = walked.texts.get(frame_path, "")
        elif len(chosen) != values.shape[1]:
            raise FieldError(f"{', '.join(paths)} has {len(chosen)} values in some messages and "
                             f"{values.shape[1]} in others; name fixed-length fields or index them")
        frames.add(walked.texts.get(frame_path, ""))
        whole = len(rows) == 0 or (int(rows[-1]) - int(rows[0]) == len(rows) - 1)  # rows in order, no gaps
        target: Any = slice(offset + int(rows[0]), offset + int(rows[0]) + len(rows)) if whole and len(rows) \
            else offset + rows
        mat = np.ascontiguousarray(mat)
        for j, k, at, dtype in _runs(chosen):  # an array's entries read as one (n, k) view
            values[target, j:j + k] = column(mat, at, dtype, k)
        if stamp_path is not None and stamp_path in walked.stamps:
            at = walked.stamps[stamp_path]
            sec = column(mat, at, _order(walked) + ("i4" if encoding == "cdr" else "u4"))
            nsec = column(mat, at + 4, _order(walked) + "u4")
            stamps[target] = sec.astype(np.int64) * 1_000_000_000 + nsec.astype(np.int64)

    for piece in pieces:
        n = len(piece)
        if n == 0:
            continue
        size = piece.size
        for width in [int(w) for w in np.unique(size)]:
            index = np.flatnonzero(size == width).astype(np.int64)
            mat = piece.matrix(index if len(index) != n else None, width)
            walks = 0
            while len(index):
                walked = _Walker(defn, mat[0].tobytes(), encoding).walk()
                walks += 1
                ok = equal_ranges(mat, walked.message, walked.fixed) if walks <= _MAX_WALKS else \
                    np.eye(1, len(index), 0, dtype=bool)[0]
                if bool(ok.all()):  # the usual case: one layout, no copy of the messages
                    store(walked, index, mat)
                    break
                store(walked, index[ok], mat[ok])
                index, mat = index[~ok], mat[~ok]
        offset += n
    if values is None:
        values = np.zeros((0, len(wanted)))
    elif values.shape[1] == 0:
        raise FieldError(f"no numeric field {', '.join(paths)!r} in the messages (a sequence shorter than the index, "
                         "or no numbers under it)")
    return FieldValues(stamps, values, names, frame, stamp_path is not None, len(frames) > 1)


def _runs(chosen: Sequence[tuple[str, int, str]]) -> list[tuple[int, int, int, str]]:
    """Consecutive leaves of one dtype stored back to back, as (first column, count, byte offset, dtype)."""
    out: list[tuple[int, int, int, str]] = []
    for j, (_name, at, dtype) in enumerate(chosen):
        if out:
            first, k, start, kind = out[-1]
            if kind == dtype and at == start + k * np.dtype(dtype).itemsize:
                out[-1] = (first, k + 1, start, kind)
                continue
        out.append((j, 1, at, dtype))
    return out


def _order(walked: _Walked) -> str:
    """Byte order of a walked message ('<' or '>')."""
    if walked.fixed and walked.fixed[0] == (0, 4) and len(walked.message) >= 4:
        return ">" if walked.message[1] in (0, 2) else "<"
    return "<"


# ------------------------------------------------------------------------------------ JSON


def _lookup(obj: Any, parts: Sequence[str | int]) -> Any:
    for part in parts:
        if isinstance(part, int):
            if not isinstance(obj, list) or part >= len(obj):
                return None
            obj = obj[part]
        else:
            if not isinstance(obj, dict) or part not in obj:
                return None
            obj = obj[part]
    return obj


def _flatten(value: Any, prefix: str, out: list[tuple[str, float]]) -> None:
    if isinstance(value, int | float):  # (bool is an int)
        out.append((prefix, float(value)))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _flatten(v, f"{prefix}[{i}]", out)
    elif isinstance(value, dict):
        for k, v in value.items():
            _flatten(v, f"{prefix}.{k}", out)


def read_json(messages: Sequence[Any], paths: Sequence[str]) -> FieldValues:
    """The fields ``paths`` of JSON-decoded messages (dicts); a message without them is a row of NaN."""
    wanted = [split_path(p) for p in paths]
    n = len(messages)
    rows: list[list[float]] = []
    names: tuple[str, ...] = ()
    stamps = np.zeros(n, np.int64)
    has_stamp = False
    frame = ""
    for i, msg in enumerate(messages):
        flat: list[tuple[str, float]] = []
        for want in wanted:
            _flatten(_lookup(msg, want), join_path(want), flat)
        if not names and flat:
            names = tuple(name for name, _v in flat)
        rows.append([v for _n, v in flat] if len(flat) == len(names) else [float("nan")] * len(names))
        for candidate in _STAMP_FIELDS:
            stamp = _lookup(msg, candidate.split("."))
            if isinstance(stamp, dict) and "sec" in stamp:
                nsec = stamp.get("nanosec", stamp.get("nsec", 0))
                stamps[i] = int(stamp.get("sec") or 0) * 1_000_000_000 + int(nsec or 0)
                has_stamp = True
                break
        if i == 0:
            frame = str(_lookup(msg, ["header", "frame_id"]) or "")
    if not names:
        raise FieldError(f"no numeric field {', '.join(paths)!r} in the messages")
    values = np.array([r if len(r) == len(names) else [float("nan")] * len(names) for r in rows], np.float64)
    return FieldValues(stamps, values.reshape(n, len(names)), names, frame, has_stamp)
