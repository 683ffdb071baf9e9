"""Sequential scanner of MCAP files: schemas, channels, metadata and raw messages, chunk by chunk.

Both the ``mcap`` package's record stream and rosbags' MCAP storage build several Python objects
per message.  This scanner reads the records directly.  A chunk followed by its Message Index
records (what every common writer emits) is taken apart with numpy: the index gives every
message record's offset, the record headers are read as one ``(n, 31)`` byte matrix (checked:
opcode, channel, lengths, no overlap, and the bytes between the messages hold no other message),
and each channel's payloads are copied into one :class:`~deftrack_cli.io.ros_codec.Packed`
batch.  Chunks without (or with an inconsistent) index are walked record by record.  The
complete chunks of a truncated file are kept.  Record layout (MCAP spec): ``opcode u8, length
u64, content``; a chunk's content is ``start u64, end u64, uncompressed size u64, crc u32,
compression string, records u64-length bytes``; a message record is ``channel u16, sequence u32,
log time u64, publish time u64, data``.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.io.ros_codec import Packed, by_index, column, gather_rows
from deftrack_cli.model import IntArray

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F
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
    log_parts: list[IntArray] = field(default_factory=list)  # (n,) int64 log times per batch
    pieces: list[Packed] = field(default_factory=list)  # raw messages per batch (when keep)

    @property
    def count(self) -> int:
        return sum(len(p) for p in self.log_parts)


Sink = dict[int, tuple[list[int], list[bytes]]]  # channel id -> log times, raw messages (record walk)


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


def _decompress_with_crc(kind: str, data: Any, size: int) -> tuple[Any, int]:
    """:func:`_decompress` and the CRC-32 of the result (a worker thread's job: zlib releases the GIL)."""
    inner = _decompress(kind, data, size)
    return inner, zlib.crc32(inner)


class _Walker:
    def __init__(self, keep: Any) -> None:
        self.keep = keep  # callable(Channel) -> bool
        self.schemas: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.profile = ""
        self.pending: Sink = {}  # messages outside chunks, committed in batches
        self.prefetch: _Prefetch | None = None

    def walk(self, buf: Any, pos: int, end: int, top: bool, sink: Sink,
             indexes: list[tuple[int, bytes]] | None = None) -> int:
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
                    logs, raws = sink.setdefault(cid, ([], []))
                    logs.append(log_ns)
                    if chan.keep:
                        raws.append(bytes(buf[start + _MESSAGE_FIXED:stop]))
            elif opcode == OP_CHUNK and top:
                self.commit(self.pending)
                self._chunk(buf, start, stop, indexes)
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

    def commit(self, sink: Sink) -> None:
        for cid, (logs, raws) in sink.items():
            chan = self.channels[cid]
            chan.log_parts.append(np.array(logs, np.int64))  # OverflowError past int64: corrupted
            if chan.keep:
                chan.pieces.append(Packed.from_bytes(raws))
        sink.clear()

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

    def _chunk(self, buf: Any, start: int, stop: int, indexes: list[tuple[int, bytes]] | None) -> None:
        (size,) = _U64.unpack_from(buf, start + 16)
        kind, p = _string(buf, start + 28)
        (rec_len,) = _U64.unpack_from(buf, p)
        if p + 8 + rec_len > stop:
            raise ValueError("a chunk is shorter than its records say")
        ready = self.prefetch.take(start) if self.prefetch is not None else None
        if ready is not None:
            inner, actual = ready
        else:
            inner, actual = _decompress(kind, buf[p + 8:p + 8 + rec_len], size), None
        (crc,) = struct.unpack_from("<I", buf, start + 24)
        if crc and (zlib.crc32(inner) if actual is None else actual) != crc:  # 0 = the writer computed none
            raise ValueError("a chunk fails its CRC check")
        if indexes and self._indexed(bytes(inner), indexes):
            return
        sink: Sink = {}
        try:
            self.walk(inner, 0, len(inner), False, sink)
        except Truncated:
            raise ValueError("a chunk's records are cut short") from None
        self.commit(sink)

    def _indexed(self, inner: bytes, indexes: list[tuple[int, bytes]]) -> bool:
        """Take the chunk's messages apart with its message indexes; False (nothing added) if they do not fit."""
        data = np.frombuffer(inner, np.uint8)
        size = len(data)
        parts = [np.frombuffer(raw, "<u8").reshape(-1, 2) for _cid, raw in indexes]
        offsets = np.concatenate([p[:, 1] for p in parts])
        if not len(offsets) or int(offsets.max()) + 31 > size:
            return False
        index_cid = np.concatenate([np.full(len(p), cid, np.int64) for (cid, _), p in zip(indexes, parts, strict=True)])
        order = np.argsort(offsets, kind="stable")
        off = offsets[order].astype(np.int64)
        head = gather_rows(data, off, 31)  # opcode u8, length u64, channel u16, sequence u32, log time u64, publish u64
        length = column(head, 1, "<u8")
        cid = column(head, 9, "<u2").astype(np.int64)
        if not bool((head[:, 0] == OP_MESSAGE).all()) or not bool((cid == index_cid[order]).all()) or \
                not bool((length >= _MESSAGE_FIXED).all()) or int(length.max()) > size:
            return False
        ends = off + 9 + length.astype(np.int64)
        if int(ends[-1]) > size or bool((off[1:] < ends[:-1]).any()):
            return False
        # Between the indexed messages: schema / channel records only (a message there = incomplete index).
        gap_start = np.concatenate([[0], ends])
        gap_end = np.concatenate([off, [size]])
        for a, b in zip(gap_start[gap_end > gap_start].tolist(), gap_end[gap_end > gap_start].tolist(),
                        strict=True):
            sink: Sink = {}
            try:
                self.walk(inner, a, b, False, sink)
            except (Truncated, ValueError, struct.error):
                return False
            if sink:
                return False
        log_u8 = column(head, 15, "<u8")
        if int(log_u8.max()) >= 2**63:
            return False  # corrupted log time: the record walk reports it
        log_ns = log_u8.astype(np.int64)
        for channel_id, sel in by_index(order, [(c, len(p)) for (c, _), p in zip(indexes, parts, strict=True)]):
            chan = self.channels.get(channel_id)
            if chan is None:
                continue  # no channel record: ignored, as the record walk does
            chan.log_parts.append(log_ns[sel])
            if chan.keep:
                chan.pieces.append(Packed.gather(data, off[sel] + 9 + _MESSAGE_FIXED,
                                                 length[sel].astype(np.int64) - _MESSAGE_FIXED))
        return True


class _Prefetch:
    """Decompresses the next few chunks in worker threads while the current one is taken apart.

    zstd / lz4 and the CRC-32 check release the GIL, so on a machine with a free core this hides most of the
    decompression time; results are taken in file order and at most ``ahead`` are held.
    """

    def __init__(self, buf: Any, size: int, ahead: int = 3) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self.buf, self.ahead = buf, ahead
        self.starts = _chunk_starts(buf, len(MAGIC), size)
        self.position = {start: i for i, start in enumerate(self.starts)}
        self.futures: dict[int, Any] = {}
        self.submitted = 0
        self.pool = ThreadPoolExecutor(max_workers=2)

    def take(self, start: int) -> Any:
        """The decompressed records of the chunk whose content starts at ``start`` (None: not prefetched)."""
        i = self.position.get(start)
        if i is None:
            return None
        self.submitted = max(self.submitted, i)
        while self.submitted < min(i + 1 + self.ahead, len(self.starts)):
            self._submit(self.starts[self.submitted])
            self.submitted += 1
        future = self.futures.pop(start, None)
        return None if future is None else future.result()

    def _submit(self, start: int) -> None:
        buf = self.buf
        (size,) = _U64.unpack_from(buf, start + 16)
        kind, p = _string(buf, start + 28)
        (rec_len,) = _U64.unpack_from(buf, p)
        if kind in ("zstd", "lz4"):
            self.futures[start] = self.pool.submit(_decompress_with_crc, kind, bytes(buf[p + 8:p + 8 + rec_len]),
                                                   size)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def _chunk_starts(buf: Any, pos: int, size: int) -> list[int]:
    """Content offsets of the top-level chunk records, from a quick pass over the record headers."""
    out = []
    while pos + 9 <= size:
        opcode, length = _RECORD.unpack_from(buf, pos)
        if pos + 9 + length > size or opcode in (OP_DATA_END, OP_FOOTER):
            break
        if opcode == OP_CHUNK and length >= 40:
            out.append(pos + 9)
        pos += 9 + length
    return out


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
        walker.prefetch = _Prefetch(buf, size)
        try:
            lost = _walk_top(walker, buf, size)
        finally:
            walker.prefetch.close()
    walker.commit(walker.pending)
    return Scan(walker.profile, walker.channels, walker.metadata, lost)


def _walk_top(walker: _Walker, buf: Any, size: int) -> str:
    """All top-level records; returns a note on what was lost ("" if nothing)."""
    pos = len(MAGIC)
    while pos < size:
        if size - pos == len(MAGIC) and buf[pos:] == MAGIC:
            break
        try:
            pos = _top_record(walker, buf, pos, size)
        except Truncated:
            n = sum(c.count for c in walker.channels.values())
            return (f"the MCAP file of {size} bytes is truncated: the {n} messages of its complete chunks "
                    f"were read, the rest is lost")
        except (ValueError, struct.error, OSError, OverflowError) as err:
            n = sum(c.count for c in walker.channels.values())
            if n == 0:
                raise
            return (f"the MCAP file is corrupted after byte {pos} of {size} ({err}): the {n} messages before "
                    f"it were read, the rest is lost")
    return ""


def _message_indexes(buf: Any, pos: int, size: int) -> tuple[list[tuple[int, bytes]], int]:
    """The Message Index records right after a chunk: (channel id, (log time u64, offset u64) pairs), and the
    position after them."""
    out = []
    while pos + 9 <= size and buf[pos] == OP_MESSAGE_INDEX:
        (length,) = _U64.unpack_from(buf, pos + 1)
        if length < 6 or pos + 9 + length > size:
            break
        cid, rec_len = struct.unpack_from("<HI", buf, pos + 9)
        if rec_len % 16 or 6 + rec_len > length:
            return [], pos
        out.append((cid, bytes(buf[pos + 15:pos + 15 + rec_len])))
        pos += 9 + length
    return out, pos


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
        return int(walker.walk(buf, pos, stop, True, walker.pending))
    walker.commit(walker.pending)
    marks = {cid: (len(c.log_parts), len(c.pieces)) for cid, c in walker.channels.items()}
    known = set(walker.channels)
    indexes, after = _message_indexes(buf, stop, size)  # skipped afterwards: they only index this chunk
    try:
        walker.walk(buf, pos, stop, True, walker.pending, indexes)
    except BaseException:
        for cid in set(walker.channels) - known:
            del walker.channels[cid]
        for cid, (n_log, n_raw) in marks.items():
            del walker.channels[cid].log_parts[n_log:]
            del walker.channels[cid].pieces[n_raw:]
        raise
    return int(after)
