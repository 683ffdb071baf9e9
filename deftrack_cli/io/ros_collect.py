"""Helpers shared by the ROS-side readers: per-topic collection and error wrapping."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from deftrack_cli.errors import DeftrackError, LogError
from deftrack_cli.io.ros_messages import TopicData


@contextlib.contextmanager
def library_errors(path: Path, what: str) -> Iterator[None]:
    """Re-raise any library exception as ``LogError("reading {path}: {what}: {err}")``."""
    try:
        yield
    except DeftrackError:
        raise
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as err:
        detail = str(err).strip().rstrip(".") or type(err).__name__
        raise LogError(f"reading {path}: {what}: {detail}") from err


def time_ordered(topics: list[TopicData]) -> list[TopicData]:
    """Sort each topic's messages by log time (stable) when the file stored them out of order."""
    for t in topics:
        if len(t.log_ns) > 1:
            log = np.asarray(t.log_ns, np.int64)
            if (np.diff(log) < 0).any():
                order = np.argsort(log, kind="stable")
                t.log_ns = log[order].tolist()
                if t.raws:
                    t.raws = [t.raws[i] for i in order.tolist()]
    return topics
