"""ROS 2 bag folder reader (metadata.yaml; sqlite3 or mcap storage; split bags read as one run)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from deftrack_cli.errors import LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_collect import brief, decoding, library_errors, time_ordered
from deftrack_cli.io.ros_messages import TopicData, build_run, normalise_type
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
            files = getattr(getattr(reader, "storage", None), "storages", None) or []
            if len(files) > 1:
                notes.append(f"split bag: {len(files)} storage files read as one run")
    finally:
        reader.close()
    with decoding(path):
        return build_run(str(path), "ros2bag", time_ordered(list(by_topic.values())), options,
                         {str(k): str(v) for k, v in metadata.items()}, notes)


def _recover_mcap_storage(path: Path, options: ReadOptions, err: Exception) -> Run | None:
    """A bag with damaged mcap storage: read each file sequentially and keep what is readable."""
    from ruamel.yaml import YAML

    from deftrack_cli.io.mcap_reader import collect_sequential

    try:
        info: Any = YAML(typ="safe").load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        if info.get("storage_identifier") != "mcap" or info.get("compression_mode", "") not in ("", "none", None):
            return None
        files = [path / Path(str(name)).name for name in info["relative_file_paths"]]
        custom = {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}
    except Exception:
        return None
    if not files or not all(f.is_file() for f in files):
        return None
    by_topic: dict[str, TopicData] = {}
    notes = [f"the ROS 2 bag could not be opened normally ({brief(err)}); its mcap storage was read sequentially"]
    for storage in files:
        topics, _meta, _profile, lost = collect_sequential(storage, storage.stat().st_size)
        if lost:
            notes.append(f"{storage.name}: {lost}")
        for name, data in topics.items():
            data.msg_type = normalise_type(data.msg_type)
            if name in by_topic:
                by_topic[name].log_ns.extend(data.log_ns)
                by_topic[name].raws.extend(data.raws)
            else:
                by_topic[name] = data
    with decoding(path):
        return build_run(str(path), "ros2bag", time_ordered(list(by_topic.values())), options, custom, notes)
