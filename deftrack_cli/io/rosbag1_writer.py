"""ROS 1 bag writer (uncompressed v2.0 chunks) from a :class:`Run`.

The file is the one rosbags' ``rosbag1.Writer`` writes for ``open()``, ``add_connection`` per topic
(typestore definitions), ``write`` of every message in log-time order (ties in topic order) and
``close()``, built a chunk at a time: ``Writer.write`` costs ~8 µs of Python per message (seconds
for a one-minute simulation).  The message data records of a chunk are written into one array by
the compiled :func:`~deftrack_cli.io.kernels.bag1_message_records` and its index records are numpy
``tobytes``; the other records (bag header, connections, chunk headers, chunk infos) are rosbags'
own ``Header`` records, in the Writer's layout: the connection records open the first chunk and
are repeated at the index, a chunk is closed as soon as its data exceeds 1 MiB, the bag header is
padded to 4096 bytes and rewritten at the end (tests/io/test_write_fast.py compares the files).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from deftrack_cli.io import ros_codec
from deftrack_cli.io.ros_collect import writing_errors
from deftrack_cli.io.ros_messages import (
    METADATA_TOPIC,
    STRING,
    OutTopic,
    encode_run,
    encode_strings,
    output_metadata,
)
from deftrack_cli.model import Run

CHUNK_THRESHOLD = 1 << 20  # rosbags' Writer.chunk_threshold
_RECORD_OVERHEAD = 46  # u32 header length, the 38 header bytes (op, conn, time), u32 data length
_OP_MSGDATA, _OP_BAGHEADER, _OP_IDXDATA, _OP_CHUNK, _OP_CHUNK_INFO, _OP_CONNECTION = 2, 3, 4, 5, 6, 7
_MAGIC = b"#ROSBAG V2.0\n"


def write_rosbag1(run: Run, path: Path) -> None:
    """Write the canonical topics and a ``/deftrack/metadata`` JSON String (at the run's start time)."""
    topics = encode_run(run, "ros1")
    meta = output_metadata(run)
    if meta:
        text = json.dumps(meta, sort_keys=True)
        topics.append(OutTopic(METADATA_TOPIC, STRING, np.array([run.start_ns], np.int64),
                               encode_strings([text], "ros1")))
    store = ros_codec.typestore("ros1")
    with writing_errors(path, "the ROS 1 bag writer failed"), Path(path).open("xb") as handle:
        write_bag1_chunked(handle, topics, [store.generate_msgdef(t.msg_type) for t in topics])


def write_bag1_chunked(handle: BinaryIO, topics: Sequence[OutTopic], definitions: Sequence[tuple[str, str]],
                       chunk_threshold: int = CHUNK_THRESHOLD) -> None:
    """Write a whole ROS 1 bag to ``handle`` (seekable, at its start): ``topics`` in order as connections
    0, 1, ... with ``definitions`` (message definition, md5sum) each, every message at its log time."""
    from rosbags.rosbag1.writer import Header
    from rosbags.typesys.msg import denormalize_msgtype

    from deftrack_cli.io.kernels import bag1_message_records

    def bag_header(index_pos: int, conn_count: int, chunk_count: int) -> bytes:
        header = Header()
        header.set_uint64("index_pos", index_pos)
        header.set_uint32("conn_count", conn_count)
        header.set_uint32("chunk_count", chunk_count)
        return _record(header, _OP_BAGHEADER, pad_to=4096)

    def connection(cid: int, topic: OutTopic, msgdef: str, md5sum: str) -> bytes:
        first = Header()
        first.set_uint32("conn", cid)
        first.set_string("topic", topic.topic)
        second = Header()
        second.set_string("topic", topic.topic)
        second.set_string("type", denormalize_msgtype(topic.msg_type))
        second.set_string("md5sum", md5sum)
        second.set_string("message_definition", msgdef)
        return _record(first, _OP_CONNECTION) + _record(second, None)

    handle.write(_MAGIC + bag_header(0, 0, 0))
    connections = b"".join(connection(cid, t, *d) for cid, (t, d) in enumerate(zip(topics, definitions, strict=True)))

    counts = np.array([len(t.raws) for t in topics], np.int64)
    if any(len(t.t_ns) != count for t, count in zip(topics, counts.tolist(), strict=True)):
        raise ValueError("write_bag1_chunked: a topic has not one log time per message")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if topics else counts
    times = np.concatenate([np.asarray(t.t_ns, np.int64) for t in topics]) if topics else np.zeros(0, np.int64)
    order = np.argsort(times, kind="stable")  # log-time order, ties in topic order
    batches = [_packed(t.raws) for t in topics]
    lengths = np.concatenate([b.size for b in batches]) if batches else np.zeros(0, np.int64)
    end_offset = np.cumsum(lengths[order] + _RECORD_OVERHEAD)  # as if all were in one chunk
    n = len(order)

    # Chunks as the Writer closes them: right after the message that takes the data past the threshold
    # (the first chunk opens with the connection records, and is written even without messages).
    bounds: list[tuple[int, int, int]] = []
    first, base = 0, len(connections)
    while first < n:
        consumed = int(end_offset[first - 1]) if first else 0
        last = max(first, int(np.searchsorted(end_offset, chunk_threshold - base + consumed, side="right")))
        bounds.append((first, min(last + 1, n), base))
        first, base = min(last + 1, n), 0
    if not bounds and connections:
        bounds.append((0, 0, len(connections)))

    position = len(_MAGIC) + 4096
    chunk_infos: list[bytes] = []
    for number, (lo, hi, base) in enumerate(bounds):
        rows = order[lo:hi]
        topic_of = np.searchsorted(starts, rows, side="right") - 1
        before = int(end_offset[lo - 1]) if lo else 0
        data = np.empty(base + (int(end_offset[hi - 1]) - before if hi > lo else 0), np.uint8)
        if number == 0:
            data[:base] = np.frombuffer(connections, np.uint8)
        offsets = base + np.concatenate([[0], end_offset[lo:hi - 1] - before]).astype(np.int64) if hi > lo \
            else np.zeros(0, np.int64)
        by_topic = np.argsort(topic_of.astype(np.uint16), kind="stable")  # grouped, file order within each
        grouped = topic_of[by_topic]
        group_start = np.flatnonzero(np.diff(grouped)) + 1
        group_lo = np.concatenate([[0], group_start]).astype(np.int64) if hi > lo else np.zeros(0, np.int64)
        group_hi = np.concatenate([group_start, [len(grouped)]]).astype(np.int64) if hi > lo else group_lo
        grouped_rows, grouped_offsets = rows[by_topic], offsets[by_topic]
        for g_lo, g_hi in zip(group_lo.tolist(), group_hi.tolist(), strict=True):
            c = int(grouped[g_lo])
            bag1_message_records(data, grouped_offsets[g_lo:g_hi], grouped_rows[g_lo:g_hi], int(starts[c]), c, times,
                                 batches[c].buf, batches[c].start, batches[c].size)

        chunk = Header()
        chunk.set_string("compression", "none")
        chunk.set_uint32("size", len(data))
        chunk_pos = position
        head = _record_header(chunk, _OP_CHUNK) + struct.pack("<I", len(data))
        handle.write(head)
        handle.write(data.data)  # (a memoryview: no copy)
        position += len(head) + len(data)
        # index records per connection, in the order of their first message in the chunk
        entries = np.empty(len(grouped), dtype=[("sec", "<u4"), ("nsec", "<u4"), ("offset", "<u4")])
        chunk_times = times[grouped_rows]
        entries["sec"] = chunk_times // 1_000_000_000
        entries["nsec"] = chunk_times % 1_000_000_000
        entries["offset"] = grouped_offsets
        entry_bytes = entries.tobytes()
        info_counts: list[bytes] = []
        for g in np.argsort(by_topic[group_lo], kind="stable").tolist():
            c, g_lo, g_hi = int(grouped[group_lo[g]]), int(group_lo[g]), int(group_hi[g])
            index = Header()
            index.set_uint32("ver", 1)
            index.set_uint32("conn", c)
            index.set_uint32("count", g_hi - g_lo)
            record = _record_header(index, _OP_IDXDATA) + struct.pack("<I", 12 * (g_hi - g_lo)) \
                + entry_bytes[12 * g_lo:12 * g_hi]
            handle.write(record)
            position += len(record)
            info_counts.append(struct.pack("<II", c, g_hi - g_lo))
        info = Header()
        info.set_uint32("ver", 1)
        info.set_uint64("chunk_pos", chunk_pos)
        info.set_time("start_time", int(chunk_times.min()) if len(chunk_times) else 0)
        info.set_time("end_time", int(chunk_times.max()) if len(chunk_times) else 0)
        info.set_uint32("count", len(info_counts))
        chunk_infos.append(_record_header(info, _OP_CHUNK_INFO) + struct.pack("<I", 8 * len(info_counts))
                           + b"".join(info_counts))

    index_pos = position
    handle.write(connections)
    handle.write(b"".join(chunk_infos))
    handle.seek(len(_MAGIC))
    handle.write(bag_header(index_pos, len(topics), len(bounds)))


def _record_header(header: Any, opcode: int | None) -> bytes:
    """A record's header as rosbags writes it (u32 size, then ``op`` and the fields)."""
    from io import BytesIO

    out = BytesIO()
    header.write(out, opcode)
    return out.getvalue()


def _record(header: Any, opcode: int | None, pad_to: int = 0) -> bytes:
    """A record's header, then (with ``pad_to``) the Writer's padding as its data: ``pad_to`` bytes in all."""
    head = _record_header(header, opcode)
    if not pad_to:
        return head
    pad = pad_to - 4 - len(head)
    return head + struct.pack("<I", pad) + b" " * pad


def _packed(raws: Sequence[bytes] | ros_codec.Batch) -> ros_codec.Packed:
    """A topic's messages as one packed batch with start and size arrays (read-only, one numba specialisation)."""
    if isinstance(raws, ros_codec.Templated):
        batch = raws.packed()
    elif isinstance(raws, ros_codec.Packed):
        batch = raws
    else:
        batch = ros_codec.Packed.from_bytes(list(raws))
    arrays: list[Any] = [batch.buf, np.asarray(batch.start, np.int64), np.asarray(batch.size, np.int64)]
    views: list[Any] = []
    for arr in arrays:
        view = np.ascontiguousarray(arr).view()
        view.setflags(write=False)
        views.append(view)
    return ros_codec.Packed(views[0], views[1], views[2])

