"""Sequential scanner of MCAP files: schemas, channels, metadata and raw messages, chunk by chunk.

Both the ``mcap`` package's record stream and rosbags' MCAP storage build several Python objects
per message.  This scanner reads the records directly.  Worker threads decompress the next chunks,
check their CRC and take each apart in one compiled pass
(:func:`~deftrack_cli.io.fast.kernels.split_mcap_chunk`: the record walk, grouping by channel, and one
copy of each kept channel's payloads into a :class:`~deftrack_cli.io.fast.batches.Packed` batch), all
without the GIL.  The message indexes are not needed for that.  A chunk with schema / channel /
metadata records inside is walked with :func:`~deftrack_cli.io.fast.kernels.walk_mcap_records` and those
records handled in Python in order; a chunk the compiled walk finds unusual (a cut record, a message
shorter than its fixed fields, a log time past int64) is walked record by record in Python, which
reports the problem.  The complete chunks of a truncated file are kept.

One policy for every chunk, the first as the last: its CRC is checked (when the writer stored one), and
a chunk that fails it, names a compression deftrack cannot undo, does not decompress or has malformed
records is skipped whole; the reading goes on with the next record and a note names the chunk, its
time span, the messages lost (from its message index) and why.  Messages on a channel id that no
channel record defines are skipped and counted for a note.  Record layout (MCAP spec):
``opcode u8, length u64, content``; a chunk's content is ``start u64, end u64, uncompressed size
u64, crc u32, compression string, records u64-length bytes``; a message record is ``channel u16,
sequence u32, log time u64, publish time u64, data``.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.io.fast import batches
from deftrack_cli.io.fast.batches import Packed
from deftrack_cli.model import IntArray
from deftrack_cli.progress import bytes_read

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F
_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_IN_PYTHON = np.isin(np.arange(256), [OP_HEADER, OP_SCHEMA, OP_CHANNEL, OP_METADATA])  # opcodes walk() handles


class Truncated(Exception):
    """The file ends inside a record."""


@dataclass
class Channel:
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    keep: bool = False  # collect raw bytes (set by the caller's filter)
    schema_data: str = ""  # the schema's text (message definition or JSON schema)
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
    skipped: list[str] = field(default_factory=list)  # one note per chunk skipped (see chunk_notes)
    unknown: dict[int, int] = field(default_factory=dict)  # channel id without a channel record -> messages

    @property
    def notes(self) -> list[str]:
        """What was lost, in the order of the reading: skipped chunks, unknown channels, the end of the file."""
        return [*summarise_skipped(self.skipped), *([unknown_channels_note(self.unknown)] if self.unknown else []),
                *([self.lost] if self.lost else [])]


def summarise_skipped(skipped: list[str], shown: int = 3) -> list[str]:
    """The skipped-chunk notes, the first ``shown`` in full and the rest as one count."""
    if len(skipped) <= shown + 1:
        return list(skipped)
    return [*skipped[:shown], f"{len(skipped) - shown} more chunks were skipped for the same kinds of damage"]


def unknown_channels_note(unknown: dict[int, int]) -> str:
    """The note on messages skipped because their channel id has no channel record."""
    total = sum(unknown.values())
    ids = ", ".join(f"{cid} ({n})" for cid, n in sorted(unknown.items())[:8]) + (", ..." if len(unknown) > 8 else "")
    return (f"{total} message{'s' if total != 1 else ''} on channel id{'s' if len(unknown) > 1 else ''} {ids} were "
            "skipped: no channel record defines them before they appear, so their topic and type are unknown")


def skipped_chunk_note(number: int, total: int, span_s: tuple[float, float] | None, lost: dict[str, int] | None,
                       reason: str) -> str:
    """One skipped chunk: which (number of total, time span in s from the first chunk's start), what was in it
    (messages per topic from its message index, None when it has none) and why."""
    where = f"chunk {number} of {total}" if total >= number else f"chunk {number}"
    if span_s is not None:
        where += f" ({span_s[0]:.3f}-{span_s[1]:.3f} s into the recording)"
    if lost is None:
        what = "its messages (how many is not known without its message index) are lost"
    else:
        n = sum(lost.values())
        what = f"its {n} messages ({', '.join(f'{v} on {k}' for k, v in lost.items())}) are lost" if n else \
            "it held no messages"
    return f"{where} was skipped because {reason}; {what}, the other chunks were read"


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

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)  # any buffer: no copy
    if kind == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        return lz4.frame.decompress(bytes(data))
    raise ValueError(f"it is compressed with {kind!r}, which deftrack cannot decompress (it reads zstd, lz4 and "
                     "uncompressed chunks)")


def _prepare(kind: str, data: Any, size: int, slots: tuple[Any, ...] | None
             ) -> tuple[Any, int, tuple[Any, ...] | None, Any]:
    """A worker thread's job (zstd / lz4, zlib and the numba kernels release the GIL): the decompressed
    records, their CRC-32, the channel slots used and :func:`~deftrack_cli.io.fast.kernels.split_mcap_chunk` of
    them (valid while the channels are those of ``slots``; None: no compiled walk, the split is None)."""
    try:
        inner = _decompress(kind, data, size)
        crc = zlib.crc32(inner)
        split = None
        if slots is not None:
            from deftrack_cli.io.fast import kernels

            array = np.frombuffer(inner, np.uint8)
            split = kernels.split_mcap_chunk(array, slots[1], slots[2], _IN_PYTHON)
            del array  # (a view of the mmap when uncompressed)
    finally:
        if isinstance(data, memoryview):
            data.release()  # the mmap cannot close while a view of it is alive
    return (None if kind == "" else inner), crc, slots, split  # None: the caller reads the records again


def _split_whole(split: Any) -> bool:
    """Whether the compiled split of a chunk took all its records apart."""
    from deftrack_cli.io.fast import kernels

    return bool(split[0] == kernels.WALK_OK)


class _Walker:
    def __init__(self, keep: Any, compiled: bool = True) -> None:
        self.keep = keep  # callable(Channel) -> bool
        self.compiled = compiled  # take chunks apart with the compiled walk (else record by record)
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.profile = ""
        self.pending: Sink = {}  # messages outside chunks, committed in batches
        self.unknown: dict[int, int] = {}  # channel id without a channel record -> messages skipped
        self.skipped: list[str] = []  # notes on the chunks skipped
        self.chunks_seen = 0
        self.prefetch: _Prefetch | None = None
        self._slot_cache: tuple[Any, ...] = (None,)

    def walk(self, buf: Any, pos: int, end: int, top: bool, sink: Sink) -> int:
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
                else:
                    self.unknown[cid] = self.unknown.get(cid, 0) + 1
            elif opcode == OP_CHUNK and top:
                self.commit(self.pending)
                self._chunk(buf, start, stop)
            elif opcode == OP_SCHEMA:
                (sid,) = _U16.unpack_from(buf, start)
                name, p = _string(buf, start + 2)
                encoding, p = _string(buf, p)
                data, _ = _string(buf, p) if p + 4 <= stop else ("", p)
                self.schemas[sid] = (name, encoding, data)
            elif opcode == OP_CHANNEL:
                self._channel(buf, start)
            elif opcode == OP_METADATA:
                name, p = _string(buf, start)
                self.metadata.append((name, _string_map(buf, p)))
            elif opcode == OP_HEADER:
                self.profile, _ = _string(buf, start)
            pos = stop
        return pos

    def _slots(self) -> tuple[Any, ...]:
        """Channel id -> group for :func:`~deftrack_cli.io.fast.kernels.split_mcap_chunk`: (channel ids, (65537,)
        int32 group per id, (K + 1,) bool keep per group, the K channels); group K collects (to count them) the
        messages of ids without a channel record.  The same object until the channels change (never changed
        in place: worker threads hold it)."""
        from deftrack_cli.io.fast import kernels

        key = tuple((cid, id(chan)) for cid, chan in self.channels.items())
        if self._slot_cache[0] != key:
            chans = list(self.channels.values())
            slot = np.full(kernels.NO_CHANNEL + 1, len(chans), np.int32)
            slot[kernels.NO_CHANNEL] = -1
            slot[list(self.channels)] = np.arange(len(chans), dtype=np.int32)
            self._slot_cache = (key, slot, np.array([c.keep for c in chans] + [False], bool), chans)
        return self._slot_cache

    def _known(self) -> Any:
        """(65537,) bool: which channel ids have a channel record (the last entry: not a message)."""
        from deftrack_cli.io.fast import kernels

        known = np.zeros(kernels.NO_CHANNEL + 1, bool)
        known[list(self.channels)] = True
        return known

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
        name, schema_encoding, schema_data = self.schemas.get(sid, ("", "", ""))
        chan = Channel(topic, name, schema_encoding, encoding, schema_data=schema_data)
        chan.keep = bool(self.keep(chan))
        self.channels[cid] = chan

    def _chunk(self, buf: Any, start: int, stop: int) -> None:
        (size,) = _U64.unpack_from(buf, start + 16)
        kind, p = _string(buf, start + 28)
        (rec_len,) = _U64.unpack_from(buf, p)
        if p + 8 + rec_len > stop:
            raise ValueError("its records run past its end")
        ready = self.prefetch.take(start) if self.prefetch is not None else None
        split = None
        if ready is not None:
            inner, actual, slots, split = ready
            if split is not None and slots is not self._slots():
                split = None  # a channel record came in between: split again
            if inner is None:  # uncompressed: the worker read the records in place (the split needs no copy)
                inner = buf[p + 8:p + 8 + rec_len] if split is None or not _split_whole(split) else b""
        else:
            inner, actual = _decompress(kind, buf[p + 8:p + 8 + rec_len], size), None
        (crc,) = struct.unpack_from("<I", buf, start + 24)
        if crc and (zlib.crc32(inner) if actual is None else actual) != crc:  # 0 = the writer computed none
            raise ValueError("its records do not match its CRC (the bytes are corrupted)")
        if self._walked(inner, split):
            return
        sink: Sink = {}
        try:
            self.walk(inner, 0, len(inner), False, sink)
        except Truncated:
            raise ValueError("its last record is cut short") from None
        self.commit(sink)

    def _walked(self, inner: Any, split: Any = None) -> bool:
        """Take the chunk's records apart in one compiled walk; False (nothing added) if it meets anything
        unusual (a cut record, a short message, a log time past int64), which the record walk then reports.

        Messages count for the channels known when they come (as in the record walk): schema / channel /
        metadata / header records inside the chunk are handled in Python, in order, between the messages.
        """
        if not self.compiled:
            return False
        from deftrack_cli.io.fast import kernels

        data = np.frombuffer(inner, np.uint8)
        _key, slot, keep, chans = self._slots()
        status, groups, log_grouped, payload, sizes = \
            kernels.split_mcap_chunk(data, slot, keep, _IN_PYTHON) if split is None else split
        if status == kernels.WALK_OK:  # messages only (the usual chunk): already grouped by channel
            if groups[-1, 1] > groups[-1, 0]:  # messages of no channel record: which ids (rare)
                _status, _start, _length, channel, _log, _special = kernels.walk_mcap_records(data, _IN_PYTHON)
                self._count_unknown(channel[~self._known()[channel] & (channel != kernels.NO_CHANNEL)])
            for chan, (a, b, p, q, width) in zip(chans, groups[:-1].tolist(), strict=True):
                if a == b:
                    continue
                chan.log_parts.append(log_grouped[a:b])
                if chan.keep:
                    if width > 0:
                        chan.pieces.append(Packed(payload[p:q], None, None, width))
                    else:
                        size = sizes[a:b]
                        chan.pieces.append(Packed(payload[p:q], np.cumsum(size) - size, size))
            return True
        if status != kernels.WALK_SPECIAL:
            return False
        status, start, length, channel, log_ns, special = kernels.walk_mcap_records(data, _IN_PYTHON)
        if status != kernels.WALK_OK:
            return False
        if not len(special):
            accepted = self._known()[channel]
        else:
            accepted = np.zeros(len(channel), bool)
            prev = 0
            for at in [*special.tolist(), len(channel)]:
                accepted[prev:at] = self._known()[channel[prev:at]]
                if at < len(channel):
                    rec = int(start[at])
                    self.walk(inner, rec, rec + 9 + int(length[at]), False, {})
                prev = at + 1
        if not bool(accepted.all()):
            self._count_unknown(channel[~accepted & (channel != kernels.NO_CHANNEL)])
            channel, start, length, log_ns = channel[accepted], start[accepted], length[accepted], log_ns[accepted]
        if not len(channel):
            return True
        for cid in np.flatnonzero(np.bincount(channel)).tolist():
            chan = self.channels[cid]
            sel = channel == cid
            chan.log_parts.append(log_ns[sel])
            if chan.keep:
                chan.pieces.append(Packed.gather(data, start[sel] + 9 + _MESSAGE_FIXED,
                                                 length[sel] - _MESSAGE_FIXED))
        return True


    def _count_unknown(self, channel: Any) -> None:
        for cid, n in zip(*np.unique(channel, return_counts=True), strict=True):
            self.unknown[int(cid)] = self.unknown.get(int(cid), 0) + int(n)


class _Prefetch:
    """Decompresses the next few chunks in worker threads while the current one is taken apart.

    zstd / lz4 and the CRC-32 check release the GIL, so on a machine with a free core this hides most of the
    decompression time; results are taken in file order and at most ``ahead`` are held.
    """

    def __init__(self, buf: Any, size: int, slots: Any, ahead: int = 3) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self.buf, self.ahead, self.slots = buf, ahead, slots
        self.whole = memoryview(buf)
        self.views: list[memoryview] = []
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
        if kind in ("zstd", "lz4", ""):
            view = self.whole[p + 8:p + 8 + rec_len]  # read by the worker: no copy in this thread
            self.views.append(view)
            self.futures[start] = self.pool.submit(_prepare, kind, view, size, self.slots())

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
        for view in self.views:
            view.release()  # those of cancelled jobs (released ones: no-op)
        self.views.clear()
        self.whole.release()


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
    with path.open("rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        if buf[:len(MAGIC)] != MAGIC:
            raise ValueError("not an MCAP file (bad magic)")
        size = len(buf)
        walker = _Walker(keep, compiled=size >= batches.COMPILED_FROM_BYTES)
        _summary_channels(walker, buf, size)
        walker.prefetch = _Prefetch(buf, size, walker._slots if walker.compiled else lambda: None)
        try:
            lost = _walk_top(walker, buf, size)
        finally:
            walker.prefetch.close()
    walker.commit(walker.pending)
    return Scan(walker.profile, walker.channels, walker.metadata, lost, walker.skipped, walker.unknown)


def _summary_channels(walker: _Walker, buf: Any, size: int) -> None:
    """Take the schema and channel records of the summary section (found through the footer) first: the data
    section has them too, but in a chunk that may have to be skipped, and the chunks after it still need them.
    A summary that does not check out is ignored (the data section's records then count alone)."""
    footer = size - len(MAGIC) - 9 - 20
    if footer <= len(MAGIC) or buf[size - len(MAGIC):] != MAGIC or buf[footer] != OP_FOOTER:
        return
    (summary_start,) = _U64.unpack_from(buf, footer + 9)
    if not len(MAGIC) < summary_start < footer:
        return
    try:
        pos = summary_start
        while pos < footer:  # only schemas and channels: the rest (indexes, statistics) is not needed
            opcode, length = _RECORD.unpack_from(buf, pos)
            if pos + 9 + length > footer:
                raise Truncated
            if opcode in (OP_SCHEMA, OP_CHANNEL):
                walker.walk(buf, pos, pos + 9 + length, False, {})
            pos += 9 + length
    except (Truncated, ValueError, struct.error, UnicodeDecodeError):
        walker.schemas.clear()
        walker.channels.clear()


def _walk_top(walker: _Walker, buf: Any, size: int) -> str:
    """All top-level records; returns a note on what was lost ("" if nothing)."""
    pos = len(MAGIC)
    while pos < size:
        if size - pos == len(MAGIC) and buf[pos:] == MAGIC:
            break
        bytes_read(pos, size)  # the progress bar's reading stage (a chunk is ~1-4 MB)
        try:
            pos = _top_record(walker, buf, pos, size)
        except Truncated:
            walker.commit(walker.pending)  # the messages outside chunks before the cut
            n = sum(c.count for c in walker.channels.values())
            read = "of its complete chunks" if walker.chunks_seen else "before the cut"
            return f"the MCAP file of {size} bytes is truncated: the {n} messages {read} were read, the rest is lost"
        except (ValueError, struct.error, OSError, OverflowError) as err:
            walker.commit(walker.pending)
            n = sum(c.count for c in walker.channels.values())
            if n == 0:
                raise
            return (f"the MCAP file is corrupted after byte {pos} of {size} ({err}): the {n} messages before "
                    f"it were read, the rest is lost")
    return ""


def _after_message_indexes(buf: Any, pos: int, size: int) -> int:
    """The position after the well-formed Message Index records right after a chunk (the compiled walk of
    the chunk does not need them; a malformed one is left to the top-level walk)."""
    while pos + 9 <= size and buf[pos] == OP_MESSAGE_INDEX:
        (length,) = _U64.unpack_from(buf, pos + 1)
        if length < 6 or pos + 9 + length > size:
            break
        _cid, rec_len = struct.unpack_from("<HI", buf, pos + 9)
        if rec_len % 16 or 6 + rec_len > length:
            break
        pos += 9 + length
    return pos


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
    walker.chunks_seen += 1
    marks = {cid: (len(c.log_parts), len(c.pieces)) for cid, c in walker.channels.items()}
    known = set(walker.channels)
    unknown = dict(walker.unknown)
    after = _after_message_indexes(buf, stop, size)  # skipped afterwards: they only index this chunk
    try:
        walker.walk(buf, pos, stop, True, walker.pending)
    except BaseException as err:
        for cid in set(walker.channels) - known:
            del walker.channels[cid]
        for cid, (n_log, n_raw) in marks.items():
            del walker.channels[cid].log_parts[n_log:]
            del walker.channels[cid].pieces[n_raw:]
        walker.unknown = unknown
        if not isinstance(err, Exception) or isinstance(err, MemoryError):
            raise
        walker.skipped.append(_skipped_note(walker, buf, pos, stop, after, err))
    return int(after)


def _skipped_note(walker: _Walker, buf: Any, pos: int, stop: int, after: int, err: Exception) -> str:
    """The note on the chunk record at ``pos`` (its message indexes end at ``after``) that ``err`` stopped."""
    starts = walker.prefetch.starts if walker.prefetch is not None else []
    first = min((_U64.unpack_from(buf, s)[0] for s in starts), default=0)
    begin_ns, end_ns = struct.unpack_from("<QQ", buf, pos + 9) if stop - pos >= 25 else (0, 0)
    span = ((begin_ns - first) / 1e9, (end_ns - first) / 1e9) if first <= begin_ns <= end_ns else None
    lost: dict[str, int] | None = None
    at = stop
    while at < after:  # the well-formed message indexes of this chunk: channel id, (log time, offset) pairs
        cid, rec_len = struct.unpack_from("<HI", buf, at + 9)
        chan = walker.channels.get(cid)
        lost = lost or {}
        name = chan.topic if chan is not None else f"channel id {cid}"
        lost[name] = lost.get(name, 0) + rec_len // 16
        at += 9 + int(_U64.unpack_from(buf, at + 1)[0])
    reason = str(err).strip().rstrip(".") or type(err).__name__
    if isinstance(err, OverflowError):
        reason = "a log time in it is beyond int64 nanoseconds (after the year 2262), so its records are corrupted"
    elif not isinstance(err, ValueError) or not reason.startswith("it"):
        reason = f"its records are corrupted ({type(err).__name__}: {reason.splitlines()[0][:160]})"
    return skipped_chunk_note(walker.chunks_seen, len(starts), span, lost, reason)
