"""MCAP reader: ROS 2 CDR channels, ROS 1 channels and JSON channels (jsonschema or no schema).

The file is read sequentially with the ``mcap`` package's record stream (chunks decompressed, no
per-message decoding by the library); supported types are then decoded column-wise by
:mod:`deftrack_cli.io.ros_codec`.  Reading sequentially also recovers the readable part of a
truncated file: everything up to the first broken record is kept and a note says how much of the
file was lost.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from deftrack_cli.errors import LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_collect import library_errors, time_ordered
from deftrack_cli.io.ros_messages import METADATA_RECORD, TopicData, build_run, normalise_type
from deftrack_cli.model import Run

_ENCODINGS = {"cdr": "cdr", "ros1": "ros1", "json": "json"}


def read_mcap(path: Path, options: ReadOptions) -> Run:
    """Read an MCAP file into a :class:`Run`.

    Raises
    ------
    LogError
        Empty, not MCAP, or so damaged that no message can be read.
    """
    path = Path(path)
    notes: list[str] = []
    with library_errors(path, "opening the MCAP file"):
        size = path.stat().st_size
    if size == 0:
        raise LogError(f"reading {path}: the file is empty")
    topics, metadata, profile, lost = _collect(path, size)
    if lost:
        notes.append(lost)
    if profile:
        notes.append(f"MCAP profile {profile!r}")
    if not topics and lost:
        raise LogError(f"reading {path}: the MCAP file is truncated or corrupted before its first message "
                       f"({lost.split(': ', 1)[-1]})")
    with library_errors(path, "decoding messages"):
        return build_run(str(path), "mcap", time_ordered(list(topics.values())), options, metadata, notes)


def _collect(path: Path, size: int) -> tuple[dict[str, TopicData], dict[str, str], str, str]:
    from mcap.records import Channel, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Any] = {}
    channels: dict[int, TopicData] = {}
    by_topic: dict[str, TopicData] = {}
    decode_json: dict[int, bool] = {}
    metadata: dict[str, str] = {}
    profile = ""
    lost = ""
    with path.open("rb") as handle:
        reader = StreamReader(handle, skip_magic=False)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    data = channels.get(record.channel_id)
                    if data is None:
                        continue
                    data.log_ns.append(record.log_time)
                    if decode_json[record.channel_id]:
                        data.raws.append(json.loads(record.data))
                    elif data.supported:
                        data.raws.append(record.data)
                elif isinstance(record, Channel):
                    _add_channel(record, schemas, channels, by_topic, decode_json)
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Metadata):
                    _add_metadata(record.name, record.metadata, metadata)
                elif isinstance(record, Header):
                    profile = record.profile
        except Exception as err:  # truncated or corrupted: keep what was read
            read_bytes = handle.tell()
            n = sum(len(t.log_ns) for t in by_topic.values())
            if n == 0 and not by_topic:
                raise LogError(f"reading {path}: not a readable MCAP file ({_brief(err)})") from err
            lost = (f"the MCAP file is truncated or corrupted ({_brief(err)}): {n} messages read from the first "
                    f"{read_bytes} of {size} bytes, the rest is lost")
    return by_topic, metadata, profile, lost


def _brief(err: Exception) -> str:
    return (str(err).strip().rstrip(".") or type(err).__name__).splitlines()[0][:200]


def _add_channel(record: Any, schemas: dict[int, Any], channels: dict[int, TopicData],
                 by_topic: dict[str, TopicData], decode_json: dict[int, bool]) -> None:
    schema = schemas.get(record.schema_id)
    name = normalise_type(schema.name) if schema is not None and schema.name else "(no schema)"
    encoding = _ENCODINGS.get(record.message_encoding, "")
    data = by_topic.get(record.topic)
    if data is None:
        data = TopicData(record.topic, name if encoding else f"{name} [{record.message_encoding}]",
                         encoding=encoding or "other")
        by_topic[record.topic] = data
    channels[record.id] = data
    decode_json[record.id] = encoding == "json" and data.supported


def _add_metadata(name: str, values: dict[str, str], out: dict[str, str]) -> None:
    """Record ``deftrack`` -> its keys as they are; other records -> ``<record>.<key>``."""
    for key, value in values.items():
        out[key if name == METADATA_RECORD else f"{name}.{key}"] = str(value)
