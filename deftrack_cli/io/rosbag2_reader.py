"""ROS 2 bag folder reader (metadata.yaml; sqlite3 or mcap storage; split bags read as one run).

Uncompressed mcap storage is walked by deftrack's MCAP scanner (fastest, and it keeps the
complete chunks of a cut storage file); uncompressed sqlite3 storage is queried directly, one
``group_concat`` result row per batch of messages, over two connections; compressed bags and
anything these cannot read go through rosbags' reader.

Nothing is ever created beside a recording: sqlite3 storage is opened ``immutable`` (no ``-shm`` /
``-wal`` files, no locks, works on a read-only mount).  A database whose write-ahead log or rollback
journal was left beside it (a recorder that was killed) is read from a private copy in the temporary
directory with that log applied, and a note says so.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from deftrack_cli.errors import LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_collect import (
    Collected,
    brief,
    collect_messages,
    concat_log,
    custom_from_serialized,
    decompress_messages,
    library_errors,
    merge_topics,
)
from deftrack_cli.io.ros_messages import TopicData, new_topic, unescape_custom_data
from deftrack_cli.io.sniff import MCAP_MAGIC, SQLITE_MAGIC, head_of, is_zstd
from deftrack_cli.model import Run


def read_rosbag2(path: Path, options: ReadOptions) -> Run:
    """Read a ROS 2 bag folder into a :class:`Run`; metadata from ``custom_data`` in metadata.yaml.

    Raises
    ------
    LogError
        No metadata.yaml, unreadable metadata, missing or truncated storage files.
    """
    return collect_rosbag2(Path(path), options).build(str(path), options)


def collect_rosbag2(path: Path, options: ReadOptions | None = None, only: Sequence[Path] | None = None) -> Collected:
    """The topics, custom_data and notes of the bag folder ``path``; ``only``: which of its storage files to read
    (default: all that metadata.yaml lists), under the bag's settings (storage, compression); ``options`` say
    which topics' messages are collected (the supported types and the topics named with fields).

    Raises
    ------
    LogError
        No metadata.yaml, unreadable metadata, missing or truncated storage files.
    """
    path = Path(path)
    if not (path / "metadata.yaml").is_file():
        raise LogError(f"reading {path}: a directory without metadata.yaml is not a ROS 2 bag; pass the bag folder")
    with readable_bag(path) as (bag, notes):
        collected = _collect_folder(bag, path, None if only is None else [bag / f.name for f in only], options)
    collected.notes[:0] = notes
    return collected


def collect_storage_alone(files: Sequence[Path], options: ReadOptions | None = None, *, note: bool = True
                          ) -> Collected:
    """ROS 2 storage files (sqlite3 or mcap, either zstd-compressed whole) read without a metadata.yaml: the
    topics and types they hold, messages compressed one by one recognised by their zstd frames.

    Raises
    ------
    LogError
        A file is neither sqlite3 nor MCAP storage, or damaged beyond reading.
    """
    found_parts: list[tuple[str, dict[str, TopicData]]] = []
    custom: dict[str, str] = {}
    notes = [f"{files[0].name}: no metadata.yaml beside it names it, so it was read on its own, with the topics and "
             "types it holds"] if note and len(files) == 1 else []
    with _local_storage(files) as (storage, storage_notes):
        notes.extend(storage_notes)
        for original, file in zip(files, storage, strict=True):
            head = head_of(file)
            if head.startswith(SQLITE_MAGIC):
                found, more = _sqlite_alone(original, file, custom, options)
            elif head.startswith(MCAP_MAGIC):
                from deftrack_cli.io.mcap_reader import collect_mcap

                alone = collect_mcap(file, options)
                found, more = alone.topics, alone.notes
                custom.update({k: v for k, v in alone.metadata.items() if k not in custom})
            else:
                raise LogError(f"reading {original}: neither sqlite3 nor MCAP storage (after decompressing it)"
                               if original != file else f"reading {original}: neither sqlite3 nor MCAP storage")
            notes.extend(f"{original.name}: {n}" if len(files) > 1 else n for n in more)
            found_parts.append((str(original), found))
    topics = merge_topics(found_parts)
    notes.extend(decompress_messages(topics))
    if custom:
        notes.append("custom_data metadata read from the copy of the bag's metadata kept in the storage file")
    return Collected("ros2bag", topics, custom, notes)


def _sqlite_alone(original: Path, file: Path, custom: dict[str, str], options: ReadOptions | None
                  ) -> tuple[dict[str, TopicData], list[str]]:
    """:func:`_query_sqlite_storage` of one file (the custom_data of its copy of the bag metadata into
    ``custom``), its sqlite errors as one sentence."""
    import sqlite3

    try:
        with contextlib.closing(sqlite3.connect(sqlite_uri(file), uri=True)) as db:
            tables = {name for (name,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not {"topics", "messages"} <= tables:
            raise LogError(f"reading {original}: an sqlite3 database but not ROS 2 bag storage (it has no topics and "
                           "messages tables); pass a ROS 2 bag folder or one of its .db3 files")
        topics, notes = _query_sqlite_storage([file], options)
        if "metadata" in tables:  # rosbag2 (iron and later) keeps a copy of metadata.yaml in the database
            with contextlib.closing(sqlite3.connect(sqlite_uri(file), uri=True)) as db:
                row = db.execute("SELECT metadata FROM metadata ORDER BY id DESC LIMIT 1").fetchone()
            if row is not None:
                custom.update(custom_from_serialized(str(row[0])))
        return topics, notes
    except sqlite3.Error as err:
        raise LogError(f"reading {original}: the sqlite3 storage cannot be read ({brief(err)}); it is corrupted or "
                       "not ROS 2 bag storage") from err


@dataclass
class _BagInfo:
    storage: str  # storage_identifier: mcap, sqlite3
    compression_mode: str  # "", "file" or "message"
    compression_format: str
    files: list[Path]
    custom: dict[str, str]


def _bag_info(path: Path) -> _BagInfo | None:
    """What metadata.yaml says (None when it cannot be read: rosbags' reader then says what is wrong)."""
    from ruamel.yaml import YAML

    try:
        info: Any = YAML(typ="safe").load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        mode = str(info.get("compression_mode", "") or "").lower()
        return _BagInfo(str(info.get("storage_identifier", "")), "" if mode == "none" else mode,
                        str(info.get("compression_format", "") or "").lower(),
                        [path / Path(str(name)).name for name in info["relative_file_paths"]],
                        {str(k): unescape_custom_data(str(v)) for k, v in (info.get("custom_data") or {}).items()})
    except Exception:
        return None


def _collect_folder(bag: Path, shown: Path, only: list[Path] | None, options: ReadOptions | None) -> Collected:
    """:func:`collect_rosbag2` of a folder whose sqlite3 storage has no pending log beside it (``shown``: the
    folder the user named)."""
    info = _bag_info(bag)
    readers = {"mcap": _scan_mcap_storage, "sqlite3": _query_sqlite_storage}
    if info is not None and info.storage in readers and info.compression_format in ("", "zstd") and info.files \
            and all(f.is_file() for f in info.files) and info.compression_mode in ("", "file", "message"):
        files = info.files if only is None else only
        notes: list[str] = []
        if only is not None and len(info.files) > 1:
            notes.append(f"{only[0].name} is one of the {len(info.files)} storage files of the ROS 2 bag {shown}; only "
                         "it was read (pass the folder to read the whole recording)")
        elif len(files) > 1:
            notes.append(f"split bag: its {len(files)} storage files {', '.join(f.name for f in files)} were read "
                         "as one run")
        try:
            with _local_storage(files) as (storage, _notes):
                topics, storage_notes = readers[info.storage](storage, options)
        except LogError:
            raise  # damage the fast path has judged (e.g. every chunk skipped): not for another reader to ignore
        except Exception:
            pass  # rosbags' reader below reports what is wrong
        else:
            return Collected("ros2bag", topics, info.custom, notes + storage_notes + decompress_messages(topics))
    if only is not None and info is not None and len(info.files) > 1:
        raise LogError(f"reading {only[0]}: this storage file of the ROS 2 bag {shown} cannot be read on its own; "
                       "pass the bag folder")
    return _collect_with_rosbags(bag, shown, options)


def _collect_with_rosbags(bag: Path, shown: Path, options: ReadOptions | None) -> Collected:
    """The whole bag through rosbags' reader (compressed bags, other metadata versions, damaged storage)."""
    from rosbags.rosbag2 import Reader

    try:
        reader = Reader(bag)
        reader.open()
    except Exception as err:
        recovered = _recover_mcap_storage(bag, err, options)
        if recovered is not None:
            return recovered
        raise LogError(f"reading {shown}: the ROS 2 bag cannot be opened (bad metadata.yaml or storage file): "
                       f"{brief(err)}") from err
    notes: list[str] = []
    try:
        with library_errors(shown, "reading messages (a storage file is truncated or corrupted)"):
            by_topic = collect_messages(reader, "cdr", options)
            reader_meta = getattr(getattr(reader, "storage", None), "metadata", None)
            metadata = dict(getattr(reader_meta, "custom", None) or {})
            files = getattr(getattr(reader, "storage", None), "storages", None) or []
            if len(files) > 1:
                notes.append(f"split bag: its {len(files)} storage files were read as one run")
    finally:
        reader.close()
    return Collected("ros2bag", by_topic, {str(k): unescape_custom_data(str(v)) for k, v in metadata.items()}, notes)


@contextlib.contextmanager
def _local_storage(files: Sequence[Path]) -> Iterator[tuple[list[Path], list[str]]]:
    """Each storage file as it can be read in place, and notes: a zstd-compressed file (rosbag2's file
    compression) decompressed, and a database with a pending write-ahead log or journal beside it copied with
    the log applied, both into a temporary directory (never beside the input)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="deftrack-storage-") as tmp:
        out: list[Path] = []
        notes: list[str] = []
        for file in files:
            if is_zstd(file):
                import zstandard

                target = Path(tmp) / (file.name[:-5] if file.name.lower().endswith(".zstd") else file.name)
                with file.open("rb") as source, target.open("wb") as sink:
                    try:
                        zstandard.ZstdDecompressor().copy_stream(source, sink)
                    except zstandard.ZstdError as err:
                        raise LogError(f"reading {file}: its zstd compression is damaged ({brief(err)}); "
                                       "nothing could be decompressed") from err
                out.append(target)
            elif (log := _pending_log(file)) is not None:
                copy = Path(tmp) / file.name
                notes.append(_apply_log(file, log, copy))
                out.append(copy)
            else:
                out.append(file)
        yield out, notes


def sqlite_uri(storage: Path) -> str:
    """URI opening an sqlite3 file read-only and ``immutable``: sqlite creates no ``-shm`` / ``-wal`` file beside
    it and takes no lock (a WAL-mode database opened ``mode=ro`` would get both, and fails on a read-only mount).
    Only valid when no write-ahead log or journal is pending (:func:`readable_bag` sees to that)."""
    from urllib.request import pathname2url

    return f"file:{pathname2url(str(Path(storage).absolute()))}?immutable=1"


_SIDECARS = ("-wal", "-journal")  # sqlite's write-ahead log and rollback journal, beside the database


@contextlib.contextmanager
def readable_bag(path: Path) -> Iterator[tuple[Path, list[str]]]:
    """The bag folder to read and the notes on it: ``path`` itself, or, when an sqlite3 file in it has a
    non-empty write-ahead log or rollback journal beside it (the recorder was killed before sqlite merged it),
    a temporary folder where that database is a private copy with the log applied and everything else a
    symbolic link to the original.  The input folder is never written to."""
    import tempfile

    pending = [db for db in sorted(path.iterdir()) if db.is_file() and _pending_log(db) is not None]
    if not pending:
        yield path, []
        return
    notes = []
    with tempfile.TemporaryDirectory(prefix="deftrack-bag-") as tmp:
        staged = Path(tmp)
        for entry in path.iterdir():
            if entry not in pending and not entry.name.endswith(("-shm", *_SIDECARS)):
                (staged / entry.name).symlink_to(entry.absolute())
        for db in pending:
            log = _pending_log(db)
            assert log is not None
            notes.append(_apply_log(db, log, staged / db.name))
        yield staged, notes


def _pending_log(db: Path) -> Path | None:
    """The non-empty ``-wal`` / ``-journal`` file beside an sqlite3 database, if any."""
    for suffix in _SIDECARS:
        log = db.with_name(db.name + suffix)
        if log.is_file() and log.stat().st_size > 0:
            return log
    return None


def _apply_log(db: Path, log: Path, copy: Path) -> str:
    """Copy ``db`` and its ``log`` to ``copy`` (another folder), let sqlite apply the log there; returns the note."""
    import shutil
    import sqlite3

    shutil.copyfile(db, copy)
    shutil.copyfile(log, copy.with_name(copy.name + log.name[len(db.name):]))
    try:
        with contextlib.closing(sqlite3.connect(copy)) as conn:
            # a rollback journal is rolled back on first read; DELETE mode merges a write-ahead log and drops it
            conn.execute("PRAGMA journal_mode=DELETE").fetchone()
    except sqlite3.Error as err:
        raise LogError(f"reading {db}: its {log.name} ({log.stat().st_size} bytes, left by a recorder that did not "
                       f"close the database) cannot be applied: {brief(err)}") from err
    what = "write-ahead log" if log.name.endswith("-wal") else "rollback journal"
    return (f"{db.name}: its {what} {log.name} ({log.stat().st_size} bytes) was still pending (the recorder did not "
            "close the database); it was applied to a private copy in the temporary directory, the files beside the "
            "input were left untouched")


def _storage_files(path: Path, identifier: str = "mcap") -> tuple[list[Path], dict[str, str]] | None:
    """Storage files and custom_data of an uncompressed bag with that storage (mcap, sqlite3), else None."""
    from ruamel.yaml import YAML

    try:
        info: Any = YAML(typ="safe").load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        if info.get("storage_identifier") != identifier or str(info.get("compression_mode", "") or "").lower() not in (
                "", "none"):
            return None
        files = [path / Path(str(name)).name for name in info["relative_file_paths"]]
        custom = {str(k): unescape_custom_data(str(v)) for k, v in (info.get("custom_data") or {}).items()}
    except Exception:
        return None
    if not files or not all(f.is_file() for f in files):
        return None
    return files, custom


def _scan_mcap_storage(files: list[Path], options: ReadOptions | None = None
                       ) -> tuple[dict[str, TopicData], list[str]]:
    """Fast path: walk each mcap storage file with deftrack's scanner (as the MCAP reader does)."""
    from deftrack_cli.io.mcap_reader import collect_scan

    found: list[tuple[str, dict[str, TopicData]]] = []
    notes: list[str] = []
    for storage in files:
        topics, _meta, _profile, lost = collect_scan(storage, options)
        notes.extend(f"{storage.name}: {note}" for note in lost)
        found.append((str(storage), topics))
    return merge_topics(found), notes


def _query_sqlite_storage(files: list[Path], options: ReadOptions | None = None, batch: int = 200_000
                          ) -> tuple[dict[str, TopicData], list[str]]:
    """Fast path for sqlite3 storage: the messages in id (recording) order, read in batches in one pass over the
    table (:func:`_sqlite_batches`, else per topic row by row); the blobs of the topics deftrack converts go into
    :class:`~deftrack_cli.io.fast.batches.Packed` buffers, the other topics keep their timestamps only."""
    import sqlite3

    by_topic: dict[str, TopicData] = {}
    notes: list[str] = []
    for storage in files:
        with contextlib.closing(sqlite3.connect(sqlite_uri(storage), uri=True)) as db:
            topics: dict[int, TopicData] = {}
            definitions = _sqlite_definitions(db)
            for tid, name, msg_type in db.execute("SELECT id, name, type FROM topics ORDER BY id").fetchall():
                data = by_topic.get(name)
                if data is None:
                    text, fmt = definitions.get(str(msg_type), ("", ""))
                    data = by_topic[name] = new_topic(name, msg_type, "cdr", options, text, fmt)
                topics[int(tid)] = data
            parts = _sqlite_batches(db, topics, batch, storage)
            if parts is None:
                parts = _sqlite_rows(db, topics, batch)
            for tid, (logs, pieces) in parts.items():
                topics[tid].log_ns = concat_log(topics[tid].log_ns, logs)
                topics[tid].pieces.extend(pieces)
    return by_topic, notes


def _sqlite_definitions(db: Any) -> dict[str, tuple[str, str]]:
    """Message definitions of a storage file (rosbag2 Iron and later): type -> (text, ros2msg or ros2idl)."""
    import sqlite3

    try:
        rows = db.execute("SELECT topic_type, encoding, encoded_message_definition FROM message_definitions").fetchall()
    except sqlite3.Error:  # older bags have no such table
        return {}
    return {str(msg_type): (str(text or ""), str(encoding or "")) for msg_type, encoding, text in rows}


_Parts = dict[int, tuple[list[Any], list[Any]]]  # topic id -> log time batches, Packed batches


def _sqlite_batches(db: Any, topics: dict[int, TopicData], batch: int, storage: Path | None = None) -> _Parts | None:
    """All messages in id ranges of ``batch`` rows, each range ONE result row (``group_concat`` of the ids,
    topic ids, timestamps and blob lengths as text, and of the blobs of the topics deftrack converts as one
    blob): no Python object per message, as fetching rows would make.  With ``storage``, two threads with
    a connection each read alternate ranges (sqlite and the payload copy release the GIL).  None when a
    range does not check out (ids not ascending, blob bytes not adding up, e.g. a UTF-16 database or TEXT
    payloads): the caller reads row by row instead."""
    import sqlite3
    import threading
    from concurrent.futures import ThreadPoolExecutor

    lo, hi = db.execute("SELECT min(id), max(id) FROM messages").fetchone()
    parts: _Parts = {tid: ([], []) for tid in topics}
    if lo is None:
        return parts
    length, blob = "length(data)", "data"
    if not all(t.supported for t in topics.values()):  # e.g. camera images: their blobs are not even copied
        wanted = ",".join(str(int(tid)) for tid, t in topics.items() if t.supported) or "NULL"
        length = f"CASE WHEN topic_id IN ({wanted}) THEN length(data) ELSE 0 END"
        blob = f"CASE WHEN topic_id IN ({wanted}) THEN data ELSE X'' END"
    query = (f"SELECT count(*), group_concat(id), group_concat(topic_id), group_concat(timestamp), "
             f"group_concat({length}), CAST(group_concat({blob}, '') AS BLOB) FROM "
             f"(SELECT id, topic_id, timestamp, data FROM messages WHERE id >= ? AND id < ? ORDER BY id)")
    if (int(hi) - int(lo)) // batch > 100_000:
        return None  # ids far apart (not a recorder's 1..N): the row by row path
    ranges = [(a, min(a + batch, int(hi) + 1)) for a in range(int(lo), int(hi) + 1, batch)]
    local = threading.local()
    opened: list[Any] = []

    def one(bounds: tuple[int, int]) -> list[tuple[int, Any, Any]] | None:
        conn = getattr(local, "db", None)
        if conn is None:
            conn = local.db = db if storage is None else sqlite3.connect(sqlite_uri(storage), uri=True,
                                                                          check_same_thread=False)
            if conn is not db:
                opened.append(conn)
        return _sqlite_range(conn.execute(query, bounds).fetchone(), bounds, topics)

    try:
        if storage is None or len(ranges) < 2:
            results = [one(r) for r in ranges]
        else:
            with ThreadPoolExecutor(max_workers=2) as pool:
                results = list(pool.map(one, ranges))
    finally:
        for conn in opened:
            with contextlib.suppress(Exception):
                conn.close()
    for result in results:
        if result is None:
            return None
        for tid, stamps, piece in result:
            parts[tid][0].append(stamps)
            if piece is not None:
                parts[tid][1].append(piece)
    return parts


def _sqlite_range(row: Any, bounds: tuple[int, int], topics: dict[int, TopicData]) -> list[tuple[int, Any, Any]] | None:
    """One range's result row -> (topic id, timestamps, Packed or None) per topic, or None if it does not check
    out."""
    import numpy as np

    from deftrack_cli.io.fast.batches import Packed

    count, ids_txt, tids_txt, stamps_txt, sizes_txt, blob = row
    if not count:
        return []
    if not isinstance(blob, bytes):
        return None
    ids, tids, stamps, sizes = (np.fromstring(txt or "", dtype=np.int64, sep=",")  # text mode: C parsing
                                for txt in (ids_txt, tids_txt, stamps_txt, sizes_txt))
    if not all(len(a) == count for a in (ids, tids, stamps, sizes)) or (count > 1 and (np.diff(ids) <= 0).any()) \
            or int(ids[0]) < bounds[0] or int(ids[-1]) >= bounds[1] or int(sizes.min()) < 0 \
            or int(sizes.sum()) != len(blob):
        return None
    data = np.frombuffer(blob, np.uint8)
    begins = np.cumsum(sizes) - sizes
    out = []
    for tid in np.unique(tids).tolist():
        topic = topics.get(tid)
        if topic is None:
            continue  # a message of no topic: ignored, as the per-topic queries do
        sel = tids == tid
        out.append((tid, stamps[sel], Packed.gather(data, begins[sel], sizes[sel]) if topic.supported else None))
    return out


def _sqlite_rows(db: Any, topics: dict[int, TopicData], batch: int) -> _Parts:
    """Per topic, its rows in id order, one Python sqlite3 row per message (the slow path)."""
    import numpy as np

    from deftrack_cli.io.fast.batches import Packed

    parts: _Parts = {}
    for tid, data in topics.items():
        logs: list[Any] = []
        pieces: list[Any] = []
        parts[tid] = (logs, pieces)
        if not data.supported:
            stamps = db.execute("SELECT timestamp FROM messages WHERE topic_id = ? ORDER BY id", (tid,)).fetchall()
            logs.append(np.array(stamps, np.int64).reshape(-1))
            continue
        cursor = db.execute("SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY id", (tid,))
        while rows := cursor.fetchmany(batch):
            log_ns, blobs = zip(*rows, strict=True)
            logs.append(np.array(log_ns, np.int64))
            pieces.append(Packed.from_bytes(blobs))
    return parts


def _recover_mcap_storage(path: Path, err: Exception, options: ReadOptions | None) -> Collected | None:
    """A bag with damaged mcap storage: read each file with the mcap package and keep what is readable."""
    from deftrack_cli.io.mcap_reader import collect_sequential
    storage = _storage_files(path)
    if storage is None:
        return None
    files, custom = storage
    found: list[tuple[str, dict[str, TopicData]]] = []
    notes = [f"the ROS 2 bag could not be opened normally ({brief(err)}); its mcap storage was read sequentially"]
    for file in files:
        topics, _meta, _profile, lost = collect_sequential(file, file.stat().st_size, options)
        notes.extend(f"{file.name}: {note}" for note in lost)
        found.append((str(file), topics))
    return Collected("ros2bag", merge_topics(found), custom, notes)
