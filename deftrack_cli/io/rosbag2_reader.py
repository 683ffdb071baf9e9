"""ROS 2 bag folder reader (metadata.yaml; sqlite3 or mcap storage; split bags read as one run).

Uncompressed mcap storage is walked by deftrack's MCAP scanner (fastest, and it keeps the
complete chunks of a cut storage file); uncompressed sqlite3 storage is queried directly, one
``group_concat`` result row per batch of messages, over two connections; compressed bags and
anything these cannot read go through rosbags' reader.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from deftrack_cli.errors import LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_collect import brief, collect_messages, concat_log, decoding, library_errors, time_ordered
from deftrack_cli.io.ros_messages import TopicData, build_run, new_topic, normalise_type, unescape_custom_data
from deftrack_cli.model import Run


def read_rosbag2(path: Path, options: ReadOptions) -> Run:
    """Read a ROS 2 bag folder into a :class:`Run`; metadata from ``custom_data`` in metadata.yaml.

    Raises
    ------
    LogError
        No metadata.yaml, unreadable metadata, missing or truncated storage files.
    """
    from rosbags.rosbag2 import Reader

    path = Path(path)
    if not (path / "metadata.yaml").is_file():
        raise LogError(f"reading {path}: a directory without metadata.yaml is not a ROS 2 bag; pass the bag folder")
    # our own column-wise readers per storage plugin; rosbags' reader is the fallback
    for plugin, read_storage in (("mcap", _scan_mcap_storage), ("sqlite3", _query_sqlite_storage)):
        storage = _storage_files(path, plugin)
        if storage is None:
            continue
        files, custom = storage
        try:
            topics, storage_notes = read_storage(files, options)
        except Exception:
            continue  # rosbags' reader below reports what is wrong
        with decoding(path):
            return build_run(str(path), "ros2bag", time_ordered(list(topics.values())), options, custom,
                             storage_notes)
    try:
        reader = Reader(path)
        reader.open()
    except Exception as err:
        recovered = _recover_mcap_storage(path, options, err)
        if recovered is not None:
            return recovered
        raise LogError(f"reading {path}: the ROS 2 bag cannot be opened (bad metadata.yaml or storage file): "
                       f"{brief(err)}") from err
    notes: list[str] = []
    try:
        with library_errors(path, "reading messages (a storage file is truncated or corrupted)"):
            by_topic = collect_messages(reader, "cdr", options)
            reader_meta = getattr(getattr(reader, "storage", None), "metadata", None)
            metadata = dict(getattr(reader_meta, "custom", None) or {})
            files = getattr(getattr(reader, "storage", None), "storages", None) or []
            if len(files) > 1:
                notes.append(f"split bag: {len(files)} storage files read as one run")
    finally:
        reader.close()
    with decoding(path):
        return build_run(str(path), "ros2bag", time_ordered(list(by_topic.values())), options,
                         {str(k): unescape_custom_data(str(v)) for k, v in metadata.items()}, notes)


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

    by_topic: dict[str, TopicData] = {}
    notes = [f"split bag: {len(files)} storage files read as one run"] if len(files) > 1 else []
    for storage in files:
        topics, _meta, _profile, lost = collect_scan(storage, options)
        if lost:
            notes.append(f"{storage.name}: {lost}")
        _merge(by_topic, topics)
    return by_topic, notes


def _query_sqlite_storage(files: list[Path], options: ReadOptions | None = None, batch: int = 200_000
                          ) -> tuple[dict[str, TopicData], list[str]]:
    """Fast path for sqlite3 storage: the messages in id (recording) order, read in batches in one pass over the
    table (:func:`_sqlite_batches`, else per topic row by row); the blobs of the topics deftrack converts go into
    :class:`~deftrack_cli.io.ros_codec.Packed` buffers, the other topics keep their timestamps only."""
    import contextlib
    import sqlite3

    by_topic: dict[str, TopicData] = {}
    notes = [f"split bag: {len(files)} storage files read as one run"] if len(files) > 1 else []
    for storage in files:
        with contextlib.closing(sqlite3.connect(f"file:{storage}?mode=ro", uri=True)) as db:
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
    blob): no Python object per message (3x faster than fetching rows).  With ``storage``, two threads with
    a connection each read alternate ranges (sqlite and the payload copy release the GIL).  None when a
    range does not check out (ids not ascending, blob bytes not adding up, e.g. a UTF-16 database or TEXT
    payloads): the caller reads row by row instead."""
    import contextlib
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
        length = f"CASE WHEN topic_id IN ({wanted}) THEN length(data) ELSE 0 END"  # (costs ~0.4 us a row)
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
            conn = local.db = db if storage is None else sqlite3.connect(f"file:{storage}?mode=ro", uri=True,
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

    from deftrack_cli.io.ros_codec import Packed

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
    """Per topic, its rows in id order (the Python sqlite3 rows, ~2 us each, are the limit here)."""
    import numpy as np

    from deftrack_cli.io.ros_codec import Packed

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


def _merge(by_topic: dict[str, TopicData], topics: dict[str, TopicData]) -> None:
    for name, data in topics.items():
        data.msg_type = normalise_type(data.msg_type)
        if name in by_topic:
            by_topic[name].log_ns = concat_log(by_topic[name].log_ns, [data.log_ns])
            by_topic[name].raws.extend(data.raws)
            by_topic[name].pieces.extend(data.pieces)
        else:
            by_topic[name] = data


def _recover_mcap_storage(path: Path, options: ReadOptions, err: Exception) -> Run | None:
    """A bag with damaged mcap storage: read each file with the mcap package and keep what is readable."""
    from deftrack_cli.io.mcap_reader import collect_sequential

    storage = _storage_files(path)
    if storage is None:
        return None
    files, custom = storage
    by_topic: dict[str, TopicData] = {}
    notes = [f"the ROS 2 bag could not be opened normally ({brief(err)}); its mcap storage was read sequentially"]
    for file in files:
        topics, _meta, _profile, lost = collect_sequential(file, file.stat().st_size, options)
        if lost:
            notes.append(f"{file.name}: {lost}")
        _merge(by_topic, topics)
    with decoding(path):
        return build_run(str(path), "ros2bag", time_ordered(list(by_topic.values())), options, custom, notes)
