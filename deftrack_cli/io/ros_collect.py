"""What the ROS-side readers share: per-topic collection (:class:`Collected`), error wrapping, and
rosbag2's conventions that MCAP files carry too (message compression, custom_data in the storage)."""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.errors import DeftrackError, LogError, OutputError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.fast.batches import Packed
from deftrack_cli.io.ros_messages import TopicData, build_run, new_topic, normalise_type, unescape_custom_data
from deftrack_cli.io.sniff import ZSTD_MAGIC
from deftrack_cli.model import IntArray, Run


@contextlib.contextmanager
def _rewrapped(error: type[DeftrackError], verb: str, path: Path, what: str) -> Iterator[None]:
    try:
        yield
    except (DeftrackError, KeyboardInterrupt, MemoryError):
        raise
    except Exception as err:
        raise error(f"{verb} {path}: {what}: {brief(err)}") from err


def library_errors(path: Path, what: str) -> contextlib.AbstractContextManager[None]:
    """Re-raise any library exception as ``LogError("reading {path}: {what}: {err}")``."""
    return _rewrapped(LogError, "reading", path, what)


def writing_errors(path: Path, what: str) -> contextlib.AbstractContextManager[None]:
    """Re-raise any library exception while writing as ``OutputError("writing {path}: {what}: {err}")``."""
    return _rewrapped(OutputError, "writing", path, what)


def decode_errors() -> tuple[type[BaseException], ...]:
    """Exceptions that mean corrupted message bytes (not bugs) while decoding."""
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    # OverflowError: a corrupted log time beyond int64 ns (year 2262)
    return (struct.error, SerdeError, TypesysError, IndexError, UnicodeDecodeError, OverflowError, json_error())


def json_error() -> Any:
    import json

    return json.JSONDecodeError


@contextlib.contextmanager
def decoding(path: Path) -> Iterator[None]:
    """Corrupted message content -> LogError; anything else (a bug) keeps its traceback."""
    try:
        yield
    except decode_errors() as err:
        raise LogError(f"reading {path}: a message cannot be decoded (corrupted data?): {brief(err)}") from err


def brief(err: BaseException) -> str:
    """First line of an exception's message, without a trailing period."""
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return text.rstrip(".")[:200]


def concat_log(log_ns: Any, parts: Sequence[Any]) -> IntArray:
    """Log times collected so far (list or array) followed by more (n,) int64 batches."""
    arrays = [np.asarray(log_ns, np.int64)] if len(log_ns) else []
    arrays += [np.asarray(p, np.int64) for p in parts]
    return np.concatenate(arrays) if arrays else np.zeros(0, np.int64)


def collect_messages(reader: Any, encoding: str, options: ReadOptions | None = None) -> dict[str, TopicData]:
    """Every message of an open rosbags reader, grouped by topic (log times always, raw bytes for the
    types deftrack converts) — the rosbags fallback shared by the ROS 1 and ROS 2 readers."""
    by_conn: dict[int, TopicData] = {}
    by_topic: dict[str, TopicData] = {}
    for conn in reader.connections:
        data = by_topic.get(conn.topic)
        if data is None:
            msgdef = getattr(conn, "msgdef", None)
            text = str(getattr(msgdef, "data", "") or "")
            kind = str(getattr(getattr(msgdef, "format", None), "name", "")).upper()
            fmt = "ros2idl" if kind == "IDL" else ("ros1msg" if encoding == "ros1" else "ros2msg") if text else ""
            data = by_topic[conn.topic] = new_topic(conn.topic, conn.msgtype, encoding, options, text, fmt)
        by_conn[conn.id] = data
    supported = {cid: d.supported for cid, d in by_conn.items()}
    for conn, t_ns, raw in reader.messages():
        data = by_conn[conn.id]
        data.log_ns.append(t_ns)
        if supported[conn.id]:
            data.raws.append(raw)
    return by_topic


def time_ordered(topics: list[TopicData]) -> list[TopicData]:
    """Sort each topic's messages by log time (stable) when the file stored them out of order."""
    for t in topics:
        if len(t.log_ns) > 1:
            log = np.asarray(t.log_ns, np.int64)
            if (np.diff(log) < 0).any():
                order = np.argsort(log, kind="stable")
                t.log_ns = log[order]
                if t.encoding == "json":
                    msgs = t.messages()
                    t.pieces, t.raws = [], [msgs[i] for i in order.tolist()]
                elif t.has_messages:
                    t.pieces, t.raws = [Packed.concat(t.messages()).take(order)], []
    return topics


@dataclass
class Collected:
    """What a reader took from one part, before the run is built: topics, metadata, notes and the format."""

    fmt: str
    topics: dict[str, TopicData]
    metadata: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def build(self, source: str, options: ReadOptions) -> Run:
        """The canonical run of these topics (roles, time source, clean-up, frames)."""
        with decoding(Path(source)):
            return build_run(source, self.fmt, time_ordered(list(self.topics.values())), options, self.metadata,
                             self.notes)


def merge_topics(parts: Sequence[tuple[str, dict[str, TopicData]]]) -> dict[str, TopicData]:
    """The topics of several parts (name, topics) as one: each topic's log times and messages in part order
    (the log times concatenated once, not part by part).

    Raises
    ------
    LogError
        One topic with two message types or encodings.
    """
    into: dict[str, TopicData] = {}
    logs: dict[str, list[object]] = {}
    for part, topics in parts:
        for name, data in topics.items():
            data.msg_type = normalise_type(data.msg_type)
            have = into.get(name)
            if have is None:
                into[name] = data
                logs[name] = [data.log_ns]
                continue
            if (have.msg_type, have.encoding) != (data.msg_type, data.encoding):
                raise LogError(f"{part}: topic {name} is {data.msg_type} ({data.encoding}) here but {have.msg_type} "
                               f"({have.encoding}) in an earlier part, so these are not parts of one recording")
            logs[name].append(data.log_ns)
            if not have.msgdef:  # a part written without the definition: a later part's serves for all
                have.msgdef, have.msgdef_format = data.msgdef, data.msgdef_format
            have.raws.extend(data.raws)
            have.pieces.extend(data.pieces)
    for name, parts_log in logs.items():
        if len(parts_log) > 1:
            into[name].log_ns = concat_log([], parts_log)
    return into


def custom_from_serialized(text: str) -> dict[str, str]:
    """The custom_data of a serialised metadata.yaml (the copy rosbag2 stores in its storage files); {} if none."""
    from ruamel.yaml import YAML

    try:
        doc: Any = YAML(typ="safe").load(text)
        info = doc.get("rosbag2_bagfile_information", doc)
        return {str(k): unescape_custom_data(str(v)) for k, v in (info.get("custom_data") or {}).items()}
    except Exception:
        return {}


def decompress_messages(topics: dict[str, TopicData]) -> list[str]:
    """Decompress, in place, the messages of the topics deftrack decodes that are zstd frames (rosbag2's
    message compression; a CDR message never starts with the zstd magic); returns a note when there were any.

    Raises
    ------
    LogError
        A compressed message does not decompress.
    """
    import zstandard


    done = []
    for data in topics.values():
        if data.encoding != "cdr" or not data.supported or not data.has_messages:
            continue
        batches = data.messages()
        if not any(len(b) and b[0][:4] == ZSTD_MAGIC for b in batches):
            continue
        decompressor = zstandard.ZstdDecompressor()

        def plain(message: bytes, decompressor: Any = decompressor, topic: str = data.topic) -> bytes:
            if message[:4] != ZSTD_MAGIC:
                return message
            try:
                return bytes(decompressor.decompressobj().decompress(message))
            except zstandard.ZstdError as err:
                raise LogError(f"a message on {topic} is zstd-compressed but does not decompress ({brief(err)}); "
                               "the storage is corrupted") from err
        data.pieces = [Packed.from_bytes([plain(m) for m in batch]) for batch in batches]
        data.raws = []
        done.append(data.topic)
    if not done:
        return []
    return [f"the messages of {', '.join(done)} were zstd-compressed one by one (rosbag2 message compression) and "
            "were decompressed"]
