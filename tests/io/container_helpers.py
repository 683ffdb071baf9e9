"""Containers and damaged copies for the reader tests, written in tmp_path with rosbags' / mcap's writers.

* :func:`sqlite_bag`: a ROS 2 bag in sqlite3 storage (deftrack writes mcap storage only);
* :func:`left_in_wal`: the same bag as a killed recorder in WAL mode leaves it (the last messages only
  in ``<db>-wal``);
* :func:`folder_state`: what a folder holds (names, sizes, modification times, content hashes), to
  compare before and after a command.
"""

from __future__ import annotations

import hashlib
import shutil
import sqlite3
from pathlib import Path

from deftrack_cli.io import ros_codec
from deftrack_cli.io.ros_messages import encode_run, escape_custom_data, merged_order, output_metadata
from deftrack_cli.model import Run


def sqlite_bag(run: Run, path: Path, *, compression: str = "") -> Path:
    """Write ``run`` as a ROS 2 bag folder in sqlite3 storage (``compression``: "", "message" or "file")."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    topics = encode_run(run, "cdr")
    store = ros_codec.typestore("cdr")
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
    if compression:
        writer.set_compression(getattr(Writer.CompressionMode, compression.upper()), Writer.CompressionFormat.ZSTD)
    for key, value in output_metadata(run).items():
        writer.set_custom_data(key, escape_custom_data(value))
    with writer:
        conns = [writer.add_connection(t.topic, t.msg_type, typestore=store) for t in topics]
        raws = [t.messages() for t in topics]
        times = [t.t_ns.tolist() for t in topics]
        for which, index in merged_order(topics):
            writer.write(conns[which], times[which][index], raws[which][index])
    return path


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
