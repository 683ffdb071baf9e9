"""ROS 2 bag writer (mcap storage, version 9) from a :class:`Run`; metadata in ``custom_data``.

rosbags' ``rosbag2.Writer`` opens the bag, registers the connections, writes ``metadata.yaml`` and
the MCAP summary; the messages are not handed to its ``write`` one at a time (Python work per
message: seconds for a one-minute simulation) but written a chunk at a time into its MCAP storage,
as its ``McapWriter.write`` / ``close_chunk`` would write them (records from
:class:`~deftrack_cli.io.fast.chunk_writer.MessageChunks`: sequence 0, no compression, no CRC, a chunk
closed as soon as its records exceed 1 MiB), with the counts and times its ``close`` then writes.
That relies on the storage's internals: with another storage class, compression or a bag already
written to, every message goes through ``write`` instead (tests/io/test_write_fast.py compares the
bags written both ways).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from deftrack_cli.io.ros_collect import writing_errors
from deftrack_cli.io.ros_messages import OutTopic, encode_run, escape_custom_data, merged_order, output_metadata
from deftrack_cli.io.ros_objects import typestore
from deftrack_cli.model import Run

CHUNK_SIZE = 1 << 20  # rosbags' McapWriter closes a chunk past this many bytes of records
_OP_CHUNK, _OP_MESSAGE_INDEX = 0x06, 0x07


def write_rosbag2(run: Run, path: Path, *, per_message: bool = False) -> None:
    """Write a ROS 2 bag folder at ``path`` (which must not exist yet).

    ``per_message``: hand every message to rosbags' ``Writer.write`` (the reference; same bag).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    topics = encode_run(run, "cdr")
    store = typestore("cdr")
    with writing_errors(path, "the ROS 2 bag writer failed"):
        writer = Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP)
        for key, value in output_metadata(run).items():
            writer.set_custom_data(key, escape_custom_data(value))
        writer.open()
        try:
            conns = [writer.add_connection(t.topic, t.msg_type, typestore=store) for t in topics]
            if per_message or not _write_chunks(writer, conns, topics):
                raws = [t.messages() for t in topics]  # bytes per message: the writer takes them one at a time
                times = [t.t_ns.tolist() for t in topics]
                for which, index in merged_order(topics):
                    writer.write(conns[which], times[which][index], raws[which][index])
        finally:
            writer.close()


def _write_chunks(writer: Any, conns: Sequence[Any], topics: Sequence[OutTopic]) -> bool:
    """Write every message into the writer's MCAP storage as its ``write`` would; False (nothing
    written) when the storage is not the one this knows."""
    from collections import defaultdict
    from io import BytesIO

    from rosbags.rosbag2 import CompressionMode
    from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk

    from deftrack_cli.io.fast.chunk_writer import MessageChunks

    storage = writer.storage
    if type(storage) is not McapWriter or storage.compression or writer.compression_mode is not CompressionMode.NONE \
            or storage.chunks or storage.chunk.msgs or not all(hasattr(writer, a) for a in (
                "counts", "min_timestamp", "max_timestamp")):
        return False
    prefix = storage.chunk.bio.getvalue()  # the schema and channel records opening the first chunk
    plan = MessageChunks([t.raws for t in topics], [t.t_ns for t in topics], len(prefix), CHUNK_SIZE)
    if plan.n == 0:
        return True  # (close() writes the chunk of schemas and channels)
    ids = [int(c.id) for c in conns]
    bio = storage.bio
    position = bio.tell()
    for number in range(len(plan.bounds)):
        records, index = plan.assemble(number, prefix, ids, numbered=False)
        size = len(records)
        head = struct.pack("<BQQQQIIQ", _OP_CHUNK, 8 + 8 + 8 + 4 + 4 + 8 + size, index.start_ns, index.end_ns, size,
                           0, 0, size)  # times, uncompressed size, CRC 0, compression "", compressed size
        chunk_start = position
        bio.write(head)
        bio.write(records.data)
        position += len(head) + size
        chunk_end = position
        offsets = []
        entries = index.mcap_entries()
        for c, lo, hi in zip(index.channels.tolist(), index.lo.tolist(), index.hi.tolist(), strict=True):
            offsets.append(struct.pack("<HQ", ids[c], position))
            record = struct.pack("<BQHI", _OP_MESSAGE_INDEX, 2 + 4 + 16 * (hi - lo), ids[c], 16 * (hi - lo)) \
                + entries[16 * lo:16 * hi]
            bio.write(record)
            position += len(record)
        chunk_index = BytesIO()  # the chunk index record's content, written by close()
        chunk_index.write(struct.pack("<QQQQI", index.start_ns, index.end_ns, chunk_start, chunk_end - chunk_start,
                                      10 * len(offsets)) + b"".join(offsets)
                          + struct.pack("<QIQQ", position - chunk_end, 0, size, size))
        storage.chunks.append(chunk_index)
    storage.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))  # nothing left open
    start_ns, end_ns = int(plan.times.min()), int(plan.times.max())
    storage.message_start_time = min(storage.message_start_time, start_ns)
    storage.message_end_time = max(storage.message_end_time, end_ns)
    writer.min_timestamp = min(writer.min_timestamp, start_ns)
    writer.max_timestamp = max(writer.max_timestamp, end_ns)
    for cid, count in zip(ids, plan.counts.tolist(), strict=True):
        storage.channel_stats[cid] += count
        writer.counts[cid] += count
    return True
