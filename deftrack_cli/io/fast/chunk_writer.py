"""Whole-chunk MCAP writing: the file ``mcap.writer.Writer`` writes, built a chunk at a time.

``Writer.add_message`` makes a record object and a dozen ``struct.pack`` calls per message: seconds
of Python for the ~370 000 messages of a one-minute simulation.
Here the messages of a channel come as one batch, as the encoders give them (lists of bytes are
packed first): either in one byte buffer (:class:`~deftrack_cli.io.fast.batches.Packed`), whose
messages the compiled :func:`~deftrack_cli.io.fast.kernels.mcap_message_records` copies into a chunk's
records, or described by a template (:class:`~deftrack_cli.io.fast.batches.Templated`: stamps and
doubles of messages of one layout), which :func:`~deftrack_cli.io.fast.kernels.mcap_templated_records`
renders straight into the records; a chunk's message indexes are numpy ``tobytes``.  A chunk is
compressed (and its CRC taken) on a second thread while the next one is assembled: zstandard and
zlib release the GIL, and the chunks are still written in order, so the file does not change.  Every
other record (header, schemas, channels, metadata, chunk indexes, statistics, summary offsets,
footer) is written by the mcap library's own record classes, with the Writer's layout and
choices: schemas and channels inside the first chunk, a chunk closed as soon as its records
exceed ``chunk_size``, metadata written before the still open last chunk, zstd at the library's
default level, CRCs of the chunks and of the summary.  The result is byte-for-byte the file the
Writer gives for the same calls (tests/io/test_mcap_chunks.py checks it).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import IO, Any, Literal

import numpy as np
import numpy.typing as npt

from deftrack_cli.io.fast.batches import Batch, Packed, Templated, as_batch

IntArray = npt.NDArray[np.int64]

MAGIC = b"\x89MCAP0\r\n"
_OP_MESSAGE, _OP_MESSAGE_INDEX = 0x05, 0x07
# Message record: opcode, record length, channel id, sequence, log time, publish time (then the data)
_MESSAGE_HEADER = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                            ("log_time", "<u8"), ("publish_time", "<u8")])
_MESSAGE_OVERHEAD = _MESSAGE_HEADER.itemsize - 9  # record content besides the data (22 bytes)
_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])
_BAG1_RECORD_OVERHEAD = 46  # ROS 1 message data record: u32 header length, 38 header bytes, u32 data length


@dataclass(frozen=True)
class ChannelMessages:
    """One channel and its messages, in the order they were logged.

    topic, message_encoding : the channel; schema_name, schema_encoding, schema_data : its schema
    (channels naming the same schema share one record); log_time_ns : (N,) int64 log time = publish
    time [ns]; data : N serialised messages, a list or one :class:`Packed` / :class:`Templated` batch
    (the sequence number written is the index in ``data``).
    """

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    log_time_ns: IntArray
    data: Sequence[bytes] | Batch
    metadata: Mapping[str, str] = field(default_factory=dict)


def merged_indices(times: Sequence[IntArray]) -> tuple[IntArray, IntArray]:
    """(channel, index) of every message in log-time order across channels, ties in channel order.

    The order of :func:`deftrack_cli.io.ros_messages.merged_order` (a stable sort), as two (N,)
    arrays instead of a list of pairs.
    """
    if not times:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    which = np.concatenate([np.full(len(t), c, np.int64) for c, t in enumerate(times)])
    index = np.concatenate([np.arange(len(t), dtype=np.int64) for t in times])
    order = np.argsort(np.concatenate([np.asarray(t, dtype=np.int64) for t in times]), kind="stable")
    return which[order], index[order]


def write_chunked(handle: IO[bytes], channels: Sequence[ChannelMessages],
                  metadata: Sequence[tuple[str, Mapping[str, str]]] = (), *, profile: str = "",
                  library: str = "", chunk_size: int = 1024 * 1024) -> None:
    """Write a complete zstd-chunked MCAP file to ``handle``.

    The same bytes as ``mcap.writer.Writer(handle, chunk_size=chunk_size, compression=ZSTD)`` with
    ``start(profile, library)``, ``register_schema`` / ``register_channel`` in ``channels`` order,
    ``add_message(channel, log_time, data, publish_time=log_time, sequence=index)`` for every
    message in log-time order (:func:`merged_indices`), ``add_metadata`` for each of ``metadata``
    and ``finish()``.
    """
    import zstandard
    from mcap.data_stream import RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import (
        Channel,
        Chunk,
        ChunkIndex,
        DataEnd,
        Footer,
        Header,
        Metadata,
        MetadataIndex,
        Schema,
        Statistics,
        SummaryOffset,
    )

    position = 0

    def emit(data: bytes) -> None:
        nonlocal position
        handle.write(data)
        position += len(data)

    builder: Any = RecordBuilder()
    emit(MAGIC)
    Header(profile, library).write(builder)
    emit(builder.end())
    schemas: dict[str, Schema] = {}
    channel_records: list[Channel] = []
    for ch in channels:  # registered in order: they open the first chunk
        if ch.schema_name not in schemas:
            schemas[ch.schema_name] = Schema(id=len(schemas) + 1, data=ch.schema_data, encoding=ch.schema_encoding,
                                             name=ch.schema_name)
            schemas[ch.schema_name].write(builder)
        channel_records.append(Channel(id=len(channel_records) + 1, topic=ch.topic,
                                       message_encoding=ch.message_encoding,
                                       schema_id=schemas[ch.schema_name].id, metadata=dict(ch.metadata)))
        channel_records[-1].write(builder)
    prefix = builder.end()

    plan = MessageChunks([ch.data for ch in channels], [ch.log_time_ns for ch in channels], len(prefix), chunk_size)
    counts, times, n, bounds, closed_last = plan.counts, plan.times, plan.n, plan.bounds, plan.closed_last
    channel_ids = list(range(1, len(channels) + 1))

    chunk_indexes: list[ChunkIndex] = []
    seen_channels: dict[int, None] = {}
    metadata_indexes: list[MetadataIndex] = []

    def write_metadata() -> None:
        for name, values in metadata:
            record = Metadata(name=name, metadata=dict(values))
            record.write(builder)
            data = builder.end()
            metadata_indexes.append(MetadataIndex(offset=position, length=len(data), name=name))
            emit(data)

    def finish(number: int, size: int, index: MessageIndexes, packed: Future[tuple[int, bytes]]) -> None:
        """Write one chunk (the metadata before the open last one) and its message indexes."""
        if number == len(bounds) - 1 and not closed_last:
            write_metadata()  # Writer.add_metadata does not close the open chunk
        crc, compressed = packed.result()
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=index.start_ns,
                      message_end_time=index.end_ns, uncompressed_crc=crc, uncompressed_size=size)
        chunk.write(builder)
        chunk_bytes = builder.end()
        chunk_start = position
        emit(chunk_bytes)
        # one message index per channel, in the order the channels first appear in the chunk
        index_offsets: dict[int, int] = {}
        index_parts: list[bytes] = []
        index_position = position
        entries = index.mcap_entries()
        for c, lo, hi in zip(index.channels.tolist(), index.lo.tolist(), index.hi.tolist(), strict=True):
            if c not in seen_channels:
                seen_channels[c] = None
            body = struct.pack("<HI", c + 1, 16 * (hi - lo)) + entries[16 * lo:16 * hi]
            index_offsets[c + 1] = index_position
            index_parts.append(struct.pack("<BQ", _OP_MESSAGE_INDEX, len(body)) + body)
            index_position += len(index_parts[-1])
        index_bytes = b"".join(index_parts)
        emit(index_bytes)
        chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start, chunk_length=len(chunk_bytes), message_index_offsets=index_offsets,
            message_index_length=len(index_bytes), compression="zstd", compressed_size=len(compressed),
            uncompressed_size=size))

    compressor = zstandard.ZstdCompressor(level=3)  # what zstandard.compress (the Writer's call) uses

    def pack(records: Any) -> tuple[int, bytes]:
        return zlib.crc32(records), compressor.compress(records)

    # Chunk k is compressed on the worker thread while chunk k + 1 is assembled here (one compressor,
    # used by one thread at a time); the chunks are written in order, and finish(k) waits for chunk k,
    # so chunk k + 2 may reuse its records buffer.
    with _worker(len(bounds) > 1) as submit:
        pending: tuple[int, int, MessageIndexes, Future[tuple[int, bytes]]] | None = None
        for number in range(len(bounds)):
            records, chunk_index = plan.assemble(number, prefix, channel_ids, numbered=True)
            packed = submit(pack, records)
            if pending is not None:
                finish(*pending)
            pending = (number, len(records), chunk_index, packed)
            del records
        if pending is not None:
            finish(*pending)
    if not bounds or closed_last:
        write_metadata()

    DataEnd(0).write(builder)
    emit(builder.end())
    # channels in the order of their first message (the Writer's statistics are a dict filled so)
    message_counts = {c + 1: int(counts[c]) for c in seen_channels}
    statistics = Statistics(
        message_count=n, schema_count=len(schemas), channel_count=len(channel_records), attachment_count=0,
        metadata_count=len(metadata), chunk_count=len(bounds),
        message_start_time=int(times.min()) if n else 0, message_end_time=int(times.max()) if n else 0,
        channel_message_counts=message_counts)

    summary_start = position
    summary: Any = RecordBuilder()
    offsets_records: list[SummaryOffset] = []
    groups: list[tuple[int, Sequence[Schema | Channel | Statistics | ChunkIndex | MetadataIndex]]] = [
        (Opcode.SCHEMA, list(schemas.values())), (Opcode.CHANNEL, channel_records), (Opcode.STATISTICS, [statistics]),
        (Opcode.CHUNK_INDEX, chunk_indexes), (Opcode.ATTACHMENT_INDEX, []), (Opcode.METADATA_INDEX, metadata_indexes)]
    for opcode, records_of_group in groups:
        group_start = summary.count
        for record in records_of_group:
            record.write(summary)
        offsets_records.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + group_start,
                                             group_length=summary.count - group_start))
    summary_offset_start = summary_start + summary.count
    for offset_record in offsets_records:
        offset_record.write(summary)
    summary_data = summary.end()
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start),
                     zlib.crc32(summary_data))
    emit(summary_data)
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(builder)
    emit(builder.end())
    emit(MAGIC)


class MessageChunks:
    """The messages of several channels in log-time order (ties in channel order), cut into chunks as the
    Writer closes them, and each chunk's message records.

    Per message in file order only its place in the concatenated channels (``order``) and the chunk
    bytes up to its end are kept (a 1-hour log has tens of millions of messages); channel, sequence,
    time and size are looked up a chunk at a time.  ``data`` : per channel its messages (a list or a
    batch); ``log_time_ns`` : per channel (N_c,) int64; ``prefix_len`` : bytes before the first message
    in the first chunk (schema and channel records); a chunk is closed right after the message that
    takes its records past ``chunk_size``.  ``bounds``: per chunk (first message, end, bytes before the
    first message); ``closed_last``: the last chunk was closed by its last message (none is left open).
    """

    def __init__(self, data: Sequence[Sequence[bytes] | Batch], log_time_ns: Sequence[IntArray], prefix_len: int,
                 chunk_size: int, *, layout: Literal["mcap", "ros1"] = "mcap") -> None:
        self.counts = np.array([len(d) for d in data], dtype=np.int64)
        if any(len(t) != count for t, count in zip(log_time_ns, self.counts.tolist(), strict=True)):
            raise ValueError("MessageChunks: a channel has not one log time per message")
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]]).astype(np.int64) if len(data) \
            else self.counts
        self.times = np.concatenate([np.asarray(t, dtype=np.int64) for t in log_time_ns]) if len(data) \
            else np.zeros(0, np.int64)
        # the order of merged_indices, as places in the concatenated channels (starts[channel] + index)
        self.order = np.argsort(self.times, kind="stable")
        self.n = n = len(self.order)
        self.layout = layout
        self.batches = [as_batch(d, templated=layout == "mcap") for d in data]  # (no templated ROS 1 records)
        lengths = np.concatenate([np.full(len(b), b.width, np.int64) if isinstance(b, Templated) else b.size
                                  for b in self.batches]) if self.batches else np.zeros(0, np.int64)
        overhead = _MESSAGE_HEADER.itemsize if layout == "mcap" else _BAG1_RECORD_OVERHEAD
        self.end_offset = end_offset = np.cumsum(lengths[self.order] + overhead)  # as if all were in one chunk
        self.chunk_size = chunk_size
        self.bounds: list[tuple[int, int, int]] = []
        first, base = 0, prefix_len
        while first < n:
            consumed = int(end_offset[first - 1]) if first else 0
            # smallest last message with base + (end_offset[last] - consumed) > chunk_size
            last = max(first, int(np.searchsorted(end_offset, chunk_size - base + consumed, side="right")))
            self.bounds.append((first, min(last + 1, n), base))
            first, base = min(last + 1, n), 0
        last_lo, last_hi, last_base = self.bounds[-1] if self.bounds else (0, 0, 0)
        self.closed_last = bool(self.bounds) and (
            last_base + int(end_offset[last_hi - 1]) - (int(end_offset[last_lo - 1]) if last_lo else 0) > chunk_size)
        # Two record buffers used in turn: one being compressed while the next chunk is written into the
        # other (fresh ~1 MB arrays cost their page faults every chunk).
        self._buffers = [np.empty(0, np.uint8), np.empty(0, np.uint8)]

    def assemble(self, number: int, prefix: bytes, channel_ids: Sequence[int], *,
                 numbered: bool = True) -> tuple[Any, MessageIndexes]:
        """Chunk ``number``'s uncompressed records (``prefix`` first in the first chunk; a view of a buffer
        reused by chunk ``number + 2``) and what its message indexes need.  ``channel_ids``: the id written
        for each channel; ``numbered``: sequence = index in the channel (mcap's Writer), else 0 (rosbags)."""
        from deftrack_cli.io.fast.kernels import bag1_message_records, mcap_message_records, mcap_templated_records

        lo, hi, base = self.bounds[number]
        order, starts, times, end_offset = self.order, self.starts, self.times, self.end_offset
        rows = order[lo:hi]
        channel = np.searchsorted(starts, rows, side="right") - 1  # 0-based channel of each message
        before = int(end_offset[lo - 1]) if lo else 0
        size = base + int(end_offset[hi - 1]) - before
        if len(self._buffers[number % 2]) < size:
            self._buffers[number % 2] = np.empty(max(size, 2 * self.chunk_size if self.chunk_size < 1 << 26 else 0),
                                                 np.uint8)
        records = self._buffers[number % 2][:size]
        if number == 0:
            records[:base] = np.frombuffer(prefix, np.uint8)
        offsets = base + np.concatenate([[0], end_offset[lo:hi - 1] - before]).astype(np.int64)
        # the messages grouped by channel with one stable sort (radix on uint16 ids), file order within
        # each: the records are written a channel at a time, and each group is a message index
        by_channel = np.argsort(channel.astype(np.uint16), kind="stable")
        grouped = channel[by_channel]
        group_start = np.flatnonzero(np.diff(grouped)) + 1
        group_lo = np.concatenate([[0], group_start]).astype(np.int64)
        group_hi = np.concatenate([group_start, [len(grouped)]]).astype(np.int64)
        grouped_rows, grouped_offsets = rows[by_channel], offsets[by_channel]
        for g_lo, g_hi in zip(group_lo.tolist(), group_hi.tolist(), strict=True):
            c = int(grouped[g_lo])
            batch = self.batches[c]
            at, mine = grouped_offsets[g_lo:g_hi], grouped_rows[g_lo:g_hi]
            if self.layout == "ros1":
                assert isinstance(batch, Packed)
                bag1_message_records(records, at, mine, int(starts[c]), channel_ids[c], times, batch.buf, batch.start,
                                     batch.size)
            elif isinstance(batch, Templated):
                mcap_templated_records(records, at, mine, int(starts[c]), channel_ids[c], times, batch.template,
                                       batch.t_ns, batch.stamp_at, batch.seq_at, batch.bits, batch.block_at,
                                       batch.block_len, numbered)
            else:
                mcap_message_records(records, at, mine, int(starts[c]), channel_ids[c], times, batch.buf, batch.start,
                                     batch.size, numbered)
        first_seen = np.argsort(by_channel[group_lo])  # groups in the order of their first message
        chunk_times = times[rows]
        return records, MessageIndexes(grouped[group_lo][first_seen], group_lo[first_seen], group_hi[first_seen],
                                       times[grouped_rows], grouped_offsets, int(chunk_times.min()),
                                       int(chunk_times.max()))


@dataclass(frozen=True)
class MessageIndexes:
    """What a chunk's message indexes need: per channel present (in the order of its first message in
    the chunk) its 0-based number and its range ``lo:hi`` in ``log_ns`` / ``offsets`` (M,) int64 (the
    chunk's messages grouped by channel, file order within each: log time, record offset in the chunk);
    the chunk's first and last log time [ns]."""

    channels: IntArray
    lo: IntArray
    hi: IntArray
    log_ns: IntArray
    offsets: IntArray
    start_ns: int
    end_ns: int

    def mcap_entries(self) -> bytes:
        """The (u64 log time, u64 offset) pairs of MCAP message indexes, grouped as ``log_ns``."""
        entries = np.empty(len(self.log_ns), dtype=_INDEX_ENTRY)
        entries["log_time"] = self.log_ns
        entries["offset"] = self.offsets
        return entries.tobytes()


_Pack = Callable[[Any], tuple[int, bytes]]


@contextmanager
def _worker(threaded: bool) -> Iterator[Callable[[_Pack, Any], Future[tuple[int, bytes]]]]:
    """``with _worker(threaded) as submit``: ``submit(func, arg)`` gives a Future of ``func(arg)``, run on
    one worker thread when ``threaded``, else at once."""
    if threaded:
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-zstd") as pool:
            yield pool.submit
        return

    def now(func: _Pack, arg: Any) -> Future[tuple[int, bytes]]:
        done: Future[tuple[int, bytes]] = Future()
        done.set_result(func(arg))
        return done

    yield now
