"""Sequential scanner of MCAP files: schemas, channels, metadata and raw messages, chunk by chunk.

Both the ``mcap`` package's record stream and rosbags' MCAP storage build several Python objects
per message; reading the chunk records directly with one ``struct`` call per message is about
2-3x faster, and keeps the complete chunks of a truncated file.  Record layout (MCAP spec):
``opcode u8, length u64, content``; a chunk's content is ``start u64, end u64, uncompressed size
u64, crc u32, compression string, records u64-length bytes``.
"""

from __future__ import annotations

import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_METADATA, OP_DATA_END = 0x0C, 0x0F
_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


class Truncated(Exception):
    """The file ends inside a record."""


@dataclass
class Channel:
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    keep: bool = False  # collect raw bytes (set by the caller's filter)
    log_ns: list[int] = field(default_factory=list)
    raws: list[bytes] = field(default_factory=list)


@dataclass
class Scan:
    profile: str
    channels: dict[int, Channel]
    metadata: list[tuple[str, dict[str, str]]]
    lost: str  # "" when the whole file was read


def _string(buf: Any, pos: int) -> tuple[str, int]:
    (length,) = _U32.unpack_from(buf, pos)
    return bytes(buf[pos + 4:pos + 4 + length]).decode("utf-8", errors="replace"), pos + 4 + length


def _string_map(buf: Any, pos: int) -> dict[str, str]:
    (length,) = _U32.unpack_from(buf, pos)
    out, p, end = {}, pos + 4, pos + 4 + length
    while p < end:
        key, p = _string(buf, p)
        value, p = _string(buf, p)
        out[key] = value
    return out


def _decompress(kind: str, data: Any, size: int) -> Any:
    if kind == "":
        return data
    if kind == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
    if kind == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        return lz4.frame.decompress(bytes(data))
    raise ValueError(f"unknown chunk compression {kind!r}")


class _Walker:
    def __init__(self, keep: Any) -> None:
        self.keep = keep  # callable(Channel) -> bool
        self.schemas: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.profile = ""

    def walk(self, buf: Any, pos: int, end: int, top: bool) -> int:
        channels = self.channels
        while pos < end:
            if pos + 9 > end:
                raise Truncated
            opcode, length = _RECORD.unpack_from(buf, pos)
            start, stop = pos + 9, pos + 9 + length
            if stop > end:
                raise Truncated
            if opcode == OP_MESSAGE:
                _op, _len, cid, _seq, log_ns, _pub = _MESSAGE.unpack_from(buf, pos)
                chan = channels.get(cid)
                if chan is not None:
                    chan.log_ns.append(log_ns)
                    if chan.keep:
                        chan.raws.append(bytes(buf[start + _MESSAGE_FIXED:stop]))
            elif opcode == OP_CHUNK and top:
                self._chunk(buf, start, stop)
            elif opcode == OP_SCHEMA:
                (sid,) = _U16.unpack_from(buf, start)
                name, p = _string(buf, start + 2)
                encoding, _ = _string(buf, p)
                self.schemas[sid] = (name, encoding)
            elif opcode == OP_CHANNEL:
                self._channel(buf, start)
            elif opcode == OP_METADATA:
                name, p = _string(buf, start)
                self.metadata.append((name, _string_map(buf, p)))
            elif opcode == OP_HEADER:
                self.profile, _ = _string(buf, start)
            pos = stop
        return pos

    def _channel(self, buf: Any, start: int) -> None:
        cid, sid = struct.unpack_from("<HH", buf, start)
        if cid in self.channels:
            return
        topic, p = _string(buf, start + 4)
        encoding, _ = _string(buf, p)
        name, schema_encoding = self.schemas.get(sid, ("", ""))
        chan = Channel(topic, name, schema_encoding, encoding)
        chan.keep = bool(self.keep(chan))
        self.channels[cid] = chan

    def _chunk(self, buf: Any, start: int, stop: int) -> None:
        (size,) = _U64.unpack_from(buf, start + 16)
        kind, p = _string(buf, start + 28)
        (rec_len,) = _U64.unpack_from(buf, p)
        if p + 8 + rec_len > stop:
            raise ValueError("a chunk is shorter than its records say")
        inner = _decompress(kind, buf[p + 8:p + 8 + rec_len], size)
        try:
            self.walk(inner, 0, len(inner), False)
        except Truncated:
            raise ValueError("a chunk's records are cut short") from None


def scan_mcap(path: Path, keep: Any) -> Scan:
    """Read every record of an MCAP file in file order.

    Parameters
    ----------
    keep : callable(Channel) -> bool
        Whether to collect the raw bytes of a channel's messages (log times are always kept).

    Raises
    ------
    ValueError, struct.error, OSError
        Not MCAP, or corrupted before the first message; callers wrap them in LogError.
    """
    walker = _Walker(keep)
    with path.open("rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        if buf[:len(MAGIC)] != MAGIC:
            raise ValueError("not an MCAP file (bad magic)")
        size = len(buf)
        pos, lost = len(MAGIC), ""
        while pos < size:
            if size - pos == len(MAGIC) and buf[pos:] == MAGIC:
                break
            try:
                pos = _top_record(walker, buf, pos, size)
            except Truncated:
                n = sum(len(c.log_ns) for c in walker.channels.values())
                lost = (f"the MCAP file of {size} bytes is truncated: the {n} messages of its complete chunks "
                        f"were read, the rest is lost")
                break
            except (ValueError, struct.error, OSError) as err:
                n = sum(len(c.log_ns) for c in walker.channels.values())
                if n == 0:
                    raise
                lost = (f"the MCAP file is corrupted after byte {pos} of {size} ({err}): the {n} messages before "
                        f"it were read, the rest is lost")
                break
    return Scan(walker.profile, walker.channels, walker.metadata, lost)


def _top_record(walker: _Walker, buf: Any, pos: int, size: int) -> int:
    """One top-level record; a chunk that fails part-way adds none of its messages."""
    if pos + 9 > size:
        raise Truncated
    opcode, length = _RECORD.unpack_from(buf, pos)
    stop = pos + 9 + length
    if stop > size:
        raise Truncated
    if opcode in (OP_DATA_END, OP_FOOTER):
        return size  # the summary section only repeats what was read
    if opcode != OP_CHUNK:
        return int(walker.walk(buf, pos, stop, True))
    marks = {cid: (len(c.log_ns), len(c.raws)) for cid, c in walker.channels.items()}
    known = set(walker.channels)
    try:
        walker.walk(buf, pos, stop, True)
    except BaseException:
        for cid in set(walker.channels) - known:
            del walker.channels[cid]
        for cid, (n_log, n_raw) in marks.items():
            del walker.channels[cid].log_ns[n_log:]
            del walker.channels[cid].raws[n_raw:]
        raise
    return int(stop)
