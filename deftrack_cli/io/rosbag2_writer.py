"""ROS 2 bag writer (mcap storage, version 9) from a :class:`Run`; metadata in ``custom_data``."""

from __future__ import annotations

from pathlib import Path

from deftrack_cli.io import ros_codec
from deftrack_cli.io.ros_collect import writing_errors
from deftrack_cli.io.ros_messages import encode_run, escape_custom_data, merged_order, output_metadata
from deftrack_cli.model import Run


def write_rosbag2(run: Run, path: Path) -> None:
    """Write a ROS 2 bag folder at ``path`` (which must not exist yet)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    topics = encode_run(run, "cdr")
    store = ros_codec.typestore("cdr")
    with writing_errors(path, "the ROS 2 bag writer failed"):
        writer = Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP)
        for key, value in output_metadata(run).items():
            writer.set_custom_data(key, escape_custom_data(value))
        writer.open()
        try:
            conns = [writer.add_connection(t.topic, t.msg_type, typestore=store) for t in topics]
            raws = [t.messages() for t in topics]  # bytes per message: the writer takes them one at a time
            times = [t.t_ns.tolist() for t in topics]
            for which, index in merged_order(topics):
                writer.write(conns[which], times[which][index], raws[which][index])
        finally:
            writer.close()
