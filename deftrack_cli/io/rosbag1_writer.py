"""ROS 1 bag writer (uncompressed v2.0 chunks) from a :class:`Run`.

The file is the one rosbags' ``rosbag1.Writer`` writes for ``open()``, ``add_connection`` per topic
(typestore definitions), ``write`` of every message in log-time order (ties in topic order) and
``close()``, built a chunk at a time: ``Writer.write`` does Python work per message (seconds for a
one-minute simulation).  The chunks are planned as the MCAP ones
(:class:`~deftrack_cli.io.fast.chunk_writer.MessageChunks`, ROS 1 layout): a chunk's message data
records are written into one array by the compiled
:func:`~deftrack_cli.io.fast.kernels.bag1_message_records` and its index records are numpy ``tobytes``;
the other records (bag header, connections, chunk headers, chunk infos) are rosbags'
own ``Header`` records, in the Writer's layout: the connection records open the first chunk and
are repeated at the index, a chunk is closed as soon as its data exceeds 1 MiB, the bag header is
padded to 4096 bytes and rewritten at the end (tests/io/test_write_fast.py compares the files).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np

from deftrack_cli.io.ros_collect import writing_errors
from deftrack_cli.io.ros_messages import (
    METADATA_TOPIC,
    STRING,
    OutTopic,
    encode_run,
    encode_strings,
    output_metadata,
)
from deftrack_cli.io.ros_objects import typestore
from deftrack_cli.model import Run

if TYPE_CHECKING:
    from deftrack_cli.io.fast.chunk_writer import MessageIndexes

CHUNK_THRESHOLD = 1 << 20  # rosbags' Writer.chunk_threshold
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
    store = typestore("ros1")
    with writing_errors(path, "the ROS 1 bag writer failed"), Path(path).open("xb") as handle:
        write_bag1_chunked(handle, topics, [store.generate_msgdef(t.msg_type) for t in topics])


def write_bag1_chunked(handle: BinaryIO, topics: Sequence[OutTopic], definitions: Sequence[tuple[str, str]],
                       chunk_threshold: int = CHUNK_THRESHOLD) -> None:
    """Write a whole ROS 1 bag to ``handle`` (seekable, at its start): ``topics`` in order as connections
    0, 1, ... with ``definitions`` (message definition, md5sum) each, every message at its log time."""
    from rosbags.rosbag1.writer import Header
    from rosbags.typesys.msg import denormalize_msgtype

    from deftrack_cli.io.fast.chunk_writer import MessageChunks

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

    def write_chunk(data: memoryview, index: MessageIndexes | None, chunk_pos: int) -> bytes:
        """Write a chunk record and its index records; returns its chunk info record."""
        chunk = Header()
        chunk.set_string("compression", "none")
        chunk.set_uint32("size", len(data))
        handle.write(_record_header(chunk, _OP_CHUNK) + struct.pack("<I", len(data)))
        handle.write(data)
        info_counts: list[bytes] = []
        if index is not None:  # index records per connection, in the order of their first message in the chunk
            entries = np.empty(len(index.log_ns), dtype=[("sec", "<u4"), ("nsec", "<u4"), ("offset", "<u4")])
            entries["sec"] = index.log_ns // 1_000_000_000
            entries["nsec"] = index.log_ns % 1_000_000_000
            entries["offset"] = index.offsets
            entry_bytes = entries.tobytes()
            for c, lo, hi in zip(index.channels.tolist(), index.lo.tolist(), index.hi.tolist(), strict=True):
                header = Header()
                header.set_uint32("ver", 1)
                header.set_uint32("conn", c)
                header.set_uint32("count", hi - lo)
                handle.write(_record_header(header, _OP_IDXDATA) + struct.pack("<I", 12 * (hi - lo))
                             + entry_bytes[12 * lo:12 * hi])
                info_counts.append(struct.pack("<II", c, hi - lo))
        info = Header()
        info.set_uint32("ver", 1)
        info.set_uint64("chunk_pos", chunk_pos)
        info.set_time("start_time", index.start_ns if index is not None else 0)
        info.set_time("end_time", index.end_ns if index is not None else 0)
        info.set_uint32("count", len(info_counts))
        return _record_header(info, _OP_CHUNK_INFO) + struct.pack("<I", 8 * len(info_counts)) + b"".join(info_counts)

    handle.write(_MAGIC + bag_header(0, 0, 0))
    connections = b"".join(connection(cid, t, *d) for cid, (t, d) in enumerate(zip(topics, definitions, strict=True)))

    plan = MessageChunks([t.raws for t in topics], [t.t_ns for t in topics], len(connections), chunk_threshold,
                         layout="ros1")
    conn_ids = list(range(len(topics)))
    position = len(_MAGIC) + 4096
    chunk_infos: list[bytes] = []
    if not plan.bounds and connections:  # the Writer's first chunk holds the connections even without messages
        chunk_infos.append(write_chunk(memoryview(connections), None, position))
        position = handle.tell()
    for number in range(len(plan.bounds)):
        data, index = plan.assemble(number, connections, conn_ids)
        chunk_infos.append(write_chunk(data.data, index, position))
        position = handle.tell()
    index_pos = position
    handle.write(connections)
    handle.write(b"".join(chunk_infos))
    handle.seek(len(_MAGIC))
    handle.write(bag_header(index_pos, len(topics), len(chunk_infos)))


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
