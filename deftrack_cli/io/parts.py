"""A log in one or several parts: split bags, a folder of splits, storage files read without their bag.

``read_log(paths)`` is what :func:`deftrack_cli.io.read_run` does for MCAP and ROS logs: every part is
*collected* by its format's reader (topics with raw messages, metadata, notes: :class:`Collected`),
the parts' topics are merged, and one canonical :class:`~deftrack_cli.model.Run` is built from them, so
roles, clean-up and the time source are decided once over the whole recording.

What a path can be:

* an MCAP file, a ROS 1 bag, a ROS 2 bag folder (with metadata.yaml);
* a storage file of a ROS 2 bag (``.db3``, ``.mcap``, either as ``.zstd``): with the bag's metadata.yaml
  beside it that file alone is read under the bag's settings (compression, custom_data); without one it
  is read on its own (the types come from the storage itself) and a note says so;
* a folder without metadata.yaml (a ROS 2 recording that was killed, a folder of ROS 1 splits): its
  storage files / bags, in natural name order, are the parts.

Several parts are one recording only if they do not hold the same topic over the same time: two files
that do are refused (the same recording twice, or two different runs), and a note lists the parts with
their time spans.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from deftrack_cli.errors import LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_collect import Collected, merge_topics
from deftrack_cli.io.ros_messages import TopicData
from deftrack_cli.io.sniff import (
    SQLITE_MAGIC,
    STORAGE_SUFFIXES,
    folder_parts,
    has_suffix,
    head_of,
    is_zstd,
    sniff_format,
)
from deftrack_cli.model import Run


def bag_listing(storage: Path) -> Path | None:
    """The ROS 2 bag folder whose metadata.yaml lists ``storage`` among its files, else None."""
    meta = storage.parent / "metadata.yaml"
    if not meta.is_file():
        return None
    from ruamel.yaml import YAML  # (only now: most logs have no metadata.yaml beside them)

    try:
        info = YAML(typ="safe").load(meta.read_text())["rosbag2_bagfile_information"]
        names = [Path(str(name)).name for name in info["relative_file_paths"]]
    except Exception:
        return None
    return storage.parent if storage.name in names else None


def expand(paths: Sequence[Path]) -> tuple[list[Path], set[Path], list[str]]:
    """The parts the paths name (a folder without metadata.yaml gives its files), which of them are ROS 2
    storage files of a folder without metadata.yaml, and notes on them.

    Raises
    ------
    LogError
        A path does not exist, or the same file is given twice.
    """
    parts: list[Path] = []
    storage: set[Path] = set()
    notes: list[str] = []
    for path in paths:
        if not path.exists():
            raise LogError(f"{path}: no such file or directory; check the path")
        if path.is_dir() and not (path / "metadata.yaml").is_file():
            found, is_storage, note = folder_parts(path)
            parts.extend(found)
            notes.append(note)
            if is_storage:
                storage.update(found)
        else:
            parts.append(path)
    seen: dict[Path, Path] = {}
    for part in parts:
        key = part.resolve()
        if key in seen:
            raise LogError(f"{part}: given twice (also as {seen[key]}); pass each part of the recording once")
        seen[key] = part
    return parts, storage, notes


def collect_part(path: Path, options: ReadOptions | None = None, *, storage: bool = False) -> Collected:
    """Collect one MCAP / ROS part with its format's reader (see the module docstring for what it can be);
    ``options`` say which topics' messages are collected (the supported types and the topics named with fields).

    ``storage``: a ROS 2 storage file of a folder without metadata.yaml (the folder's note says so, once for
    all its files): an ``.mcap`` file too is read as ROS 2 storage.

    Raises
    ------
    LogError
        Not an MCAP / ROS log, or damaged beyond reading.
    """
    if path.is_dir():
        from deftrack_cli.io.rosbag2_reader import collect_rosbag2

        return collect_rosbag2(path, options)
    head = head_of(path)
    storage_bag = bag_listing(path) if has_suffix(path, STORAGE_SUFFIXES) or head.startswith(SQLITE_MAGIC) else None
    if storage_bag is not None:
        from deftrack_cli.io.rosbag2_reader import collect_rosbag2

        return collect_rosbag2(storage_bag, options, only=[path])
    if storage or head.startswith(SQLITE_MAGIC) or is_zstd(path):
        from deftrack_cli.io.rosbag2_reader import collect_storage_alone

        return collect_storage_alone([path], options, note=not storage)
    fmt = sniff_format(path)
    if fmt == "mcap":
        from deftrack_cli.io.mcap_reader import collect_mcap

        return collect_mcap(path, options)
    if fmt == "ros1bag":
        from deftrack_cli.io.rosbag1_reader import collect_rosbag1

        return collect_rosbag1(path, options)
    raise LogError(f"{path}: a {fmt} file cannot be a part of a split recording; pass it alone")


def read_log(paths: Sequence[Path], options: ReadOptions) -> Run:
    """Read MCAP / ROS parts as one run (one part: as itself; a folder of splits: its files).

    Raises
    ------
    LogError
        A part cannot be read, or two parts hold the same topic over the same time.
    """
    parts, storage, notes = expand(paths)
    source = str(paths[0]) if len(paths) == 1 else ", ".join(str(p) for p in paths)
    if len(parts) == 1:
        collected = collect_part(parts[0], options, storage=parts[0] in storage)
        collected.notes[:0] = notes
        return collected.build(source, options)
    collected_parts = [(part, collect_part(part, options, storage=part in storage)) for part in parts]
    merged = merge_parts(collected_parts)
    merged.notes[:0] = notes
    return merged.build(source, options)


def merge_parts(parts: Sequence[tuple[Path, Collected]]) -> Collected:
    """One :class:`Collected` of several parts: topics merged in time order, the first part's metadata (later
    parts add keys), each part's notes prefixed with its name, and a note listing the parts.

    Raises
    ------
    LogError
        Two parts hold the same topic over the same time span, or one topic with two types.
    """
    spans = [(path, _span(c.topics)) for path, c in parts]
    order = sorted(range(len(parts)), key=lambda i: (spans[i][1][0], i))
    _check_overlap([parts[i] for i in order])
    fmt = "+".join(dict.fromkeys(c.fmt for _, c in parts))
    merged = Collected(fmt, {})
    shared = set.intersection(*(set(c.notes) for _, c in parts))
    merged.notes.append(_parts_note([spans[i] for i in order]))
    merged.notes.extend(n for n in parts[0][1].notes if n in shared)
    differing: list[str] = []
    for i in order:
        path, part = parts[i]
        merged.notes.extend(f"{path.name}: {n}" for n in part.notes if n not in shared)
        for key, value in part.metadata.items():
            if key not in merged.metadata:
                merged.metadata[key] = value
            elif merged.metadata[key] != value:
                differing.append(key)
    merged.topics = merge_topics([(str(parts[i][0]), parts[i][1].topics) for i in order])
    if differing:
        merged.notes.append(f"metadata {', '.join(sorted(set(differing)))} differ between the parts; the values of the "
                            "earliest part were used")
    return merged


def _span(topics: dict[str, TopicData]) -> tuple[int, int]:
    """(first, last) log time over the topics (0, -1 when there are no messages)."""
    firsts = [int(np.min(np.asarray(t.log_ns))) for t in topics.values() if len(t.log_ns)]
    lasts = [int(np.max(np.asarray(t.log_ns))) for t in topics.values() if len(t.log_ns)]
    return (min(firsts), max(lasts)) if firsts else (0, -1)


def _check_overlap(parts: Sequence[tuple[Path, Collected]]) -> None:
    """Refuse two parts that hold the same topic over the same log times (parts in start order).  A few
    messages across a boundary are tolerated (a recorder's callbacks may stamp slightly out of order)."""
    seen: dict[str, tuple[Path, int, int]] = {}  # topic -> latest part, first and last log time so far
    for path, part in parts:
        for name, data in part.topics.items():
            if not len(data.log_ns):
                continue
            log = np.asarray(data.log_ns)
            first, last = int(log.min()), int(log.max())
            if name not in seen:
                seen[name] = (path, first, last)
                continue
            other, a, b = seen[name]
            if int(np.count_nonzero(log < b)) > max(10, len(log) // 100):
                overlap_s = (min(last, b) - max(first, a)) / 1e9
                raise LogError(f"{other.name} and {path.name} both hold {name} over the same {overlap_s:.3f} s, so "
                               "they are not consecutive parts of one recording (the same file twice, or two runs); "
                               "pass the parts of one recording")
            seen[name] = (path, min(a, first), max(b, last))


def _parts_note(spans: Sequence[tuple[Path, tuple[int, int]]]) -> str:
    """'read as one log from N parts, in time order: a (0.000-10.000 s), b (...)' plus the gaps between them."""
    t0 = min((first for _, (first, last) in spans if last >= first), default=0)
    listed = []
    gaps = []
    previous_end: int | None = None
    for path, (first, last) in spans:
        if last < first:
            listed.append(f"{path.name} (no messages)")
            continue
        listed.append(f"{path.name} ({(first - t0) / 1e9:.3f}-{(last - t0) / 1e9:.3f} s)")
        if previous_end is not None and first - previous_end > 1_000_000_000:
            gaps.append(f"{(first - previous_end) / 1e9:.1f} s before {path.name}")
        previous_end = last if previous_end is None else max(previous_end, last)
    note = f"read as one log from {len(spans)} parts, in time order: {', '.join(listed)}"
    if gaps:
        note += f"; the log has gaps between them ({', '.join(gaps)})"
    return note
