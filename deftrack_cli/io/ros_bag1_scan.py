"""Sequential scanner of ROS 1 bag v2.0 files: raw messages per connection, chunk by chunk.

rosbags' ROS 1 reader seeks to every message through the index (about 100k messages/s here);
walking the records in file order is about 4x faster and, because it does not need the index at
the end of the file, also recovers the complete chunks of a truncated bag.  Format: the magic
line, then records ``<header_len><header fields name=value><data_len><data>``; chunks (op 5)
hold connection (op 7) and message data (op 2) records, compressed with bz2, lz4 or not at all.
"""

from __future__ import annotations

import bz2
import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_U32 = struct.Struct("<I")
_TIME = struct.Struct("<II")
OP_MSG_DATA, OP_BAG_HEADER, OP_CHUNK, OP_CONNECTION = 0x02, 0x03, 0x05, 0x07
MAGIC = b"#ROSBAG V2.0\n"
# Header fields of a message data record, each with its uint32 length prefix.
_OP_MSG = b"\x04\x00\x00\x00op=\x02"
_CONN = b"\x09\x00\x00\x00conn="
_TIME_FIELD = b"\x0d\x00\x00\x00time="
_MSG_HEADER_LEN = len(_OP_MSG) + len(_CONN) + 4 + len(_TIME_FIELD) + 8


class Truncated(Exception):
    """The file ends inside a record."""


@dataclass
class Connection:
    topic: str
    msg_type: str  # ROS 1 spelling, e.g. geometry_msgs/PoseStamped
    log_ns: list[int] = field(default_factory=list)
    raws: list[bytes] = field(default_factory=list)


@dataclass
class Scan:
    connections: dict[int, Connection]
    lost: str  # "" when the whole file was read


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


def _records(buf: Any, start: int, end: int, conns: dict[int, Connection], wanted: set[str] | None,
             in_chunk: bool) -> int:
    """Walk records in ``buf[start:end]``; returns the position after the last complete record."""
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
                    conn = conns[_U32.unpack_from(buf, c + 9)[0]]
                    sec, nsec = _TIME.unpack_from(buf, t + 9)
                    conn.log_ns.append(sec * 1_000_000_000 + nsec)
                    if wanted is None or conn.msg_type in wanted:
                        conn.raws.append(bytes(buf[dstart:dstart + dlen]))
                    pos = dstart + dlen
                    continue
        fields = _fields(buf[hstart:hstart + hlen])
        op = fields[b"op"][0]
        if op == OP_MSG_DATA:
            (cid,) = _U32.unpack_from(fields[b"conn"])
            sec, nsec = _TIME.unpack_from(fields[b"time"])
            conn = conns[cid]
            conn.log_ns.append(sec * 1_000_000_000 + nsec)
            if wanted is None or conn.msg_type in wanted:
                conn.raws.append(bytes(buf[dstart:dstart + dlen]))
        elif op == OP_CONNECTION:
            (cid,) = _U32.unpack_from(fields[b"conn"])
            if cid not in conns:
                info = _fields(buf[dstart:dstart + dlen])
                conns[cid] = Connection(bytes(fields[b"topic"]).decode(), bytes(info[b"type"]).decode())
        elif op == OP_CHUNK and not in_chunk:
            inner = _decompress(bytes(fields[b"compression"]), buf[dstart:dstart + dlen])
            try:
                _records(inner, 0, len(inner), conns, wanted, True)
            except Truncated:
                raise ValueError("a chunk is shorter than its records say") from None
        pos = dstart + dlen
    return pos


def scan_bag1(path: Path, wanted: set[str] | None = None) -> Scan:
    """Read every message of a ROS 1 bag in file order.

    Parameters
    ----------
    wanted : set of ROS 1 type names or None
        Keep the raw bytes only for these types (log times are kept for every message).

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
            try:
                pos = _top_record(buf, pos, size, conns, wanted)
            except Truncated:
                n = sum(len(c.log_ns) for c in conns.values())
                lost = (f"the bag of {size} bytes is truncated: the {n} messages of its complete chunks were "
                        f"read, the rest is lost")
                break
            except (ValueError, KeyError, struct.error, OSError, EOFError) as err:
                n = sum(len(c.log_ns) for c in conns.values())
                if n == 0:
                    raise
                lost = (f"the bag is corrupted after byte {pos} of {size} ({err}): the {n} messages before it "
                        f"were read, the rest is lost")
                break
    return Scan(conns, lost)


def _top_record(buf: Any, pos: int, size: int, conns: dict[int, Connection], wanted: set[str] | None) -> int:
    if pos + 4 > size:
        raise Truncated
    (hlen,) = _U32.unpack_from(buf, pos)
    if pos + 4 + hlen + 4 > size:
        raise Truncated
    (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
    end = pos + 8 + hlen + dlen
    if end > size:
        raise Truncated
    # Parse into a scratch dict first so that a chunk cut in the middle adds nothing.
    scratch: dict[int, Connection] = {cid: Connection(c.topic, c.msg_type) for cid, c in conns.items()}
    _records(buf, pos, end, scratch, wanted, False)
    for cid, conn in scratch.items():
        if cid in conns:
            conns[cid].log_ns.extend(conn.log_ns)
            conns[cid].raws.extend(conn.raws)
        else:
            conns[cid] = conn
    return int(end)
