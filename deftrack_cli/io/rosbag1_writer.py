"""ROS 1 bag writer (uncompressed v2.0 chunks) from a :class:`Run`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from deftrack_cli.io import ros_codec
from deftrack_cli.io.ros_collect import writing_errors
from deftrack_cli.io.ros_messages import (
    METADATA_TOPIC,
    STRING,
    OutTopic,
    encode_run,
    encode_strings,
    merged_order,
    output_metadata,
)
from deftrack_cli.model import Run


def write_rosbag1(run: Run, path: Path) -> None:
    """Write the canonical topics and a ``/deftrack/metadata`` JSON String (at the run's start time)."""
    from rosbags.rosbag1 import Writer

    topics = encode_run(run, "ros1")
    meta = output_metadata(run)
    if meta:
        text = json.dumps(meta, sort_keys=True)
        topics.append(OutTopic(METADATA_TOPIC, STRING, np.array([run.start_ns], np.int64),
                               encode_strings([text], "ros1")))
    store = ros_codec.typestore("ros1")
    with writing_errors(path, "the ROS 1 bag writer failed"):
        writer = Writer(Path(path))
        writer.open()
        try:
            conns = [writer.add_connection(t.topic, t.msg_type, typestore=store) for t in topics]
            raws = [t.messages() for t in topics]  # bytes per message: the writer takes them one at a time
            times = [t.t_ns.tolist() for t in topics]
            for which, index in merged_order(topics):
                writer.write(conns[which], times[which][index], raws[which][index])
        finally:
            writer.close()
