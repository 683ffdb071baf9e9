"""MCAP reader: ROS 2 CDR channels, ROS 1 channels and JSON channels (jsonschema or no schema).

The file is walked by :mod:`deftrack_cli.io.fast.mcap_scan`, which takes chunks apart in compiled
passes in worker threads (no object per message; ``benchmarks/bench_ingest.py`` measures it
against rosbags' ``AnyReader`` + ``deserialize``).  It keeps the complete chunks of a truncated file and a note
says how much was lost.  Files the scanner cannot walk are read with the ``mcap`` package's
record stream, whose error message then names the problem.

Supported types are decoded column-wise by :mod:`deftrack_cli.io.fast.codec`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from deftrack_cli.errors import LogError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_collect import (
    Collected,
    concat_log,
    custom_from_serialized,
    decompress_messages,
    library_errors,
)
from deftrack_cli.io.ros_messages import METADATA_RECORD, TopicData, collects, new_topic, normalise_type
from deftrack_cli.model import Run

_ENCODINGS = {"cdr": "cdr", "ros1": "ros1", "json": "json"}


def read_mcap(path: Path, options: ReadOptions) -> Run:
    """Read an MCAP file into a :class:`Run`.

    Raises
    ------
    LogError
        Empty, not MCAP, or so damaged that no message can be read.
    """
    return collect_mcap(Path(path), options).build(str(path), options)


def collect_mcap(path: Path, options: ReadOptions | None = None) -> Collected:
    """The topics, metadata and notes of an MCAP file (messages compressed one by one, as in a rosbag2 mcap
    storage file with message compression, are decompressed); ``options`` say which topics' messages are
    collected (the supported types and the topics named with fields).

    Raises
    ------
    LogError
        Empty, not MCAP, or so damaged that no message can be read.
    """
    path = Path(path)
    with library_errors(path, "opening the MCAP file"):
        size = path.stat().st_size
    if size == 0:
        raise LogError(f"reading {path}: the file is empty")
    try:
        topics, metadata, profile, notes = collect_scan(path, options)
    except LogError:
        raise
    except Exception:  # the scanner cannot walk it: the mcap package's reader says what is wrong
        topics, metadata, profile, notes = collect_sequential(path, size, options)
    if profile:
        notes.append(f"MCAP profile {profile!r}")
    notes.extend(decompress_messages(topics))
    serialized = metadata.pop("rosbag2.serialized_metadata", None)
    if serialized is not None:  # a rosbag2 storage file: its copy of metadata.yaml holds the bag's custom_data
        for key, value in custom_from_serialized(serialized).items():
            metadata.setdefault(key, value)
    return Collected("mcap", topics, metadata, notes)


def collect_scan(path: Path, options: ReadOptions | None = None
                 ) -> tuple[dict[str, TopicData], dict[str, str], str, list[str]]:
    """Fast path: :mod:`deftrack_cli.io.fast.mcap_scan` (raw chunk records, one struct call per message); returns
    topics, metadata, profile and the notes on what was lost.

    Raises
    ------
    LogError
        Every chunk had to be skipped (the notes say why): nothing can be read, and no other reader may read
        them (the mcap package's stream reader would read an unknown compression as uncompressed).
    ValueError, struct.error, OSError
        The scanner cannot walk the file (the caller tries :func:`collect_sequential`).
    """
    from deftrack_cli.io.fast.mcap_scan import scan_mcap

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
    if not any(len(t.log_ns) for t in by_topic.values()):
        if scan.skipped:
            raise LogError(f"reading {path}: no message could be read: {'; '.join(scan.notes)}")
        if scan.lost:
            raise ValueError(scan.lost)
    return by_topic, metadata, scan.profile, scan.notes


def collect_sequential(path: Path, size: int, options: ReadOptions | None = None
                       ) -> tuple[dict[str, TopicData], dict[str, str], str, list[str]]:
    """Read records in file order with the mcap package, the chunks under the scanner's policy (CRC checked,
    a bad chunk skipped with a note); returns topics, metadata, profile and the notes on what was lost."""
    from mcap.reader import SeekingReader
    from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
    from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

    from deftrack_cli.io.fast.mcap_scan import skipped_chunk_note, summarise_skipped, unknown_channels_note

    schemas: dict[int, Any] = {}
    channels: dict[int, TopicData] = {}
    by_topic: dict[str, TopicData] = {}
    supported: dict[int, bool] = {}
    metadata: dict[str, str] = {}
    unknown: dict[int, int] = {}
    skipped: list[str] = []
    profile = ""
    lost = ""
    chunks = 0

    def take(records: Any) -> None:
        nonlocal profile
        for record in records:
            if isinstance(record, Message):
                data = channels.get(record.channel_id)
                if data is None:
                    unknown[record.channel_id] = unknown.get(record.channel_id, 0) + 1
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

    with path.open("rb") as handle:
        try:  # the summary's schemas and channels first, as the scanner does: a skipped chunk may hold them
            summary = SeekingReader(handle).get_summary()
            for schema in (summary.schemas if summary is not None else {}).values():
                schemas[schema.id] = schema
            for channel in (summary.channels if summary is not None else {}).values():
                _add_channel(channel, schemas, channels, by_topic, supported, options)
        except Exception:  # no summary, or a damaged one: the data section's records count alone
            for table in (schemas, channels, by_topic, supported):
                table.clear()
        handle.seek(0)
        reader = StreamReader(handle, skip_magic=False, emit_chunks=True)
        try:
            for record in reader.records:
                if not isinstance(record, Chunk):
                    take([record])
                    continue
                chunks += 1
                try:
                    if record.compression not in ("", "zstd", "lz4"):
                        raise ValueError(f"it is compressed with {record.compression!r}, which deftrack cannot "
                                         "decompress (it reads zstd, lz4 and uncompressed chunks)")
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as err:  # any damage of one chunk: skipped, and said
                    reason = (_brief(err) if str(err).startswith("it") else
                              "its records do not match its CRC (the bytes are corrupted)"
                              if isinstance(err, CRCValidationError) else f"its records are corrupted ({_brief(err)})")
                    skipped.append(skipped_chunk_note(chunks, 0, None, None, reason))
                    continue
                take(inner)
        except Exception as err:  # truncated or corrupted: keep what was read
            n = sum(len(t.log_ns) for t in by_topic.values())
            if n == 0:
                raise LogError(f"reading {path}: the MCAP file is truncated or corrupted before its first complete "
                               f"chunk ({_brief(err)}, {size} bytes); nothing could be recovered") \
                    from err
            read = "of its complete chunks" if chunks else "before the damage"
            lost = (f"the MCAP file of {size} bytes is truncated or corrupted ({_brief(err)}): the {n} messages "
                    f"{read} were read, the rest is lost")
    notes = [*summarise_skipped(skipped), *([unknown_channels_note(unknown)] if unknown else []),
             *([lost] if lost else [])]
    if skipped and not any(len(t.log_ns) for t in by_topic.values()):
        raise LogError(f"reading {path}: no message could be read: {'; '.join(notes)}")
    return by_topic, metadata, profile, notes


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
