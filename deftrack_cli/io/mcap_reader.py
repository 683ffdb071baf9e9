"""MCAP reader: ROS 2 CDR channels, ROS 1 channels and JSON channels (jsonschema or no schema).

The file is walked by :mod:`deftrack_cli.io.ros_mcap_scan`, which takes chunks apart in compiled
passes in worker threads (no object per message; ``benchmarks/bench_ingest.py`` measures it
against rosbags' ``AnyReader`` + ``deserialize``).  It keeps the complete chunks of a truncated file and a note
says how much was lost.  Files the scanner cannot walk are read with the ``mcap`` package's
record stream, whose error message then names the problem.

Supported types are decoded column-wise by :mod:`deftrack_cli.io.ros_codec`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from deftrack_cli.errors import LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_collect import concat_log, decoding, library_errors, time_ordered
from deftrack_cli.io.ros_messages import METADATA_RECORD, TopicData, build_run, collects, new_topic, normalise_type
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
    try:
        topics, metadata, profile, lost = collect_scan(path, options)
    except Exception:  # the scanner cannot walk it: the mcap package's reader says what is wrong
        topics, metadata, profile, lost = collect_sequential(path, size, options)
    if lost:
        notes.append(lost)
    if profile:
        notes.append(f"MCAP profile {profile!r}")
    with decoding(path):
        return build_run(str(path), "mcap", time_ordered(list(topics.values())), options, metadata, notes)


def collect_scan(path: Path, options: ReadOptions | None = None) -> tuple[dict[str, TopicData], dict[str, str], str,
                                                                          str]:
    """Fast path: :mod:`deftrack_cli.io.ros_mcap_scan` (raw chunk records, one struct call per message)."""
    from deftrack_cli.io.ros_mcap_scan import scan_mcap

    def keep(chan: Any) -> bool:
        return _ENCODINGS.get(chan.message_encoding, "") != "" and collects(chan.topic, chan.schema_name, options)

    scan = scan_mcap(path, keep)
    by_topic: dict[str, TopicData] = {}
    for chan in scan.channels.values():
        encoding = _ENCODINGS.get(chan.message_encoding, "")
        name = normalise_type(chan.schema_name) if chan.schema_name else "(no schema)"
        data = by_topic.get(chan.topic)
        if data is None:
            if encoding:
                data = new_topic(chan.topic, name, encoding, options, chan.schema_data, chan.schema_encoding)
            else:
                data = TopicData(chan.topic, f"{name} [{chan.message_encoding}]", encoding="other")
            by_topic[chan.topic] = data
        data.log_ns = concat_log(data.log_ns, chan.log_parts)
        data.pieces.extend(chan.pieces)
        chan.log_parts, chan.pieces = [], []  # TopicData holds them now (freed once decoded)
    metadata: dict[str, str] = {}
    for name, values in scan.metadata:
        _add_metadata(name, values, metadata)
    if scan.lost and not any(len(t.log_ns) for t in by_topic.values()):
        raise ValueError(scan.lost)
    return by_topic, metadata, scan.profile, scan.lost


def collect_sequential(path: Path, size: int, options: ReadOptions | None = None
                       ) -> tuple[dict[str, TopicData], dict[str, str], str, str]:
    """Read records in file order; returns topics, metadata, profile and a note on what was lost ("" if none)."""
    from mcap.records import Channel, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Any] = {}
    channels: dict[int, TopicData] = {}
    by_topic: dict[str, TopicData] = {}
    supported: dict[int, bool] = {}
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
                    if supported[record.channel_id]:
                        data.raws.append(record.data)
                elif isinstance(record, Channel):
                    _add_channel(record, schemas, channels, by_topic, supported, options)
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Metadata):
                    _add_metadata(record.name, record.metadata, metadata)
                elif isinstance(record, Header):
                    profile = record.profile
        except Exception as err:  # truncated or corrupted: keep what was read
            n = sum(len(t.log_ns) for t in by_topic.values())
            if n == 0:
                raise LogError(f"reading {path}: the MCAP file is truncated or corrupted before its first complete "
                               f"chunk ({_brief(err)}, {size} bytes); nothing could be recovered") \
                    from err
            lost = (f"the MCAP file of {size} bytes is truncated or corrupted ({_brief(err)}): the {n} messages "
                    f"of its complete chunks were read, the rest is lost")
    return by_topic, metadata, profile, lost


def _brief(err: Exception) -> str:
    return (str(err).strip().rstrip(".") or type(err).__name__).splitlines()[0][:200]


def _add_channel(record: Any, schemas: dict[int, Any], channels: dict[int, TopicData],
                 by_topic: dict[str, TopicData], supported: dict[int, bool], options: ReadOptions | None) -> None:
    schema = schemas.get(record.schema_id)
    name = normalise_type(schema.name) if schema is not None and schema.name else "(no schema)"
    encoding = _ENCODINGS.get(record.message_encoding, "")
    data = by_topic.get(record.topic)
    if data is None:
        if encoding:
            text = bytes(schema.data).decode("utf-8", errors="replace") if schema is not None else ""
            data = new_topic(record.topic, name, encoding, options, text, schema.encoding if schema else "")
        else:
            data = TopicData(record.topic, f"{name} [{record.message_encoding}]", encoding="other")
        by_topic[record.topic] = data
    channels[record.id] = data
    supported[record.id] = data.supported and data.encoding in ("cdr", "ros1", "json")


def _add_metadata(name: str, values: dict[str, str], out: dict[str, str]) -> None:
    """Record ``deftrack`` -> its keys as they are; other records -> ``<record>.<key>``."""
    for key, value in values.items():
        out[key if name == METADATA_RECORD else f"{name}.{key}"] = str(value)
