"""The compiled (numba) fast paths of the readers give what their record-by-record paths give.

Each fast path only skips work: the MCAP chunk walk (channels appearing inside a chunk, messages of
an unknown channel, payloads of changing length), the ROS 1 chunk walk, the sqlite3 batch query, the
fixed-layout decoder (a batch whose messages change frame id, or a corrupted one) and the clean-up
check.  Every test compares the fast path with the slow one on the same bytes, bit for bit.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deftrack_cli.io import ros_objects, rosbag2_reader
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.cleanup import clean_samples
from deftrack_cli.io.fast import bag1_scan, batches, codec, mcap_scan

pytestmark = pytest.mark.usefixtures("compiled_paths")  # (small files would take the Python walk)

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
POSE = "geometry_msgs/msg/PoseStamped"


def _pose_raw(t_ns: int, frame: str, values: Any, encoding: str = "cdr") -> bytes:
    return codec.encode_fixed(POSE, encoding, np.array([t_ns]), np.asarray(values, float).reshape(1, 7),  # type: ignore[arg-type]
                              frame)[0]


def _scan_both(path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[mcap_scan.Scan, mcap_scan.Scan]:
    fast = mcap_scan.scan_mcap(path, lambda chan: chan.topic != "/ignored")
    with monkeypatch.context() as patch:
        patch.setattr(mcap_scan._Walker, "_walked", lambda self, inner, split=None: False)
        slow = mcap_scan.scan_mcap(path, lambda chan: chan.topic != "/ignored")
    return fast, slow


def _assert_same_channels(fast: dict[int, Any], slow: dict[int, Any]) -> None:
    assert sorted(fast) == sorted(slow)
    for cid in slow:
        a, b = fast[cid], slow[cid]
        assert (a.topic, a.count) == (b.topic, b.count)
        np.testing.assert_array_equal(np.concatenate(a.log_parts or [np.zeros(0, np.int64)]),
                                      np.concatenate(b.log_parts or [np.zeros(0, np.int64)]))
        got = [m for p in a.pieces for m in p.to_list()]
        want = [m for p in b.pieces for m in p.to_list()]
        assert got == want, a.topic


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _message(cid: int, seq: int, log_ns: int, data: bytes) -> bytes:
    return _record(0x05, struct.pack("<HIQQ", cid, seq, log_ns, log_ns) + data)


def _channel(cid: int, sid: int, topic: str) -> bytes:
    return _record(0x04, struct.pack("<HH", cid, sid) + _string(topic) + _string("cdr") + struct.pack("<I", 0))


def _chunk(records: bytes) -> bytes:
    """An uncompressed chunk record with its CRC."""
    body = struct.pack("<QQQI", T0, T0, len(records), zlib.crc32(records)) + _string("") + \
        struct.pack("<Q", len(records)) + records
    return _record(0x06, body)


def test_mcap_chunks_with_channels_inside_and_unknown_ids(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Channel records in the middle of a chunk, a message before its channel record and one of no channel,
    payloads of two lengths on one channel, an ignored topic: the compiled walk keeps what the record walk
    keeps."""
    rng = np.random.default_rng(5)
    schema = _record(0x03, struct.pack("<H", 1) + _string(POSE) + _string("ros2msg") + struct.pack("<I", 0))
    first = schema + _channel(1, 1, "/robot/tcp_pose")
    second = b""
    for i in range(40):
        frame = "base" if i % 3 else "world_frame"  # two payload lengths
        first += _message(1, i, T0 + i * MS, _pose_raw(T0 + i * MS, frame, rng.normal(size=7)))
        if i == 10:
            first += _message(2, i, T0 + i * MS, b"\x00\x01\x00\x00early")  # before channel 2 exists: dropped
            first += _channel(2, 1, "/robot/cmd_pose") + _channel(3, 1, "/ignored")
        if i > 10:
            first += _message(2, i, T0 + i * MS + 1, _pose_raw(T0 + i * MS, "base", rng.normal(size=7)))
            first += _message(3, i, T0 + i * MS + 2, b"\x00\x01\x00\x00zz")
        second += _message(1, 100 + i, T0 + (100 + i) * MS, _pose_raw(T0 + (100 + i) * MS, "base",
                                                                     rng.normal(size=7)))
        second += _message(9, i, T0 + (100 + i) * MS, b"no channel 9")  # never defined: ignored
    path = tmp_path / "inner_channels.mcap"
    header = _record(0x01, _string("ros2") + _string("test"))
    path.write_bytes(mcap_scan.MAGIC + header + _chunk(first) + _chunk(second) + _record(0x0F, b"\x00" * 4)
                     + mcap_scan.MAGIC)
    fast, slow = _scan_both(path, monkeypatch)
    assert not fast.lost and not slow.lost
    _assert_same_channels(fast.channels, slow.channels)
    assert fast.channels[1].count == 80 and fast.channels[2].count == 29 and not fast.channels[3].pieces
    assert fast.unknown == slow.unknown == {2: 1, 9: 40}  # counted for the note, on both paths


@pytest.mark.parametrize("damage", ["cut record", "short message", "log time past int64"])
def test_mcap_unusual_chunk_is_left_to_the_record_walk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       damage: str) -> None:
    """A chunk the compiled walk does not take (still a valid CRC) gives the record walk's result or note."""
    good = _channel(1, 0, "/robot/tcp_pose") + b"".join(
        _message(1, i, T0 + i * MS, _pose_raw(T0 + i * MS, "base", np.ones(7))) for i in range(20))
    bad = _message(1, 99, T0 + 99 * MS, _pose_raw(T0, "base", np.ones(7)))
    if damage == "cut record":
        bad = bad[:-5]
    elif damage == "short message":
        bad = _record(0x05, b"\x01\x00" + b"\x00" * 10)
    else:
        bad = _message(1, 99, 2**63 + 5, b"\x00\x01\x00\x00")
    path = tmp_path / "unusual.mcap"
    path.write_bytes(mcap_scan.MAGIC + _record(0x01, _string("") + _string("")) + _chunk(good)
                     + _chunk(bad + good[len(_channel(1, 0, "/robot/tcp_pose")):]) + mcap_scan.MAGIC)
    fast, slow = _scan_both(path, monkeypatch)
    assert fast.lost == slow.lost
    _assert_same_channels(fast.channels, slow.channels)


def test_ros1_compiled_chunks_equal_the_record_walk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rosbags.rosbag1 import Writer

    store = ros_objects.typestore("ros1")
    path = tmp_path / "log.bag"
    rng = np.random.default_rng(2)
    bag = Writer(path)
    bag.chunk_threshold = 2048
    with bag:
        pose = bag.add_connection("/robot/tcp_pose", POSE, typestore=store)
        other = bag.add_connection("/robot/other", POSE, typestore=store)
        for i in range(300):
            bag.write(pose, T0 + i * MS, _pose_raw(T0 + i * MS, ("base", "b", "")[i % 3], rng.normal(size=7), "ros1"))
            if i > 150:  # a connection first seen in a later chunk
                bag.write(other, T0 + i * MS + 5, _pose_raw(T0 + i * MS, "base", rng.normal(size=7), "ros1"))
    calls: list[bool] = []
    real = bag1_scan._split

    def spy(*args: Any) -> bool:
        calls.append(real(*args))
        return calls[-1]
    monkeypatch.setattr(bag1_scan, "_split", spy)
    fast = bag1_scan.scan_bag1(path, {"geometry_msgs/PoseStamped"})
    assert sum(calls) >= len(calls) - 2 >= 5  # the chunks with connection records go the record walk
    monkeypatch.setattr(bag1_scan, "_split", lambda *args: False)
    slow = bag1_scan.scan_bag1(path, {"geometry_msgs/PoseStamped"})
    assert fast.lost == slow.lost == ""
    _assert_same_channels(fast.connections, slow.connections)


def test_sqlite_batches_equal_rows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """One group_concat query per batch gives the per-topic row queries' topics, in id order, across batches
    (and an unsupported topic keeps its timestamps only)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = ros_objects.typestore("cdr")
    path = tmp_path / "bag"
    rng = np.random.default_rng(4)
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as bag:
        pose = bag.add_connection("/robot/tcp_pose", POSE, typestore=store)
        text = bag.add_connection("/chatter", "std_msgs/msg/Int32", typestore=store)
        for i in range(500):
            bag.write(pose, T0 + i * MS, _pose_raw(T0 + i * MS, ("base", "world_frame")[i % 2], rng.normal(size=7)))
            if i % 3 == 0:
                bag.write(text, T0 + i * MS + 1, b"\x00\x01\x00\x00" + struct.pack("<i", i))
    files = sorted(path.glob("*.db3"))
    fast, _ = rosbag2_reader._query_sqlite_storage(files, batch=64)
    monkeypatch.setattr(rosbag2_reader, "_sqlite_batches", lambda *args: None)
    slow, _ = rosbag2_reader._query_sqlite_storage(files, batch=64)
    assert sorted(fast) == sorted(slow)
    for name in slow:
        np.testing.assert_array_equal(np.asarray(fast[name].log_ns), np.asarray(slow[name].log_ns))
        assert [m for p in fast[name].pieces for m in p.to_list()] == \
            [m for p in slow[name].pieces for m in p.to_list()]
    assert len(fast["/robot/tcp_pose"].log_ns) == 500 and not fast["/chatter"].pieces


def test_decode_fixed_batches_that_change_layout(monkeypatch: pytest.MonkeyPatch) -> None:
    """Batches whose frame id changes at the same message length (the compiled decoder refuses them, the
    layout split takes over), a batch of another length, a big-endian-free mix: same as rosbags' objects."""
    rng = np.random.default_rng(9)
    frames = ["base"] * 30 + ["bass"] * 5 + ["base"] * 30 + ["world_frame"] * 10
    raws = [_pose_raw(T0 + i * MS, f, rng.normal(size=7)) for i, f in enumerate(frames)]
    pieces = [batches.Packed.from_bytes(raws[a:b]) for a, b in ((0, 30), (30, 40), (40, 65), (65, 75))]
    assert all(p.width is not None for p in pieces)
    fast = codec.decode_fixed(pieces, POSE, "cdr")
    objs = ros_objects.deserialize_all(raws, POSE, "cdr")
    want = np.array([[o.pose.position.x, o.pose.position.y, o.pose.position.z, o.pose.orientation.x,
                      o.pose.orientation.y, o.pose.orientation.z, o.pose.orientation.w] for o in objs])
    assert fast.values.tobytes() == want.tobytes()
    np.testing.assert_array_equal(fast.stamp_ns, [o.header.stamp.sec * 10**9 + o.header.stamp.nanosec for o in objs])
    assert fast.frame_ids_vary and fast.frame_id == "base"


@pytest.mark.parametrize("threaded", [False, True])
def test_decode_fixed_on_two_threads_gives_the_same_columns(threaded: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """Many batches (some whose frame id changes, left to the layout split) decoded on two threads, as a long
    topic is: the same stamps, doubles and frame flags as one batch after another, and as rosbags' objects."""
    rng = np.random.default_rng(4)
    frames = [("base" if (i // 40) % 5 else "bass") if i % 97 else "world_frame" for i in range(800)]
    raws = [_pose_raw(T0 + i * MS, f, rng.normal(size=7)) for i, f in enumerate(frames)]
    pieces = [batches.Packed.from_bytes(raws[a:a + 40]) for a in range(0, len(raws), 40)]
    serial = codec.decode_fixed(pieces, POSE, "cdr")
    monkeypatch.setattr(codec, "_THREADED_MESSAGES", 0 if threaded else 10**9)
    decoded = codec.decode_fixed(pieces, POSE, "cdr")
    assert decoded.values.tobytes() == serial.values.tobytes()
    np.testing.assert_array_equal(decoded.stamp_ns, serial.stamp_ns)
    assert (decoded.frame_id, decoded.frame_ids_vary) == (serial.frame_id, serial.frame_ids_vary) == (frames[0], True)
    objs = ros_objects.deserialize_all(raws, POSE, "cdr")
    np.testing.assert_array_equal(decoded.values[:, 0], [o.pose.position.x for o in objs])


def test_decode_fixed_corrupted_batch_raises_as_before() -> None:
    good = [_pose_raw(T0 + i * MS, "base", np.ones(7)) for i in range(4)]
    cut = batches.Packed.from_bytes([raw[:20] for raw in good])  # one length, shorter than the layout
    with pytest.raises(struct.error):
        codec.decode_fixed([batches.Packed.from_bytes(good), cut], POSE, "cdr")


@pytest.mark.parametrize("defect", ["none", "nan", "inf", "huge", "repeated", "backwards", "negative zero"])
def test_clean_samples_compiled_check_matches_the_full_path(defect: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from deftrack_cli.io import cleanup

    n = cleanup._COMPILED_FROM + 10
    rng = np.random.default_rng(1)
    t = T0 + np.arange(n, dtype=np.int64) * MS
    values = rng.normal(size=(n, 6))
    if defect == "nan":
        values[n // 2, 4] = np.nan
    elif defect == "inf":
        values[3, 0] = -np.inf
    elif defect == "huge":
        values[7, 1] = 3e12
    elif defect == "repeated":
        t[50] = t[49]
    elif defect == "backwards":
        t[50] = t[49] - 1
    else:
        values[:, 2] = -0.0
    options = ReadOptions(allow_clock_jumps=True)
    fast = clean_samples("src", "/topic", t, values, options, max_abs=1e12)
    monkeypatch.setattr(cleanup, "_COMPILED_FROM", 10**12)
    slow = clean_samples("src", "/topic", t, values, options, max_abs=1e12)
    assert fast[2] == slow[2] and bool(fast[2]) == (defect not in ("none", "negative zero"))
    np.testing.assert_array_equal(fast[0], slow[0])
    assert fast[1].tobytes() == slow[1].tobytes()
