"""Byte-level codecs for the ROS message types deftrack converts (CDR for ROS 2, ROS 1 serialisation).

Decoding works on :class:`~deftrack_cli.io.fast.batches.Packed` batches (many raw messages in one
numpy byte buffer, as the scanners cut them out of whole chunks) without one Python object per
message.  Messages are grouped by length; within a group, one message is parsed in Python into a
:class:`_Template` (byte offsets of its stamps and float64 runs, plus every other byte:
encapsulation, string lengths, frame ids, padding).  All messages whose other bytes equal the template's share its
layout, so their stamps and doubles are read for the whole group with numpy slices of an
``(n, L)`` byte matrix; the rest of the group gets its own template.  A frame id of another
length changes the message length (and in CDR the alignment of what follows), so it lands in
another group with its own template.  Fixed-layout batches whose messages all share one length
are first decoded whole by :func:`~deftrack_cli.io.fast.kernels.decode_fixed_rows` (one compiled pass
checking every message's fixed bytes against the template of that length); a batch where any
message differs is split by layout as above.  Types: PoseStamped, WrenchStamped, Vector3Stamped,
TransformStamped, Odometry, Pose, Wrench, Float64 (fixed layouts), JointState and TFMessage
(sequences).  Too many layouts fall back to a per-message loop; what is not decoded here at all
(big-endian CDR, JointStates whose names change, an unusual layout) makes a decoder return None,
and the caller takes rosbags' objects (:mod:`deftrack_cli.io.ros_objects`), with the same result.

Encoding works the other way round: a message layout is built once (:class:`_Builder`, or by hand
for the fixed layouts) and parsed by the same :func:`_parse`; N messages are then a
:class:`~deftrack_cli.io.fast.batches.Templated` batch of that template with N stamps and rows of
doubles, which the writers render with compiled loops (:mod:`deftrack_cli.io.fast.kernels`), straight
into MCAP chunk records.

CDR: 4-byte encapsulation header, then little-endian data aligned relative to the byte after
it; strings are uint32 length (counting the NUL) + bytes + NUL.  ROS 1: little-endian, no
alignment, strings are uint32 length + bytes, the header starts with a uint32 ``seq``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from deftrack_cli.io.fast.batches import (
    Batch,
    Encoding,
    Packed,
    Templated,
    U8Array,
    as_pieces,
    column,
    equal_ranges,
)
from deftrack_cli.model import FloatArray, IntArray

JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
MAX_LAYOUTS = 64  # per batch; more (e.g. a counter in every frame id) -> per-message loop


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


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) // size * size


def _all_raws(pieces: Sequence[Packed]) -> list[bytes]:
    return [m for p in pieces for m in p.to_list()]


# ------------------------------------------------------------------------------------ layouts


class _NoFastPath(Exception):
    """This batch is not decoded column-wise (too many layouts, unusual message)."""


@dataclass(frozen=True)
class _Template:
    """Wire layout of one message: where its stamps and doubles are, and the bytes that fix the layout."""

    message: bytes
    fixed: tuple[tuple[int, int], ...]  # byte ranges that another message must share to have this layout
    stamps: tuple[int, ...]  # byte offsets of (sec, nanosec) pairs, in wire order
    blocks: tuple[tuple[int, int], ...]  # (byte offset, count) of float64 runs, in wire order
    texts: tuple[str, ...]  # strings, in wire order
    counts: tuple[int, ...]  # sequence lengths, in wire order


class _Cursor:
    """Walks one message, recording the bytes that vary from message to message (stamps, doubles, seq)."""

    def __init__(self, data: bytes, encoding: Encoding) -> None:
        self.data = data
        self.cdr = encoding == "cdr"
        self.base = 4 if self.cdr else 0
        self.pos = 0  # relative to base (CDR alignment is relative to the byte after the encapsulation)
        self.variable: list[tuple[int, int]] = []
        self.stamps: list[int] = []
        self.blocks: list[tuple[int, int]] = []
        self.texts: list[str] = []
        self.counts: list[int] = []

    def _take(self, size: int, align: int) -> int:
        if self.cdr:
            self.pos = _align(self.pos, align)
        at = self.base + self.pos
        if at + size > len(self.data):
            raise struct.error(f"message of {len(self.data)} bytes ends inside a field at byte {at}")
        self.pos += size
        return at

    def u32(self) -> int:
        at = self._take(4, 4)
        value: int = struct.unpack_from("<I", self.data, at)[0]
        return value

    def count(self) -> int:
        value = self.u32()
        self.counts.append(value)
        return value

    def seq(self) -> None:
        at = self._take(4, 4)
        self.variable.append((at, at + 4))

    def stamp(self) -> None:
        at = self._take(8, 4)
        self.variable.append((at, at + 8))
        self.stamps.append(at)

    def string(self) -> None:
        length = self.u32()
        at = self._take(length, 1)
        text_len = length - 1 if self.cdr and length > 0 else length  # CDR counts the NUL
        self.texts.append(self.data[at:at + text_len].decode("utf-8", errors="replace"))

    def header(self) -> None:
        if not self.cdr:
            self.seq()
        self.stamp()
        self.string()

    def doubles(self, k: int) -> None:
        if k == 0:
            return
        at = self._take(8 * k, 8)
        self.variable.append((at, at + 8 * k))
        self.blocks.append((at, k))

    def template(self, exact: bool) -> _Template:
        end = self.base + self.pos
        if exact and end != len(self.data):
            raise _NoFastPath
        fixed, pos = [], 0
        for a, b in sorted(self.variable):
            if a > pos:
                fixed.append((pos, a))
            pos = max(pos, b)
        if end > pos:
            fixed.append((pos, end))
        return _Template(self.data, tuple(fixed), tuple(self.stamps), tuple(self.blocks), tuple(self.texts),
                         tuple(self.counts))


class _Builder:
    """Writes one message field by field (the inverse of :class:`_Cursor`), with CDR alignment."""

    def __init__(self, encoding: Encoding) -> None:
        self.cdr = encoding == "cdr"
        self.data = bytearray(b"\x00\x01\x00\x00" if self.cdr else b"")  # little-endian CDR encapsulation
        self.base = len(self.data)

    def _align(self, size: int) -> None:
        if self.cdr:
            self.data += bytes(-(len(self.data) - self.base) % size)

    def u32(self, value: int) -> None:
        self._align(4)
        self.data += struct.pack("<I", value)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8")
        self.u32(len(raw) + 1 if self.cdr else len(raw))  # CDR counts the NUL
        self.data += raw + (b"\x00" if self.cdr else b"")

    def header(self, frame_id: str) -> None:
        """Header with seq (ROS 1) and stamp 0."""
        for _ in range(2 if self.cdr else 3):
            self.u32(0)
        self.string(frame_id)

    def doubles(self, k: int) -> None:
        if k:
            self._align(8)
            self.data += bytes(8 * k)


def _parse(data: bytes, msg_type: str, encoding: Encoding) -> _Template:
    """Template of one message.

    Raises
    ------
    struct.error
        The message is shorter than its fields say (corrupted).
    _NoFastPath
        Trailing bytes after a sequence type (not the standard layout).
    """
    cur = _Cursor(data, encoding)
    layout = LAYOUTS.get(msg_type)
    if layout is not None:
        if layout.has_header:
            cur.header()
        for _ in range(layout.n_strings):
            cur.string()
        cur.doubles(layout.n_doubles)
        return cur.template(exact=False)  # e.g. Odometry's covariance and twist follow, unread
    if msg_type == JOINT_STATE:
        cur.header()
        for _ in range(cur.count()):
            cur.string()
        for _ in range(3):  # position, velocity, effort
            cur.doubles(cur.count())
        return cur.template(exact=True)
    if msg_type == TF_MESSAGE:
        for _ in range(cur.count()):
            cur.header()
            cur.string()  # child_frame_id
            cur.doubles(7)
        return cur.template(exact=True)
    raise ValueError(f"no wire layout for {msg_type}")


def _layouts(piece: Packed, msg_type: str, encoding: Encoding) -> list[tuple[_Template, IntArray | None, U8Array]]:
    """Split a batch into groups sharing one layout: (template, message indices (n,), (n, L) bytes).

    The indices are None when the group is the whole batch in order (the usual case).
    """
    out: list[tuple[_Template, IntArray | None, U8Array]] = []
    n = len(piece)
    if n == 0:
        return out
    size = piece.size if piece.width is None else None
    widths: list[int] = [int(piece.width or 0)] if size is None else \
        [int(size[0])] if bool((size == size[0]).all()) else [int(w) for w in np.unique(size)]
    for width in widths:
        index: IntArray | None = None if len(widths) == 1 else np.flatnonzero(size == width)
        mat = piece.matrix(index, width)
        while True:
            tpl = _parse(mat[0].tobytes(), msg_type, encoding)
            ok = equal_ranges(mat, tpl.message, tpl.fixed)
            if bool(ok.all()):
                out.append((tpl, index, mat))
                break
            if index is None:
                index = np.arange(n, dtype=np.int64)
            out.append((tpl, index[ok], mat[ok]))
            if len(out) > MAX_LAYOUTS:
                raise _NoFastPath
            index, mat = index[~ok], mat[~ok]
    return out


def _stamp_ns(mat: U8Array, at: int, encoding: Encoding) -> IntArray:
    sec = column(mat, at, "<i4" if encoding == "cdr" else "<u4")
    out: IntArray = sec.astype(np.int64) * 1_000_000_000 + column(mat, at + 4, "<u4")
    return out


def _doubles(mat: U8Array, at: int, k: int) -> FloatArray:
    out: FloatArray = column(mat, at, "<f8", k)
    return out


def _put(out: Any, rows: IntArray | None, offset: int, values: Any) -> None:
    """``out[offset + rows] = values``; ``rows`` None: the whole batch in order (a slice)."""
    if rows is None:
        out[offset:offset + len(values)] = values
    else:
        out[offset + rows] = values


# ------------------------------------------------------------------------------------ fixed layouts


class _CompiledFixed:
    """Decodes whole fixed-width batches with :func:`~deftrack_cli.io.fast.kernels.decode_fixed_rows`.

    One template per message length, parsed from the first batch of that length; a batch is taken
    only when every message shares the template's fixed bytes (so the same layout, frame id
    included), else :meth:`decode` returns False and the caller splits it by layout as before.
    """

    def __init__(self, msg_type: str, encoding: Encoding, stamp: IntArray, values: FloatArray) -> None:
        self.msg_type, self.encoding, self.stamp, self.values = msg_type, encoding, stamp, values
        self.values_u64 = values.reshape(-1).view(np.uint64)
        self.has_header = LAYOUTS[msg_type].has_header
        self.templates: dict[int, tuple[_Template, tuple[Any, Any, Any]] | None] = {}

    def _template(self, piece: Packed, width: int) -> tuple[_Template, tuple[Any, Any, Any]] | None:
        from deftrack_cli.io.fast.kernels import fixed_words

        if width not in self.templates:
            entry = None
            try:
                tpl = _parse(piece.message(0), self.msg_type, self.encoding) \
                    if self.encoding != "cdr" or piece.little_endian_cdr() else None
            except struct.error:
                tpl = None  # the layout-by-layout path reports it
            if tpl is not None and width >= 8 and len(tpl.blocks) == 1 and len(tpl.stamps) == int(self.has_header):
                entry = (tpl, fixed_words(np.frombuffer(tpl.message, np.uint8), tpl.fixed))
            self.templates[width] = entry
        return self.templates[width]

    def decode(self, piece: Packed, offset: int) -> tuple[bool, str | None]:
        """Rows ``offset...`` from ``piece``: whether it was decoded whole, and the frame id of its template
        (None: no header, or an empty batch).  Batches write disjoint rows: two threads may decode at once."""
        from deftrack_cli.io.fast.kernels import decode_fixed_rows

        width = piece.width
        if width is None or not len(piece):
            return width is not None, None
        entry = self._template(piece, width)
        if entry is None:
            return False, None
        tpl, (word_at, word_mask, word_value) = entry
        stamp_at = tpl.stamps[0] if self.has_header else -1
        at, k = tpl.blocks[0]
        if len(piece.buf) != width * len(piece) or offset + len(piece) > len(self.stamp):
            return False, None  # (the kernel does not check bounds)
        bad = decode_fixed_rows(piece.buf, width, word_at, word_mask, word_value, stamp_at, self.encoding == "cdr",
                                at, k, self.stamp, self.values_u64, offset)
        return int(bad) == 0, tpl.texts[0] if self.has_header else None

    def decode_all(self, pieces: Sequence[Packed], offsets: Sequence[int]) -> list[tuple[bool, str | None]]:
        """:meth:`decode` of every batch; those of a long topic on two threads (the kernel leaves the GIL)."""
        if offsets[-1] < _THREADED_MESSAGES or len(pieces) < 2:
            return [self.decode(piece, offset) for piece, offset in zip(pieces, offsets, strict=False)]
        from concurrent.futures import ThreadPoolExecutor

        for piece in pieces:  # the templates first, so that the threads only read them
            if piece.width is not None and len(piece):
                self._template(piece, piece.width)
        with ThreadPoolExecutor(max_workers=2) as pool:
            return list(pool.map(self.decode, pieces, offsets[:-1]))


COMPILED_FROM_MESSAGES = 50_000  # a topic this long is decoded by the compiled pass (numba loaded for it)
_THREADED_MESSAGES = 200_000  # a topic this long is decoded on two threads (fewer: not worth a thread's start)


def decode_fixed(raws: Sequence[Any], msg_type: str, encoding: Encoding) -> FixedDecoded | None:
    """Decode N messages of a fixed-layout type into stamps and doubles; None for big-endian CDR
    (the caller decodes rosbags' objects instead).

    ``raws``: raw messages (bytes) or :class:`Packed` batches.

    Raises
    ------
    struct.error
        A message is shorter than its layout says (corrupted data); callers wrap it in LogError.
    """
    pieces = as_pieces(raws)
    layout = LAYOUTS[msg_type]
    n = sum(len(p) for p in pieces)
    k = layout.n_doubles
    if n == 0:
        return FixedDecoded(np.zeros(0, np.int64), np.zeros((0, k)), "", "", False)
    first_piece = next(p for p in pieces if len(p))
    if encoding == "cdr" and not first_piece.little_endian_cdr():
        return None  # big-endian CDR: rosbags decodes it

    def all_little_endian() -> bool:  # checked only when a batch is not decoded whole (it reads every message)
        return encoding != "cdr" or all(p.little_endian_cdr() for p in pieces)

    try:
        first = _parse(first_piece.message(0), msg_type, encoding)
    except struct.error:
        if not all_little_endian():
            return None
        raise
    frame = first.texts[0] if layout.has_header else ""
    child = first.texts[1] if len(first.texts) > 1 else ""
    stamp = np.zeros(n, np.int64)
    values = np.empty((n, k))
    vary = False
    compiled = _CompiledFixed(msg_type, encoding, stamp, values)
    offsets = np.cumsum([0, *(len(p) for p in pieces)]).tolist()
    # a short topic is split by layout with numpy alone: loading the compiled decoder would cost more
    decoded = compiled.decode_all(pieces, offsets) if n >= COMPILED_FROM_MESSAGES else [(False, None)] * len(pieces)
    checked = False
    try:
        for piece, offset, (whole, piece_frame) in zip(pieces, offsets, decoded, strict=False):
            if whole:  # one layout throughout (the usual case)
                vary = vary or (piece_frame is not None and piece_frame != frame)
                continue
            if not checked:
                checked = True
                if not all_little_endian():
                    return None  # big-endian CDR: rosbags decodes it
            for tpl, index, mat in _layouts(piece, msg_type, encoding):
                if layout.has_header:
                    _put(stamp, index, offset, _stamp_ns(mat, tpl.stamps[0], encoding))
                    vary = vary or tpl.texts[0] != frame
                _put(values, index, offset, _doubles(mat, *tpl.blocks[0]))
    except _NoFastPath:
        return _decode_loop(_all_raws(pieces), msg_type, encoding, frame, child)
    return FixedDecoded(stamp, values, frame, child, vary)


def _decode_loop(raws: Sequence[bytes], msg_type: str, encoding: Encoding, frame: str, child: str) -> FixedDecoded:
    """One template per message (many different frame ids)."""
    layout = LAYOUTS[msg_type]
    n, k = len(raws), layout.n_doubles
    stamp = np.zeros(n, np.int64)
    values = np.empty((n, k))
    vary = False
    for i, raw in enumerate(raws):
        tpl = _parse(raw, msg_type, encoding)
        mat = np.frombuffer(raw, np.uint8).reshape(1, -1)
        if layout.has_header:
            stamp[i] = _stamp_ns(mat, tpl.stamps[0], encoding)[0]
            vary = vary or tpl.texts[0] != frame
        values[i] = _doubles(mat, *tpl.blocks[0])[0]
    return FixedDecoded(stamp, values, frame, child, vary)


# --------------------------------------------------------------------------------------- encoding


def encode_fixed(msg_type: str, encoding: Encoding, t_ns: IntArray, values: FloatArray,
                 frame_id: str = "") -> list[bytes]:
    """:func:`encode_fixed_batch` as one bytes object per message."""
    return encode_fixed_batch(msg_type, encoding, t_ns, values, frame_id).to_list()


def encode_fixed_batch(msg_type: str, encoding: Encoding, t_ns: IntArray, values: FloatArray,
                       frame_id: str = "") -> Templated:
    """Serialise N fixed-layout messages (header stamp = ``t_ns``, ROS 1 seq = index) as one batch.

    t_ns : (N,) int64 [ns]; values : (N, n_doubles) float64.  Only types with no strings after the
    header (PoseStamped, WrenchStamped, Vector3Stamped, Pose, Wrench, Float64) are supported here.
    Returns the N messages of one width as a :class:`Templated` batch (no per-message objects).
    """
    layout = LAYOUTS[msg_type]
    if layout.n_strings:
        raise ValueError(f"encode_fixed does not support {msg_type}")
    k = layout.n_doubles
    if np.shape(values) != (len(t_ns), k):
        raise ValueError(f"encode_fixed: values of shape {np.shape(values)} for {len(t_ns)} {msg_type}")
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
    template = head + bytes(prefix_len) + string + bytes(8 * k)
    stamp_at = len(head) + (4 if encoding == "ros1" else 0) if layout.has_header else -1
    return Templated(template, t_ns, stamp_at, encoding, [(len(template) - 8 * k, values)])


def encode_joint_states(names: Sequence[str], frame_id: str, t_ns: IntArray, arrays: dict[str, FloatArray],
                        encoding: Encoding) -> Batch:
    """Serialise N JointState messages with the same joint names into one batch.

    t_ns : (N,) int64 header stamps [ns] (ROS 1 seq = index); arrays : "position" / "velocity" /
    "effort" -> (N, J) float64 with J = len(names), the fields left out are empty.  Every message
    then has one layout: a template with zero stamp and doubles is built (:class:`_Builder`) and
    parsed (:func:`_parse`) for where its stamp and doubles lie; the messages are copies of it with
    their own stamp, seq and doubles (:class:`Templated`).  The bytes are rosbags' for every message
    (tests/io/test_write_fast.py compares them); rosbags' typestore is not loaded (~0.2 s).
    """
    n, j = len(t_ns), len(names)
    fields = [fld for fld in _JOINT_FIELDS if fld in arrays]
    if any(np.shape(arrays[fld]) != (n, j) for fld in fields):
        raise ValueError("encode_joint_states: every array must be (N, len(names))")
    if n == 0:
        return Packed(np.zeros(0, np.uint8), np.zeros(0, np.int64), np.zeros(0, np.int64))
    out = _Builder(encoding)
    out.header(frame_id)
    out.u32(j)
    for name in names:
        out.string(name)
    for fld in _JOINT_FIELDS:
        out.u32(j if fld in arrays else 0)
        out.doubles(j if fld in arrays else 0)
    message = bytes(out.data)
    tpl = _parse(message, JOINT_STATE, encoding)
    blocks = [(at, k) for at, k in tpl.blocks if k]
    if j == 0:
        fields = []  # empty arrays: nothing to write
    if tpl.texts != (frame_id, *names) or len(tpl.stamps) != 1 or [k for _at, k in blocks] != [j] * len(fields):
        raise ValueError("encode_joint_states: the JointState template is not the layout parsed")  # (a bug)
    return Templated(message, t_ns, tpl.stamps[0], encoding,
                     [(at, arrays[fld]) for fld, (at, _k) in zip(fields, blocks, strict=True)])


def encode_strings_packed(texts: Sequence[str], codes: IntArray, encoding: Encoding) -> Packed:
    """std_msgs/String messages of ``texts[codes[i]]`` for every i, in one batch.

    texts : the distinct strings (labels); codes : (N,) int64 indices into them.  Each distinct
    message is encoded once (a table), the batch is made from the table with numpy.
    """
    table = [encode_string(text, encoding) for text in texts]
    codes = np.asarray(codes, np.int64)
    if len(codes) and (int(codes.min()) < 0 or int(codes.max()) >= len(texts)):
        raise ValueError("encode_strings_packed: a code outside the table")
    lengths = {len(m) for m in table}
    if len(lengths) == 1:
        width = lengths.pop()
        rows = np.frombuffer(b"".join(table), np.uint8).reshape(len(table), width)
        return Packed(rows[codes].reshape(-1), None, None, width)
    return Packed.from_bytes([table[c] for c in codes.tolist()])


def encode_string(text: str, encoding: Encoding) -> bytes:
    """One std_msgs/String message: CDR (encapsulation, length counting the NUL, bytes, NUL) or ROS 1."""
    data = text.encode("utf-8")
    if encoding == "cdr":
        return b"\x00\x01\x00\x00" + struct.pack("<I", len(data) + 1) + data + b"\x00"
    return struct.pack("<I", len(data)) + data


def decode_strings(raws: Sequence[Any], encoding: Encoding) -> list[str] | None:
    """The texts of N std_msgs/String messages (the inverse of :func:`encode_string`), or None when a
    message is not one such message in little-endian CDR or ROS 1 (rosbags decodes it then, and says
    what is wrong).

    ``raws``: raw messages (bytes) or :class:`Packed` batches.  A log's strings repeat (phase labels,
    states): each distinct message is decoded once.
    """
    texts: dict[bytes, str] = {}
    out: list[str] = []
    for piece in as_pieces(raws):
        for raw in piece.to_list():
            text = texts.get(raw)
            if text is None:
                text = _string_of(raw, encoding)
                if text is None:
                    return None
                texts[raw] = text
            out.append(text)
    return out


def _string_of(raw: bytes, encoding: Encoding) -> str | None:
    head = 4 if encoding == "cdr" else 0
    if len(raw) < head + 4 or (encoding == "cdr" and raw[:2] != b"\x00\x01"):
        return None
    (n,) = struct.unpack_from("<I", raw, head)
    end = head + 4 + n
    if encoding == "cdr":  # the length counts a closing NUL; a writer may pad the message to 4 bytes
        if n < 1 or raw[end - 1:end] != b"\x00" or not end <= len(raw) < end + 4 or raw[end:].strip(b"\x00"):
            return None
        end -= 1
    elif len(raw) != end:
        return None
    try:
        return raw[head + 4:end].decode("utf-8")
    except UnicodeDecodeError:
        return None


# ------------------------------------------------------------------------------------ sequences


@dataclass(frozen=True)
class JointStatesDecoded:
    """N JointState messages with the same joint names: stamps (N,), names (J,), arrays (N, J) per field."""

    stamp_ns: IntArray
    frame_id: str
    names: tuple[str, ...]
    arrays: dict[str, FloatArray]  # "position" / "velocity" / "effort", only the fields present


_JOINT_FIELDS = ("position", "velocity", "effort")


def decode_joint_states_fixed(raws: Sequence[Any], encoding: Encoding) -> JointStatesDecoded | None:
    """Column-wise JointState decoding when every message has the same joint names and fields, else None.

    A field is present when its length equals the number of names; other lengths than 0 or that
    mean None (rosbags' objects are then decoded one by one).
    """
    pieces = as_pieces(raws)
    n = sum(len(p) for p in pieces)
    if n == 0 or (encoding == "cdr" and not all(p.little_endian_cdr() for p in pieces)):
        return None
    try:
        first = _parse(next(p for p in pieces if len(p)).message(0), JOINT_STATE, encoding)
        signature = (first.texts[1:], first.counts)
        count = first.counts[0]
        if any(k not in (0, count) for k in first.counts[1:]):
            return None
        present = [fld for fld, k in zip(_JOINT_FIELDS, first.counts[1:], strict=True) if k and k == count]
        stamp = np.zeros(n, np.int64)
        arrays = {fld: np.empty((n, count)) for fld in present}
        offset = 0
        for piece in pieces:
            for tpl, index, mat in _layouts(piece, JOINT_STATE, encoding):
                if (tpl.texts[1:], tpl.counts) != signature:
                    return None
                _put(stamp, index, offset, _stamp_ns(mat, tpl.stamps[0], encoding))
                for fld, (at, k) in zip(present, tpl.blocks, strict=True):
                    _put(arrays[fld], index, offset, _doubles(mat, at, k))
            offset += len(piece)
    except _NoFastPath:
        return None
    return JointStatesDecoded(stamp, first.texts[0], tuple(first.texts[1:]), arrays)


@dataclass(frozen=True)
class TransformsDecoded:
    """The transforms of one child frame in N TFMessages: message index (M,), stamps (M,), values (M, 7)."""

    parent: str  # of its first transform, without leading/trailing '/'
    child: str
    rows: IntArray
    stamp_ns: IntArray
    values: FloatArray  # x y z qx qy qz qw


def decode_tf(raws: Sequence[Any], encoding: Encoding) -> list[TransformsDecoded] | None:
    """TFMessages column-wise, one entry per child frame in order of first appearance, else None.

    Within a child frame, transforms are in message order (and in array order within a message).
    """
    pieces = as_pieces(raws)
    if encoding == "cdr" and not all(p.little_endian_cdr() for p in pieces):
        return None
    parts: dict[str, list[tuple[str, IntArray, int, IntArray, FloatArray]]] = {}
    offset = 0
    try:
        for piece in pieces:
            for tpl, index, mat in _layouts(piece, TF_MESSAGE, encoding):
                rows = (np.arange(len(mat), dtype=np.int64) if index is None else index) + offset
                for j, (at, block) in enumerate(zip(tpl.stamps, tpl.blocks, strict=True)):
                    parent, child = tpl.texts[2 * j].strip("/"), tpl.texts[2 * j + 1].strip("/")
                    parts.setdefault(child, []).append((parent, rows, j, _stamp_ns(mat, at, encoding),
                                                        _doubles(mat, *block)))
            offset += len(piece)
    except _NoFastPath:
        return None
    out = []
    for child, items in parts.items():
        rows = np.concatenate([it[1] for it in items])
        within = np.concatenate([np.full(len(it[1]), it[2], np.int64) for it in items])
        which = np.concatenate([np.full(len(it[1]), i, np.int64) for i, it in enumerate(items)])
        order = np.lexsort((within, rows))
        out.append(TransformsDecoded(items[int(which[order[0]])][0], child, rows[order],
                                     np.concatenate([it[3] for it in items])[order],
                                     np.concatenate([it[4] for it in items])[order]))
    out.sort(key=lambda d: (int(d.rows[0]), _first_within(d, parts)))
    return out


def _first_within(dec: TransformsDecoded, parts: dict[str, list[tuple[str, IntArray, int, IntArray, FloatArray]]]
                  ) -> int:
    """Array position of a child frame's first transform inside its first message (orders two children)."""
    first_row = int(dec.rows[0])
    return min(it[2] for it in parts[dec.child] if bool((it[1] == first_row).any()))
