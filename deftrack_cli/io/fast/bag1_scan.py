"""Sequential scanner of ROS 1 bag v2.0 files: raw messages per connection, chunk by chunk.

rosbags' ROS 1 reader seeks to every message through the index (about 100k messages/s here);
walking the records in file order is faster and, because it does not need the index at the end
of the file, also recovers the complete chunks of a truncated bag.  Format: the magic line, then
records ``<header_len><header fields name=value><data_len><data>``; chunks (op 5) hold connection
(op 7) and message data (op 2) records, compressed with bz2, lz4 or not at all, and are followed
by one index data record (op 4) per connection: ``(sec u32, nsec u32, offset u32)`` per message.
A chunk of plain message data records (the usual one) is taken apart in one compiled pass
(:func:`~deftrack_cli.io.fast.kernels.split_bag1_chunk`: headers parsed field by field, grouped by
connection, each connection's payloads copied into one :class:`~deftrack_cli.io.fast.batches.Packed`
batch).  Other chunks (connection records inside) go through their index with numpy: the message
records' headers are read as one ``(n, 50)`` byte matrix (checked against the first record's field
layout, the index's connection, lengths and overlaps; the bytes between messages hold no other
message).  Chunks without a usable index are walked record by record.
"""

from __future__ import annotations

import bz2
import mmap
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.io.fast import batches
from deftrack_cli.io.fast.batches import Packed, column, equal_ranges, gather_rows
from deftrack_cli.model import IntArray
from deftrack_cli.progress import bytes_read

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<II")
OP_MSG_DATA, OP_BAG_HEADER, OP_INDEX_DATA, OP_CHUNK, OP_CONNECTION = 0x02, 0x03, 0x04, 0x05, 0x07
MAGIC = b"#ROSBAG V2.0\n"
# Header fields of a message data record, each with its uint32 length prefix.
_OP_MSG = b"\x04\x00\x00\x00op=\x02"
_OP_CHUNK = b"\x04\x00\x00\x00op=\x05"
_CONN = b"\x09\x00\x00\x00conn="
_TIME_FIELD = b"\x0d\x00\x00\x00time="
_MSG_HEADER_LEN = len(_OP_MSG) + len(_CONN) + 4 + len(_TIME_FIELD) + 8


class Truncated(Exception):
    """The file ends inside a record."""


@dataclass
class Connection:
    topic: str
    msg_type: str  # ROS 1 spelling, e.g. geometry_msgs/PoseStamped
    log_parts: list[IntArray] = field(default_factory=list)  # (n,) int64 log times per batch
    pieces: list[Packed] = field(default_factory=list)  # raw messages per batch (wanted types only)
    keep: bool = True  # collect the raw messages (set from ``wanted`` when the connection record comes)
    msgdef: str = ""  # the embedded message definition

    @property
    def count(self) -> int:
        return sum(len(p) for p in self.log_parts)


Wanted = set[str] | Callable[[str, str], bool] | None  # ROS 1 type names, or (topic, type) -> keep
Sink = dict[int, tuple[list[int], list[bytes]]]  # connection id -> log times, raw messages (record walk)
Parts = list[tuple[int, IntArray, Packed | None]]  # connection id, log times, messages (indexed chunks)


@dataclass
class Scan:
    connections: dict[int, Connection]
    lost: str  # "" when the whole file was read


def by_index(order: IntArray, groups: Sequence[tuple[int, int]]) -> list[tuple[int, IntArray]]:
    """Positions in offset order of each channel's messages, in file order.

    ``order`` sorts the concatenated index entries by offset; ``groups`` are (channel id, number
    of entries) of the index records in that concatenation.  Returns (channel id, positions).
    """
    inverse = np.empty(len(order), np.int64)
    inverse[order] = np.arange(len(order), dtype=np.int64)
    found: dict[int, list[IntArray]] = {}
    pos = 0
    for cid, count in groups:
        found.setdefault(cid, []).append(inverse[pos:pos + count])
        pos += count
    return [(cid, np.sort(np.concatenate(parts))) for cid, parts in found.items()]


def _fields(header: Any) -> dict[bytes, Any]:
    out = {}
    pos, end = 0, len(header)
    while pos < end:
        (length,) = _U32.unpack_from(header, pos)
        item = header[pos + 4:pos + 4 + length]
        pos += 4 + length
        sep = bytes(item).index(b"=")
        out[bytes(item[:sep])] = item[sep + 1:]
    return out


def _decompress(kind: bytes, data: Any) -> Any:
    if kind == b"none":
        return data
    if kind == b"bz2":
        return bz2.decompress(data)
    if kind == b"lz4":
        import lz4.frame  # type: ignore[import-untyped]

        return lz4.frame.decompress(bytes(data))
    raise ValueError(f"unknown chunk compression {kind.decode(errors='replace')!r}")


def _records(buf: Any, start: int, end: int, conns: dict[int, Connection], wanted: Wanted,
             in_chunk: bool, sink: Sink, parts: Parts, indexes: list[tuple[int, bytes]] | None = None,
             compiled: bool = True) -> int:
    """Walk records in ``buf[start:end]``; returns the position after the last complete record.  ``compiled``:
    chunks are first offered to the compiled split (else walked here, record by record)."""
    pos = start
    while pos < end:
        if pos + 4 > end:
            raise Truncated
        (hlen,) = _U32.unpack_from(buf, pos)
        hstart = pos + 4
        if hstart + hlen + 4 > end:
            raise Truncated
        (dlen,) = _U32.unpack_from(buf, hstart + hlen)
        dstart = hstart + hlen + 4
        if dstart + dlen > end:
            raise Truncated
        if hlen == _MSG_HEADER_LEN:  # fast path: a message header is exactly op, conn and time, in any order
            hend = hstart + hlen
            if buf.find(_OP_MSG, hstart, hend) >= 0:
                c, t = buf.find(_CONN, hstart, hend), buf.find(_TIME_FIELD, hstart, hend)
                if c >= 0 and t >= 0:
                    cid = _U32.unpack_from(buf, c + 9)[0]
                    conn = conns[cid]
                    sec, nsec = _TIME.unpack_from(buf, t + 9)
                    logs, raws = sink.setdefault(cid, ([], []))
                    logs.append(sec * 1_000_000_000 + nsec)
                    if conn.keep:
                        raws.append(bytes(buf[dstart:dstart + dlen]))
                    pos = dstart + dlen
                    continue
        fields = _fields(buf[hstart:hstart + hlen])
        op = fields[b"op"][0]
        if op == OP_MSG_DATA:
            (cid,) = _U32.unpack_from(fields[b"conn"])
            sec, nsec = _TIME.unpack_from(fields[b"time"])
            conn = conns[cid]
            logs, raws = sink.setdefault(cid, ([], []))
            logs.append(sec * 1_000_000_000 + nsec)
            if conn.keep:
                raws.append(bytes(buf[dstart:dstart + dlen]))
        elif op == OP_CONNECTION:
            (cid,) = _U32.unpack_from(fields[b"conn"])
            if cid not in conns:
                info = _fields(buf[dstart:dstart + dlen])
                topic, msg_type = bytes(fields[b"topic"]).decode(), bytes(info[b"type"]).decode()
                keep = wanted is None or (wanted(topic, msg_type) if callable(wanted) else msg_type in wanted)
                msgdef = bytes(info.get(b"message_definition", b"")).decode("utf-8", errors="replace")
                conns[cid] = Connection(topic, msg_type, keep=keep, msgdef=msgdef)
        elif op == OP_CHUNK and not in_chunk:
            inner = _decompress(bytes(fields[b"compression"]), buf[dstart:dstart + dlen])
            taken = compiled and (_split(inner, conns, wanted, parts)
                                  or bool(indexes and _indexed(bytes(inner), indexes, conns, wanted, parts)))
            if not taken:
                try:
                    _records(inner, 0, len(inner), conns, wanted, True, sink, parts)
                except Truncated:
                    raise ValueError("a chunk is shorter than its records say") from None
        pos = dstart + dlen
    return pos


def _split(inner: Any, conns: dict[int, Connection], wanted: Wanted, parts: Parts) -> bool:
    """Take a chunk of plain message records apart in one compiled pass (:func:`~deftrack_cli.io.fast.kernels.
    split_bag1_chunk`); False (nothing added) for anything else: connection records, other header fields, a
    cut record, an unknown connection (the index or the record walk then reads it)."""
    from deftrack_cli.io.fast import kernels

    ids = np.array(sorted(conns), np.int64)
    keep = np.array([conns[c].keep for c in ids.tolist()], bool)
    status, groups, log_ns, payload, sizes = kernels.split_bag1_chunk(np.frombuffer(inner, np.uint8), ids, keep)
    if status != kernels.WALK_OK:
        return False
    for cid, wanted_here, (a, b, p, q, width) in zip(ids.tolist(), keep.tolist(), groups.tolist(), strict=True):
        if a == b:
            continue
        piece = None
        if wanted_here:
            if width > 0:
                piece = Packed(payload[p:q], None, None, width)
            else:
                size = sizes[a:b]
                piece = Packed(payload[p:q], np.cumsum(size) - size, size)
        parts.append((cid, log_ns[a:b], piece))
    return True


def _message_layout(first: bytes) -> tuple[tuple[tuple[int, int], ...], int, int] | None:
    """Fixed byte ranges, connection and time value offsets of a 42-byte message record header."""
    pos, conn_at, time_at = 4, -1, -1
    while pos < 4 + _MSG_HEADER_LEN:
        (length,) = _U32.unpack_from(first, pos)
        item = first[pos + 4:pos + 4 + length]
        if item.startswith(b"conn=") and length == 9:
            conn_at = pos + 4 + 5
        elif item.startswith(b"time=") and length == 13:
            time_at = pos + 4 + 5
        elif item != b"op=\x02":
            return None
        pos += 4 + length
    if conn_at < 0 or time_at < 0 or pos != 4 + _MSG_HEADER_LEN:
        return None
    cuts = sorted([(conn_at, conn_at + 4), (time_at, time_at + 8)])
    fixed = [(0, cuts[0][0]), (cuts[0][1], cuts[1][0]), (cuts[1][1], 4 + _MSG_HEADER_LEN)]
    return tuple((a, b) for a, b in fixed if b > a), conn_at, time_at


def _indexed(inner: bytes, indexes: list[tuple[int, bytes]], conns: dict[int, Connection], wanted: Wanted,
             parts: Parts) -> bool:
    """Take a chunk's messages apart with its index data records; False (nothing added) if they do not fit."""
    data = np.frombuffer(inner, np.uint8)
    size = len(data)
    width = 4 + _MSG_HEADER_LEN + 4  # header length, header, data length
    entries = [np.frombuffer(raw, "<u4").reshape(-1, 3) for _cid, raw in indexes]
    offsets = np.concatenate([e[:, 2] for e in entries]).astype(np.int64)
    if not len(offsets) or int(offsets.max()) + width > size:
        return False
    index_cid = np.concatenate([np.full(len(e), cid, np.int64) for (cid, _), e in zip(indexes, entries, strict=True)])
    order = np.argsort(offsets, kind="stable")
    off = offsets[order]
    head = gather_rows(data, off, width)
    layout = _message_layout(head[0].tobytes())
    if layout is None:
        return False
    fixed, conn_at, time_at = layout
    if not bool(equal_ranges(head, head[0].tobytes(), fixed).all()):
        return False
    cid = column(head, conn_at, "<u4").astype(np.int64)
    dlen = column(head, width - 4, "<u4").astype(np.int64)
    ends = off + width + dlen
    if not bool((cid == index_cid[order]).all()) or int(ends.max()) > size or bool((off[1:] < ends[:-1]).any()):
        return False
    # Between the indexed messages: connection records only (a message there = incomplete index).
    gap_start = np.concatenate([[0], ends])
    gap_end = np.concatenate([off, [size]])
    for a, b in zip(gap_start[gap_end > gap_start].tolist(), gap_end[gap_end > gap_start].tolist(), strict=True):
        sink: Sink = {}
        try:
            _records(inner, a, b, conns, wanted, True, sink, [])
        except (Truncated, ValueError, KeyError, struct.error):
            return False
        if sink:
            return False
    if any(c not in conns for c, _ in indexes):
        return False  # the record walk raises KeyError for a message of an unknown connection
    log_ns = column(head, time_at, "<u4").astype(np.int64) * 1_000_000_000 + column(head, time_at + 4, "<u4")
    for conn_id, sel in by_index(order, [(c, len(e)) for (c, _), e in zip(indexes, entries, strict=True)]):
        keep = conns[conn_id].keep
        parts.append((conn_id, log_ns[sel], Packed.gather(data, off[sel] + width, dlen[sel]) if keep else None))
    return True


def _index_records(buf: Any, pos: int, size: int) -> tuple[list[tuple[int, bytes]], int]:
    """The index data records right after a chunk: (connection id, (sec, nsec, offset) u32 triples), and
    the position after them."""
    out = []
    while pos + 4 <= size:
        (hlen,) = _U32.unpack_from(buf, pos)
        if pos + 8 + hlen > size:
            break
        (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
        if pos + 8 + hlen + dlen > size:
            break
        try:
            fields = _fields(buf[pos + 4:pos + 4 + hlen])
        except (ValueError, struct.error):
            break
        if fields.get(b"op", b"")[:1] != bytes([OP_INDEX_DATA]):
            break
        (ver,) = _U32.unpack_from(fields[b"ver"])
        (cid,) = _U32.unpack_from(fields[b"conn"])
        (count,) = _U32.unpack_from(fields[b"count"])
        if ver != 1 or dlen != 12 * count:
            return [], pos
        start = pos + 8 + hlen
        out.append((cid, bytes(buf[start:start + dlen])))
        pos = start + dlen
    return out, pos


def scan_bag1(path: Path, wanted: Wanted = None) -> Scan:
    """Read every message of a ROS 1 bag in file order.

    Parameters
    ----------
    wanted : set of ROS 1 type names, callable (topic, ROS 1 type) -> bool, or None
        Keep the raw bytes only for these types / topics (log times are kept for every message).

    Raises
    ------
    ValueError, struct.error, KeyError, OSError
        Not a v2.0 bag, or corrupted beyond the first records; callers wrap them in LogError.
    """
    conns: dict[int, Connection] = {}
    with path.open("rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        if buf[:len(MAGIC)] != MAGIC:
            raise ValueError("not a ROS 1 bag v2.0 (bad magic line)")
        size = len(buf)
        # Records one by one at the top level so that a cut file keeps its complete chunks.
        pos, lost = len(MAGIC), ""
        while pos < size:
            bytes_read(pos, size)  # the progress bar's reading stage
            try:
                pos = _top_record(buf, pos, size, conns, wanted, size >= batches.COMPILED_FROM_BYTES)
            except Truncated:
                n = sum(c.count for c in conns.values())
                lost = (f"the bag of {size} bytes is truncated: the {n} messages of its complete chunks were "
                        f"read, the rest is lost")
                break
            except (ValueError, KeyError, struct.error, OSError, EOFError) as err:
                n = sum(c.count for c in conns.values())
                if n == 0:
                    raise
                lost = (f"the bag is corrupted after byte {pos} of {size} ({err}): the {n} messages before it "
                        f"were read, the rest is lost")
                break
    return Scan(conns, lost)


def _top_record(buf: Any, pos: int, size: int, conns: dict[int, Connection], wanted: Wanted, compiled: bool) -> int:
    if pos + 4 > size:
        raise Truncated
    (hlen,) = _U32.unpack_from(buf, pos)
    if pos + 4 + hlen + 4 > size:
        raise Truncated
    (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
    end = pos + 8 + hlen + dlen
    if end > size:
        raise Truncated
    # Parse into scratch containers first so that a chunk cut in the middle adds nothing.
    scratch = dict(conns)
    sink: Sink = {}
    parts: Parts = []
    indexes, after = None, end
    if buf.find(_OP_CHUNK, pos + 4, pos + 4 + hlen) >= 0:
        indexes, after = _index_records(buf, end, size)  # skipped afterwards: they only index this chunk
    _records(buf, pos, end, scratch, wanted, False, sink, parts, indexes, compiled)
    conns.update(scratch)
    for cid, log_ns, piece in parts:
        conns[cid].log_parts.append(log_ns)
        if piece is not None:
            conns[cid].pieces.append(piece)
    for cid, (logs, raws) in sink.items():
        conns[cid].log_parts.append(np.array(logs, np.int64))
        if raws or conns[cid].keep:
            conns[cid].pieces.append(Packed.from_bytes(raws))
    return int(after)
