"""The whole-chunk MCAP writer writes the very file mcap's Writer writes message by message.

The reference below is the writer deftrack used before (``Writer.add_message`` per message); the
fast one must give the same bytes for every message type the project writes (all of them come from
the simulator or from ``full_run``), for chunk sizes that cut anywhere, and the mcap library's own
readers must accept the file with its CRCs checked.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from deftrack_cli.io import ros_objects
from deftrack_cli.io.fast.chunk_writer import ChannelMessages, merged_indices, write_chunked
from deftrack_cli.io.mcap_writer import CHUNK_SIZE, write_mcap
from deftrack_cli.io.ros_messages import METADATA_RECORD, OutTopic, encode_run, merged_order, output_metadata
from deftrack_cli.model import Run

pytestmark = pytest.mark.usefixtures("compiled_paths")  # (small files would take the Python walk)


def reference_mcap(topics: list[OutTopic], metadata: dict[str, str], chunk_size: int = CHUNK_SIZE) -> bytes:
    """What write_mcap wrote before: mcap's Writer, one add_message call per message."""
    from mcap.writer import CompressionType, Writer

    handle = io.BytesIO()
    store = ros_objects.typestore("cdr")
    writer = Writer(handle, compression=CompressionType.ZSTD, chunk_size=chunk_size)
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
        stamp = int(topics[which].t_ns[index])
        writer.add_message(channel_ids[which], log_time=stamp, data=topics[which].raws[index], publish_time=stamp,
                           sequence=index)
    writer.add_metadata(METADATA_RECORD, metadata)
    writer.finish()  # type: ignore[no-untyped-call]
    return handle.getvalue()


def fast_mcap(topics: list[OutTopic], metadata: dict[str, str], chunk_size: int = CHUNK_SIZE) -> bytes:
    store = ros_objects.typestore("cdr")
    channels = [ChannelMessages(t.topic, "cdr", t.msg_type, "ros2msg",
                                store.generate_msgdef(t.msg_type, ros_version=2)[0].encode("utf-8"), t.t_ns, t.raws)
                for t in topics]
    handle = io.BytesIO()
    write_chunked(handle, channels, [(METADATA_RECORD, metadata)], profile="ros2", library="deftrack",
                  chunk_size=chunk_size)
    return handle.getvalue()


def assert_valid_for_mcap(data: bytes, topics: list[OutTopic]) -> None:
    """mcap's seeking and streaming readers, CRCs checked, give back every message unchanged, in order."""
    from mcap.reader import make_reader
    from mcap.records import DataEnd, Footer, Message
    from mcap.stream_reader import StreamReader

    expected = [(topics[w].topic, int(topics[w].t_ns[i]), i, topics[w].raws[i]) for w, i in merged_order(topics)]
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    got = [(channel.topic, m.log_time, m.sequence, m.data) for _s, channel, m in reader.iter_messages()]
    assert got == expected
    assert all(m.publish_time == m.log_time for _s, _c, m in reader.iter_messages())
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(expected)
    assert reader.get_header().profile == "ros2"
    streamed = list(StreamReader(io.BytesIO(data), validate_crcs=True).records)  # chunk and data-end CRCs
    assert [(r.log_time, r.sequence, r.data) for r in streamed if isinstance(r, Message)] == \
        [(t, i, raw) for _topic, t, i, raw in expected]
    assert len(summary.chunk_indexes) == summary.statistics.chunk_count
    assert any(isinstance(r, DataEnd) for r in streamed)
    footer = next(r for r in streamed if isinstance(r, Footer))
    # the summary CRC (mcap's readers do not check it): summary section plus the footer's first fields
    tail = data[footer.summary_start:len(data) - 8 - 9 - 20]
    crc = zlib.crc32(struct.pack("<BQQQ", 0x02, 20, footer.summary_start, footer.summary_offset_start),
                     zlib.crc32(tail))
    assert footer.summary_crc == crc != 0


@pytest.fixture(scope="module")
def sim_run() -> Run:
    """2 s of press: every topic the simulator writes, the online estimate included."""
    from deftrack_cli.config import load_config
    from deftrack_cli.sim.loop import SimParams, simulate

    # the surface close below the start and a short rest-position fit (tests/sim_helpers.py FAST)
    config = load_config(overrides={"sim.approach_clearance_m": 0.012, "sim.rest_position_jitter_m": 0.002,
                                    "contact.fit_window_s": 0.4})
    run = simulate(SimParams(scenario="press", duration_s=2.0, seed=1, progress=False, config=config))
    assert any(s.topic == "/deftrack/sim/online_stiffness" and len(s) for s in run.streams)
    return run


def test_simulated_run_file_is_the_reference_file_byte_for_byte(sim_run: Run, tmp_path: Path) -> None:
    topics = encode_run(sim_run, "cdr")
    assert {t.msg_type for t in topics} == {"geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/WrenchStamped",
                                            "geometry_msgs/msg/Vector3Stamped", "sensor_msgs/msg/JointState",
                                            "std_msgs/msg/String"}
    write_mcap(sim_run, tmp_path / "sim.mcap")
    data = (tmp_path / "sim.mcap").read_bytes()
    assert data == reference_mcap(topics, output_metadata(sim_run))
    assert_valid_for_mcap(data, topics)


@pytest.mark.parametrize("chunk_size", [1, 200, 4096, 50_000, 1 << 30])
def test_every_written_type_and_chunk_size_matches_the_reference(chunk_size: int) -> None:
    from test_ros_roundtrip import full_run

    run = full_run()
    topics = encode_run(run, "cdr")
    metadata = output_metadata(run)
    data = fast_mcap(topics, metadata, chunk_size)
    assert data == reference_mcap(topics, metadata, chunk_size)
    assert_valid_for_mcap(data, topics)


def test_a_run_without_messages_matches_the_reference() -> None:
    from test_ros_roundtrip import full_run

    run = full_run()
    topics = [OutTopic(t.topic, t.msg_type, t.t_ns[:0], []) for t in encode_run(run, "cdr")]
    assert fast_mcap(topics, {"a": "b"}) == reference_mcap(topics, {"a": "b"})


@settings(max_examples=40, deadline=None)
@given(sizes=st.lists(st.lists(st.integers(0, 300), max_size=30), min_size=1, max_size=4),
       chunk_size=st.integers(1, 3000), seed=st.integers(0, 1000))
def test_any_sizes_times_and_chunking_match_the_reference(sizes: list[list[int]], chunk_size: int,
                                                          seed: int) -> None:
    """Messages of any length, interleaved times with ties, chunks closed at any message."""
    rng = np.random.default_rng(seed)
    topics = []
    for c, lengths in enumerate(sizes):
        t = np.sort(rng.integers(0, 50, len(lengths))).astype(np.int64) * 1000 + 10**18
        raws = [rng.bytes(n) for n in lengths]
        topics.append(OutTopic(f"/t{c}", "std_msgs/msg/String" if c % 2 else "geometry_msgs/msg/Vector3Stamped",
                               t, raws))
    data = fast_mcap(topics, {"k": "v"}, chunk_size)
    assert data == reference_mcap(topics, {"k": "v"}, chunk_size)
    if any(sizes):
        assert_valid_for_mcap(data, topics)


def test_merged_indices_is_merged_order() -> None:
    times = [np.array([5, 1, 3, 3], np.int64), np.array([], np.int64), np.array([3, 0, 5], np.int64)]
    topics = [OutTopic(str(k), "x", t, [b""] * len(t)) for k, t in enumerate(times)]
    which, index = merged_indices(times)
    assert list(zip(which.tolist(), index.tolist(), strict=True)) == merged_order(topics)
