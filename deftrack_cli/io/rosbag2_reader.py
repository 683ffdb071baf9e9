"""ROS 2 bag folder reader (metadata.yaml; sqlite3 or mcap storage; split bags read as one run)."""

from __future__ import annotations

from pathlib import Path

from deftrack_cli.errors import LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_collect import decoding, library_errors, time_ordered
from deftrack_cli.io.ros_messages import TopicData, build_run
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
    with library_errors(path, "the ROS 2 bag cannot be opened (bad metadata.yaml or storage file)"):
        reader = Reader(path)
        reader.open()
    notes: list[str] = []
    try:
        with library_errors(path, "reading messages (a storage file is truncated or corrupted)"):
            by_conn: dict[int, TopicData] = {}
            by_topic: dict[str, TopicData] = {}
            for conn in reader.connections:
                data = by_topic.get(conn.topic)
                if data is None:
                    data = by_topic[conn.topic] = TopicData(conn.topic, conn.msgtype, encoding="cdr")
                by_conn[conn.id] = data
            supported = {cid: d.supported for cid, d in by_conn.items()}
            for conn, t_ns, raw in reader.messages():
                data = by_conn[conn.id]
                data.log_ns.append(t_ns)
                if supported[conn.id]:
                    data.raws.append(raw)
            custom = getattr(getattr(reader, "storage", None), "metadata", None)
            metadata = dict(getattr(custom, "custom", None) or {})
            files = getattr(getattr(reader, "storage", None), "files", None) or []
            if len(files) > 1:
                notes.append(f"split bag: {len(files)} storage files read as one run")
    finally:
        reader.close()
    with decoding(path):
        return build_run(str(path), "ros2bag", time_ordered(list(by_topic.values())), options,
                         {str(k): str(v) for k, v in metadata.items()}, notes)
