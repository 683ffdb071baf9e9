"""Helpers shared by the ROS-side readers: per-topic collection and error wrapping."""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.errors import DeftrackError, LogError, OutputError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.fast.batches import Packed
from deftrack_cli.io.ros_messages import TopicData, new_topic
from deftrack_cli.model import IntArray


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
