"""What a path holds: the format from a file's first bytes (not its extension), the parts of a folder.

MCAP and ROS 1 bags start with their magic; a ROS 2 bag is a folder with metadata.yaml or its storage
files (sqlite3, MCAP, either zstd-compressed); anything that decodes as text is tried as CSV.  A
folder without metadata.yaml is the parts of one recording (ROS 1 splits, MCAP files, or the storage
files of a ROS 2 bag that was not closed).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from deftrack_cli.errors import LogError

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"  # rosbag2's file and message compression
STORAGE_SUFFIXES = (".db3", ".mcap", ".db3.zstd", ".mcap.zstd")  # what rosbag2 writes
PART_SUFFIXES = (".bag", *STORAGE_SUFFIXES)  # the files of a folder of splits


def sniff_format(path: Path) -> str:
    """Return the format of ``path`` from its content (a folder without metadata.yaml: that of its parts).

    Raises
    ------
    LogError
        The path does not exist, is empty, or is not a format deftrack reads.
    """
    if not path.exists():
        raise LogError(f"{path}: no such file or directory; check the path")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "ros2bag"
        parts, storage, _note = folder_parts(path)
        return "ros2bag" if storage else sniff_format(parts[0])
    head = head_of(path)
    if not head:
        raise LogError(f"{path}: the file is empty (0 bytes), so the recording holds no data; pass another log")
    compressed = is_zstd(path)
    if head.startswith(MCAP_MAGIC):
        return "ros2bag" if compressed else "mcap"
    if head.startswith(ROS1_MAGIC) and not compressed:
        return "ros1bag"
    if head.startswith(b"#ROSBAG") and not compressed:
        raise LogError(f"{path}: ROS bag version {head[8:11].decode(errors='replace')} is not supported "
                       "(only v2.0); convert it to v2.0 with the ROS 1 rosbag tools first")
    if head.startswith(SQLITE_MAGIC):
        return "ros2bag"
    if compressed:
        raise LogError(f"{path}: a zstd-compressed file that holds neither ROS 2 bag storage (sqlite3, MCAP) nor "
                       f"an MCAP file; decompress it first (zstd -d {path.name}) and pass the result")
    if _looks_like_text(head):
        return "csv"
    raise LogError(f"{path}: unknown log format (not MCAP, ROS 1 bag, ROS 2 bag or CSV); pass one of those")


def is_zstd(path: Path) -> bool:
    """Whether the file is zstd-compressed (its first bytes are a zstd frame's magic number)."""
    with path.open("rb") as handle:
        return handle.read(4) == ZSTD_MAGIC


def head_of(path: Path, size: int = 64) -> bytes:
    """The first bytes of ``path``; of its decompressed content when it is a zstd file."""
    with path.open("rb") as handle:
        head = handle.read(size)
        if not head.startswith(ZSTD_MAGIC):
            return head
        import zstandard

        handle.seek(0)
        try:
            return bytes(zstandard.ZstdDecompressor().stream_reader(handle).read(size))
        except zstandard.ZstdError:
            return head


def _looks_like_text(head: bytes) -> bool:
    try:
        head.decode("utf-8")
    except UnicodeDecodeError:
        try:
            head[:-4].decode("utf-8")  # a multi-byte character cut at the end of the window
        except UnicodeDecodeError:
            return False
    return b"\x00" not in head


def natural_key(path: Path) -> tuple[object, ...]:
    """Sort key that puts ``a_2.bag`` before ``a_10.bag``."""
    return tuple(int(piece) if piece.isdigit() else piece for piece in re.split(r"(\d+)", path.name))


def has_suffix(path: Path, suffixes: Sequence[str]) -> bool:
    return path.name.lower().endswith(tuple(suffixes))


def folder_parts(folder: Path) -> tuple[list[Path], bool, str]:
    """The parts of a folder without metadata.yaml, whether they are ROS 2 storage files (a ``.db3`` or
    ``.zstd`` among them: a bag without its metadata.yaml) and a note on where they came from.

    Raises
    ------
    LogError
        The folder holds no logs, only text tables, or ROS 1 bags beside other logs.
    """
    files = sorted((f for f in folder.iterdir() if f.is_file() and has_suffix(f, PART_SUFFIXES)), key=natural_key)
    bags = [f for f in files if has_suffix(f, (".bag",))]
    others = [f for f in files if f not in bags]
    if bags and others:
        raise LogError(f"{folder}: holds ROS 1 bags ({len(bags)}) and other logs ({len(others)}), not the parts of "
                       "one recording; pass the files of one recording (deftrack batch reads each log as its own run)")
    if not files:
        tables = [f.name for f in folder.iterdir() if has_suffix(f, (".csv", ".tsv", ".txt"))]
        if tables:
            raise LogError(f"{folder}: a folder of {len(tables)} text tables, not one recording; pass one file "
                           "(deftrack batch reads each as its own run)")
        raise LogError(f"{folder}: is a directory without metadata.yaml and without log files (*.bag, *.mcap, *.db3), "
                       "so not a ROS 2 bag; pass a log file or a ROS 2 bag folder")
    names = ", ".join(f.name for f in files)
    plural = len(files) > 1
    storage = any(not has_suffix(f, (".bag", ".mcap")) for f in files)
    if storage:
        return files, True, (f"{folder} has no metadata.yaml (a ROS 2 recording that was not closed, or a copied "
                             f"folder): its storage file{'s' if plural else ''} {names} {'were' if plural else 'was'} "
                             "read directly, with the topics and types they hold")
    kind = "ROS 1 bag" if bags else "MCAP file"
    return files, False, (f"{folder} is not a ROS 2 bag (no metadata.yaml): its {kind}{'s' if plural else ''} "
                          f"{names} {'were' if plural else 'was'} read")
