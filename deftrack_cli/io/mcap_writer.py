"""MCAP writer: ROS 2 CDR messages, zstd chunks, standard ``ros2msg`` schemas (Foxglove / PlotJuggler)."""

from __future__ import annotations

from pathlib import Path

from deftrack_cli.io.ros_collect import writing_errors
from deftrack_cli.io.ros_messages import METADATA_RECORD, encode_run, output_metadata, ros2_schema
from deftrack_cli.model import Run

CHUNK_SIZE = 1024 * 1024  # 1 MiB chunks: a cut file loses at most the chunk being written


def write_mcap(run: Run, path: Path) -> None:
    """Write the canonical topics of ``run`` to ``path`` (profile ros2, log time = header stamp = t_ns).

    Messages go in log-time order (ties in topic order), sequence = index within the topic; the
    file is the one ``mcap.writer.Writer`` would write message by message, built a chunk at a time
    (:mod:`deftrack_cli.io.fast.chunk_writer`).
    """
    from deftrack_cli.io.fast.chunk_writer import ChannelMessages, write_chunked

    topics = encode_run(run, "cdr")
    schemas: dict[str, bytes] = {}
    channels = []
    for t in topics:
        if t.msg_type not in schemas:
            schemas[t.msg_type] = ros2_schema(t.msg_type)
        channels.append(ChannelMessages(topic=t.topic, message_encoding="cdr", schema_name=t.msg_type,
                                        schema_encoding="ros2msg", schema_data=schemas[t.msg_type],
                                        log_time_ns=t.t_ns, data=t.raws))
    with writing_errors(path, "the MCAP writer failed"), Path(path).open("wb") as handle:
        write_chunked(handle, channels, [(METADATA_RECORD, output_metadata(run))], profile="ros2",
                      library="deftrack", chunk_size=CHUNK_SIZE)
