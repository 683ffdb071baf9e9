"""MCAP writer: ROS 2 CDR messages, zstd chunks, standard ``ros2msg`` schemas (Foxglove / PlotJuggler)."""

from __future__ import annotations

from pathlib import Path

from deftrack_cli.io import ros_codec
from deftrack_cli.io.ros_collect import writing_errors
from deftrack_cli.io.ros_messages import METADATA_RECORD, encode_run, merged_order, output_metadata
from deftrack_cli.model import Run


def write_mcap(run: Run, path: Path) -> None:
    """Write the canonical topics of ``run`` to ``path`` (profile ros2, log time = header stamp = t_ns)."""
    from mcap.writer import CompressionType, Writer

    topics = encode_run(run, "cdr")
    store = ros_codec.typestore("cdr")
    with writing_errors(path, "the MCAP writer failed"), Path(path).open("wb") as handle:
        # 1 MiB chunks: a cut file loses at most the chunk being written
        writer = Writer(handle, compression=CompressionType.ZSTD, chunk_size=1024 * 1024)
        writer.start(profile="ros2", library="deftrack")
        schema_ids: dict[str, int] = {}
        channel_ids = []
        for t in topics:
            if t.msg_type not in schema_ids:
                msgdef, _digest = store.generate_msgdef(t.msg_type, ros_version=2)
                schema_ids[t.msg_type] = writer.register_schema(name=t.msg_type, encoding="ros2msg",
                                                                data=msgdef.encode("utf-8"))
            channel_ids.append(writer.register_channel(topic=t.topic, message_encoding="cdr",
                                                       schema_id=schema_ids[t.msg_type]))
        for which, index in merged_order(topics):
            t = topics[which]
            stamp = int(t.t_ns[index])
            writer.add_message(channel_ids[which], log_time=stamp, data=t.raws[index], publish_time=stamp,
                               sequence=index)
        writer.add_metadata(METADATA_RECORD, output_metadata(run))
        writer.finish()  # type: ignore[no-untyped-call]
