"""ROS 1 bag (v2.0, uncompressed, bz2 or lz4 chunks) reader, no ROS installation needed.

The records are walked in file order by :mod:`deftrack_cli.io.fast.bag1_scan` (chunks taken apart
with numpy through their index data records, and it keeps the complete chunks of a truncated
bag); rosbags' reader is the fallback for bags the scanner cannot walk.  The embedded message definitions are
not needed: deftrack only decodes standard types whose wire layout has not changed since ROS 1
began, so old bags whose definitions name ``roslib/Header`` (pre-2011) load like any other.
Other types are listed with their counts.
"""

from __future__ import annotations

import struct
from pathlib import Path

from deftrack_cli.errors import LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_collect import Collected, brief, collect_messages, concat_log, library_errors
from deftrack_cli.io.ros_messages import (
    METADATA_TOPIC,
    STRING,
    TopicData,
    collects,
    new_topic,
    parse_metadata_json,
    same_topic,
)
from deftrack_cli.model import Run


def read_rosbag1(path: Path, options: ReadOptions) -> Run:
    """Read a ROS 1 bag into a :class:`Run`; metadata from the ``/deftrack/metadata`` JSON topic.

    Raises
    ------
    LogError
        Not a bag, or corrupted before its first complete chunk.
    """
    return collect_rosbag1(Path(path), options).build(str(path), options)


def collect_rosbag1(path: Path, options: ReadOptions | None = None) -> Collected:
    """The topics, metadata (from the ``/deftrack/metadata`` JSON topic) and notes of a ROS 1 bag; ``options``
    say which topics' messages are collected (the supported types and the topics named with fields).

    Raises
    ------
    LogError
        Not a bag, or corrupted before its first complete chunk.
    """
    from deftrack_cli.io.fast.bag1_scan import scan_bag1

    path = Path(path)
    notes: list[str] = []
    try:
        scan = scan_bag1(path, lambda topic, msg_type: collects(topic, msg_type, options))
        by_topic: dict[str, TopicData] = {}
        for conn in scan.connections.values():
            data = by_topic.get(conn.topic)
            if data is None:
                data = by_topic[conn.topic] = new_topic(conn.topic, conn.msg_type, "ros1", options, conn.msgdef,
                                                        "ros1msg")
            data.log_ns = concat_log(data.log_ns, conn.log_parts)
            data.pieces.extend(conn.pieces)
            conn.log_parts, conn.pieces = [], []  # TopicData holds them now (freed once decoded)
        if scan.lost:
            notes.append(scan.lost)
        if not by_topic and scan.lost:
            raise LogError(f"reading {path}: the ROS 1 bag is truncated before its first complete chunk; "
                           "nothing could be recovered")
    except LogError:
        raise
    except Exception as err:
        by_topic = _read_with_rosbags(path, err, options)
    metadata: dict[str, str] = {}
    for topic, data in by_topic.items():
        if same_topic(topic, METADATA_TOPIC) and data.msg_type == STRING:
            texts = [_ros1_string(raw) for piece in data.messages() for raw in piece.to_list()]
            metadata, meta_notes = parse_metadata_json(str(path), texts)
            notes.extend(meta_notes)
    return Collected("ros1bag", by_topic, metadata, notes)


def _read_with_rosbags(path: Path, scan_error: Exception, options: ReadOptions | None) -> dict[str, TopicData]:
    from rosbags.rosbag1 import Reader

    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:
        raise LogError(f"reading {path}: the ROS 1 bag is truncated, corrupted or not a bag, nothing could be "
                       f"recovered ({brief(scan_error)}; {brief(err)})") from err
    try:
        with library_errors(path, "reading messages"):
            by_topic = collect_messages(reader, "ros1", options)
    finally:
        reader.close()
    return by_topic


def _ros1_string(raw: bytes) -> str:
    (length,) = struct.unpack_from("<I", raw, 0)
    return bytes(raw[4:4 + length]).decode("utf-8", errors="replace")
