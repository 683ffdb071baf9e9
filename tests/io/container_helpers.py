"""Containers and damaged copies for the reader tests, written in tmp_path with rosbags' / mcap's writers.

* :func:`sqlite_bag`: a ROS 2 bag in sqlite3 storage (deftrack writes mcap storage only);
* :func:`time_slice`: a stretch of a run (the parts of a split recording);
* :func:`left_in_wal`: the same bag as a killed recorder in WAL mode leaves it (the last messages only
  in ``<db>-wal``);
* :func:`mcap_by_writer`: an MCAP written message by message by the mcap package's ``Writer``
  (chunked or not, chunk size, compression), optionally with messages on a channel id it never defines;
* :func:`chunk_offsets`, :func:`set_chunk_compression`, :func:`break_chunk_crc`: damage chunk records
  in place (the file keeps its length and framing);
* :func:`folder_state`: what a folder holds (names, sizes, modification times, content hashes), to
  compare before and after a command.
"""

from __future__ import annotations

import hashlib
import shutil
import sqlite3
import struct
from pathlib import Path

from deftrack_cli.io import ros_objects
from deftrack_cli.io.ros_messages import encode_run, escape_custom_data, merged_order, output_metadata, ros2_schema
from deftrack_cli.model import Run


def sqlite_bag(run: Run, path: Path, *, compression: str = "", storage: str = "sqlite3") -> Path:
    """Write ``run`` as a ROS 2 bag folder with rosbags' writer (``storage``: sqlite3 or mcap; ``compression``:
    "", "message" or "file", zstd)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    topics = encode_run(run, "cdr")
    store = ros_objects.typestore("cdr")
    writer = Writer(path, version=9, storage_plugin=getattr(StoragePlugin, storage.upper()))
    if compression:
        writer.set_compression(getattr(CompressionMode, compression.upper()), CompressionFormat.ZSTD)
    for key, value in output_metadata(run).items():
        writer.set_custom_data(key, escape_custom_data(value))
    with writer:
        conns = [writer.add_connection(t.topic, t.msg_type, typestore=store) for t in topics]
        raws = [t.messages() for t in topics]
        times = [t.t_ns.tolist() for t in topics]
        for which, index in merged_order(topics):
            writer.write(conns[which], times[which][index], raws[which][index])
    return path


def time_slice(run: Run, start_s: float, end_s: float) -> Run:
    """The samples of ``run`` in [start_s, end_s) from its start (a part of a split recording)."""
    import dataclasses

    streams = []
    for stream in run.streams:
        sel = (stream.t_ns >= run.start_ns + int(start_s * 1e9)) & (stream.t_ns < run.start_ns + int(end_s * 1e9))
        streams.append(dataclasses.replace(stream, t_ns=stream.t_ns[sel], values=stream.values[sel]))
    return dataclasses.replace(run, streams=tuple(streams))


def left_in_wal(bag: Path, out: Path, pending_messages: int) -> Path:
    """Copy the sqlite3 bag ``bag`` to ``out`` as a recorder in WAL mode leaves it when killed: its last
    ``pending_messages`` messages only in ``<db>-wal`` (not yet merged into the database)."""
    (db,) = bag.glob("*.db3")
    work = out.with_name(out.name + "-work")
    work.mkdir()
    shutil.copyfile(db, work / "full.db3")
    shutil.copyfile(db, work / db.name)
    conn = sqlite3.connect(work / db.name)
    (n,) = conn.execute("SELECT count(*) FROM messages").fetchone()
    keep = n - pending_messages
    conn.execute("DELETE FROM messages WHERE id > ?", (keep,))
    conn.commit()
    conn.execute("PRAGMA journal_mode=WAL").fetchone()
    conn.execute("PRAGMA wal_autocheckpoint=0").fetchone()
    conn.execute("ATTACH DATABASE ? AS full", (str(work / "full.db3"),))
    conn.execute("INSERT INTO messages SELECT * FROM full.messages WHERE id > ?", (keep,))
    conn.commit()
    out.mkdir()
    shutil.copyfile(bag / "metadata.yaml", out / "metadata.yaml")
    for name in (db.name, db.name + "-wal"):  # while the connection is open: nothing checkpointed yet
        shutil.copyfile(work / name, out / name)
    conn.close()
    shutil.rmtree(work)
    return out


def folder_state(folder: Path) -> dict[str, tuple[int, int, str]]:
    """Every entry under ``folder`` -> (size, mtime ns, sha256 of its bytes); folders have size -1."""
    state: dict[str, tuple[int, int, str]] = {}
    for entry in sorted(folder.rglob("*")):
        info = entry.lstat()
        digest = hashlib.sha256(entry.read_bytes()).hexdigest() if entry.is_file() else ""
        state[str(entry.relative_to(folder))] = (info.st_size if entry.is_file() else -1, info.st_mtime_ns, digest)
    return state


def mcap_by_writer(run: Run, path: Path, *, chunked: bool = True, chunk_size: int = 1 << 20,
                   compression: str = "zstd", unknown_channel: int | None = None) -> Path:
    """Write ``run``'s ROS 2 messages with ``mcap.writer.Writer``, one ``add_message`` each (log-time order);
    ``unknown_channel``: every 10th pose message is also written on that channel id, which is never registered."""
    from mcap.writer import CompressionType, Writer

    topics = encode_run(run, "cdr")
    with path.open("wb") as handle:
        writer = Writer(handle, chunk_size=chunk_size, use_chunking=chunked,
                        compression=getattr(CompressionType, compression.upper()))
        writer.start(profile="ros2", library="tests")
        schemas: dict[str, int] = {}
        ids = []
        for t in topics:
            if t.msg_type not in schemas:
                schemas[t.msg_type] = writer.register_schema(t.msg_type, "ros2msg", ros2_schema(t.msg_type))
            ids.append(writer.register_channel(t.topic, "cdr", schemas[t.msg_type]))
        raws = [t.messages() for t in topics]
        for which, index in merged_order(topics):
            t_ns = int(topics[which].t_ns[index])
            writer.add_message(ids[which], t_ns, raws[which][index], t_ns, index)
            if unknown_channel is not None and which == 0 and index % 10 == 0:
                writer.add_message(unknown_channel, t_ns, raws[which][index], t_ns, index)
        writer.finish()
    return path


def chunk_offsets(data: bytes) -> list[int]:
    """Offsets of the top-level chunk records of an MCAP file."""
    offsets, pos = [], 8
    while pos + 9 <= len(data) - 8:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x06:
            offsets.append(pos)
        if opcode == 0x0F:  # data end: the summary follows
            break
        pos += 9 + length
    return offsets


def set_chunk_compression(path: Path, index: int, name: str) -> None:
    """Rename the compression of chunk ``index`` (same length as the old name: the framing stays valid)."""
    data = bytearray(path.read_bytes())
    at = chunk_offsets(bytes(data))[index] + 9 + 28
    (length,) = struct.unpack_from("<I", data, at)
    assert len(name) == length, (name, length)
    data[at + 4:at + 4 + length] = name.encode()
    path.write_bytes(bytes(data))


def break_chunk_crc(path: Path, index: int) -> None:
    """Flip the bits of chunk ``index``'s stored CRC of its uncompressed records."""
    data = bytearray(path.read_bytes())
    at = chunk_offsets(bytes(data))[index] + 9 + 24
    (crc,) = struct.unpack_from("<I", data, at)
    assert crc != 0, "the writer stored no CRC"
    struct.pack_into("<I", data, at, crc ^ 0xFFFFFFFF)
    path.write_bytes(bytes(data))
