"""Column-wise ingest gives the same Run as rosbags' reader + per-message deserialisation.

Every supported type (PoseStamped, WrenchStamped, TransformStamped, TFMessage, JointState,
Vector3Stamped, Float64) in MCAP (zstd, lz4, uncompressed, with and without message indexes),
ROS 1 bag (uncompressed, lz4, bz2) and ROS 2 bag (mcap and sqlite3 storage), with frame ids of
changing length, empty frame ids, TF messages of changing shape, and many chunks.  The reference
reads the file with rosbags' ``AnyReader`` and decodes each message with rosbags' typestore.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deftrack_cli.io import read_run, ros_messages, ros_objects
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.fast import batches, codec
from deftrack_cli.io.ros_collect import time_ordered
from deftrack_cli.io.ros_messages import TopicData, build_run
from deftrack_cli.model import Role, Run

pytestmark = pytest.mark.usefixtures("compiled_paths")  # (small files would take the Python walk)

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
FRAMES = ("base", "", "b", "world_frame", "é/ü")
JOINTS = ("j1", "joint_2", "j3")
# format name -> (writer kind, option)
FORMATS = {
    "mcap-zstd": ("mcap", "zstd"), "mcap-lz4": ("mcap", "lz4"), "mcap-none": ("mcap", "none"),
    "mcap-noindex": ("mcap", "noindex"), "ros1bag": ("ros1bag", "none"), "ros1bag-lz4": ("ros1bag", "lz4"),
    "ros1bag-bz2": ("ros1bag", "bz2"), "ros2bag": ("ros2bag", "mcap"), "ros2bag-sqlite3": ("ros2bag", "sqlite3"),
}


class Msgs:
    """Message constructors of one typestore (ROS 1 headers carry ``seq``)."""

    def __init__(self, encoding: str) -> None:
        self.store = ros_objects.typestore("ros1" if encoding == "ros1" else "cdr")
        self.t = self.store.types

    def header(self, t_ns: int, frame: str, seq: int) -> Any:
        header = self.t["std_msgs/msg/Header"]
        stamp = self.t["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        if "seq" in header.__dataclass_fields__:
            return header(seq=seq, stamp=stamp, frame_id=frame)
        return header(stamp=stamp, frame_id=frame)

    def vec(self, v: Any) -> Any:
        return self.t["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(self, q: Any) -> Any:
        return self.t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def transform(self, t_ns: int, parent: str, child: str, v: Any, i: int) -> Any:
        tf = self.t["geometry_msgs/msg/Transform"](translation=self.vec(v[:3]), rotation=self.quat(v[3:7]))
        return self.t["geometry_msgs/msg/TransformStamped"](header=self.header(t_ns, parent, i), child_frame_id=child,
                                                            transform=tf)


Build = Callable[[Msgs, int, int, np.ndarray], Any]  # (msgs, header stamp, index, random row) -> message


def _pose(frame_of: Callable[[int], str]) -> Build:
    def build(m: Msgs, t: int, i: int, v: np.ndarray) -> Any:
        point = m.t["geometry_msgs/msg/Point"](x=float(v[0]), y=float(v[1]), z=float(v[2]))
        pose = m.t["geometry_msgs/msg/Pose"](position=point, orientation=m.quat(v[3:7]))
        return m.t["geometry_msgs/msg/PoseStamped"](header=m.header(t, frame_of(i), i), pose=pose)
    return build


def _wrench(m: Msgs, t: int, i: int, v: np.ndarray) -> Any:
    wrench = m.t["geometry_msgs/msg/Wrench"](force=m.vec(v[:3]), torque=m.vec(v[3:6]))
    return m.t["geometry_msgs/msg/WrenchStamped"](header=m.header(t, "", i), wrench=wrench)


def _vector(m: Msgs, t: int, i: int, v: np.ndarray) -> Any:
    return m.t["geometry_msgs/msg/Vector3Stamped"](header=m.header(t, ("base", "b")[i % 2], i), vector=m.vec(v))


def _xform(m: Msgs, t: int, i: int, v: np.ndarray) -> Any:
    return m.transform(t, FRAMES[i % 3], ("tool", "tool_long")[i % 2], v, i)


def _joints(varying: bool) -> Build:
    def build(m: Msgs, t: int, i: int, v: np.ndarray) -> Any:
        names = list(JOINTS)
        velocity = v[3:6]
        if varying and i % 7 == 3:
            names = ["j1", "other"]  # another joint set: not column-wise
        if varying and i % 5 == 1:
            velocity = np.zeros(0)
        k = len(names)
        return m.t["sensor_msgs/msg/JointState"](header=m.header(t, ("", "base")[i % 2], i), name=names,
                                                 position=np.array(v[:k]), velocity=np.array(velocity[:k]),
                                                 effort=np.array(v[6:6 + k]))
    return build


def _tf(m: Msgs, t: int, i: int, v: np.ndarray) -> Any:
    q = v[3:7] / np.linalg.norm(v[3:7])
    link = m.transform(t, FRAMES[i % 5] or "base", "link1", np.concatenate([v[:3], q]), i)
    tool = m.transform(t + 1000, "link1", "/tool", np.concatenate([v[7:10], q]), i)
    transforms = [link, tool] if i % 4 else [tool, link] if i % 8 == 0 else [link]
    return m.t["tf2_msgs/msg/TFMessage"](transforms=transforms)


def _float(m: Msgs, t: int, i: int, v: np.ndarray) -> Any:
    return m.t["std_msgs/msg/Float64"](data=float(v[0]))


# topic, type, count, step, builder
TOPICS: list[tuple[str, str, int, int, Build]] = [
    ("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", 400, 1, _pose(lambda i: FRAMES[(i // 3) % 5])),
    ("/robot/wrench", "geometry_msgs/msg/WrenchStamped", 12_000, 1, _wrench),
    ("/robot/cmd_pose", "geometry_msgs/msg/PoseStamped", 300, 1, _pose(lambda i: "base")),
    ("/deftrack/truth/stiffness", "geometry_msgs/msg/Vector3Stamped", 200, 2, _vector),
    ("/xform", "geometry_msgs/msg/TransformStamped", 200, 2, _xform),
    ("/robot/joint_states", "sensor_msgs/msg/JointState", 300, 1, _joints(False)),
    ("/other_joints", "sensor_msgs/msg/JointState", 100, 3, _joints(True)),
    ("/tf", "tf2_msgs/msg/TFMessage", 300, 1, _tf),
    ("/scalar", "std_msgs/msg/Float64", 100, 3, _float),
]


def write_log(path: Path, fmt: str) -> Path:
    kind, option = FORMATS[fmt]
    encoding = "ros1" if kind == "ros1bag" else "cdr"
    m = Msgs(encoding)
    serialize = m.store.serialize_ros1 if encoding == "ros1" else m.store.serialize_cdr
    rng = np.random.default_rng(7)
    msgs = []
    for k, (_topic, msg_type, count, step, build) in enumerate(TOPICS):
        values = rng.normal(size=(count, 10))
        values[:, 3:7] /= np.linalg.norm(values[:, 3:7], axis=1)[:, None]
        for i in range(count):
            log_ns = T0 + (i * step) * MS + k * 1000
            stamp = log_ns - int(rng.integers(0, 500_000))
            msgs.append((log_ns, k, bytes(serialize(build(m, stamp, i, values[i]), msg_type))))
    msgs.sort(key=lambda x: (x[0], x[1]))
    if kind == "mcap":
        from mcap.writer import CompressionType, IndexType, Writer

        compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}.get(option, CompressionType.NONE)
        with path.open("wb") as handle:
            writer = Writer(handle, chunk_size=4096, compression=compression,
                            index_types=IndexType.NONE if option == "noindex" else IndexType.ALL)
            writer.start(profile="ros2", library="test")
            ids = []
            for topic, msg_type, *_ in TOPICS:
                msgdef, _ = m.store.generate_msgdef(msg_type, ros_version=2)
                sid = writer.register_schema(name=msg_type, encoding="ros2msg", data=msgdef.encode())
                ids.append(writer.register_channel(topic=topic, message_encoding="cdr", schema_id=sid))
            for log_ns, k, data in msgs:
                writer.add_message(ids[k], log_time=log_ns, data=data, publish_time=log_ns)
            writer.finish()  # type: ignore[no-untyped-call]
        return path
    if kind == "ros1bag":
        from rosbags.rosbag1 import Writer as Writer1

        bag1 = Writer1(path)
        if option != "none":
            bag1.set_compression(getattr(Writer1.CompressionFormat, option.upper()))
        bag1.chunk_threshold = 4096
        with bag1:
            conns = [bag1.add_connection(topic, msg_type, typestore=m.store) for topic, msg_type, *_ in TOPICS]
            for log_ns, k, data in msgs:
                bag1.write(conns[k], log_ns, data)
        return path
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    plugin = StoragePlugin.MCAP if option == "mcap" else StoragePlugin.SQLITE3
    with Writer2(path, version=9, storage_plugin=plugin) as bag2:
        conns2 = [bag2.add_connection(topic, msg_type, typestore=m.store) for topic, msg_type, *_ in TOPICS]
        for log_ns, k, data in msgs:
            bag2.write(conns2[k], log_ns, data)
    return path


def reference_run(path: Path, fmt: str, options: ReadOptions, monkeypatch: pytest.MonkeyPatch) -> Run:
    """rosbags AnyReader for the raw messages, rosbags' typestore for every message's content."""
    from rosbags.highlevel import AnyReader

    encoding = "ros1" if FORMATS[fmt][0] == "ros1bag" else "cdr"
    by_topic: dict[str, TopicData] = {}
    with AnyReader([path]) as reader:
        for conn in reader.connections:
            by_topic.setdefault(conn.topic, TopicData(conn.topic, conn.msgtype, encoding=encoding))
        for conn, t_ns, raw in reader.messages():
            by_topic[conn.topic].log_ns.append(t_ns)
            by_topic[conn.topic].raws.append(bytes(raw))
    with monkeypatch.context() as patch:
        patch.setattr(ros_messages, "_SLOW", True)
        return build_run(str(path), FORMATS[fmt][0], time_ordered(list(by_topic.values())), options)


def assert_same_run(fast: Run, ref: Run) -> None:
    streams = {s.topic: s for s in fast.streams}
    assert sorted(streams) == sorted(s.topic for s in ref.streams)
    for want in ref.streams:
        got = streams[want.topic]
        assert (got.msg_type, got.role, got.columns, got.units, got.frame_id, got.labels, got.time_source) == \
            (want.msg_type, want.role, want.columns, want.units, want.frame_id, want.labels, want.time_source), \
            want.topic
        np.testing.assert_array_equal(got.t_ns, want.t_ns, err_msg=want.topic)
        assert got.values.shape == want.values.shape, want.topic
        assert got.values.tobytes() == want.values.tobytes(), want.topic  # bit-identical
    assert (fast.base_frame, fast.tool_frame) == (ref.base_frame, ref.tool_frame)
    assert sorted(n for n in fast.notes if not n.startswith("MCAP profile")) == \
        sorted(n for n in ref.notes if not n.startswith("MCAP profile"))


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("fast_ingest")
    names = {"mcap": "log.mcap", "ros1bag": "log.bag", "ros2bag": "log_ros2"}
    return {fmt: write_log(root / f"{fmt}-{names[kind]}", fmt) for fmt, (kind, _) in FORMATS.items()}


@pytest.mark.parametrize("tool_frame", [None, "tool"])
@pytest.mark.parametrize("fmt", list(FORMATS))
def test_fast_path_equals_rosbags_deserialize(logs: dict[str, Path], fmt: str, tool_frame: str | None,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    options = ReadOptions(tool_frame=tool_frame)  # "tool": the pose comes from the TF tree
    ref = reference_run(logs[fmt], fmt, options, monkeypatch)
    fast = read_run(logs[fmt], options)
    assert_same_run(fast, ref)
    pose = fast.get(Role.POSE)
    assert pose is not None and pose.msg_type == ("tf2_msgs/msg/TFMessage" if tool_frame else
                                                  "geometry_msgs/msg/PoseStamped")
    assert any("/robot/tcp_pose: frame_id changes" in n for n in fast.notes)
    joints = fast.get(Role.JOINT_STATES)
    assert joints is not None and joints.columns[:3] == ("j1/position", "j1/velocity", "j1/effort")


@pytest.mark.parametrize("fmt", ["mcap-zstd", "ros1bag", "ros2bag"])
def test_column_wise_path_is_taken(logs: dict[str, Path], fmt: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Chunks are taken apart whole by one compiled walk and only the irregular JointState topic is
    deserialised."""
    from deftrack_cli.io.fast import bag1_scan, mcap_scan

    results: list[bool] = []
    deserialized: list[str] = []
    scan = bag1_scan if fmt == "ros1bag" else mcap_scan
    if scan is bag1_scan:
        original = bag1_scan._split

        def spy(*args: Any) -> bool:
            results.append(original(*args))
            return results[-1]
        monkeypatch.setattr(bag1_scan, "_split", spy)
    else:
        original_m = mcap_scan._Walker._walked

        def spy_m(self: Any, *args: Any) -> bool:
            results.append(original_m(self, *args))
            return results[-1]
        monkeypatch.setattr(mcap_scan._Walker, "_walked", spy_m)
    real = ros_objects.deserialize_all

    def record(raws: Any, msg_type: str, encoding: Any) -> list[Any]:
        deserialized.append(msg_type)
        return real(raws, msg_type, encoding)
    monkeypatch.setattr(ros_objects, "deserialize_all", record)
    read_run(logs[fmt], ReadOptions(tool_frame="tool"))
    # several chunks, all but those carrying connection / channel records through the compiled walk
    assert len(results) >= 2 and sum(results) >= len(results) - 2 and results[-1]
    assert deserialized == ["sensor_msgs/msg/JointState"]  # /other_joints changes its joint names


def test_same_notes_as_slow_decoding_of_the_same_scan(logs: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    fast = read_run(logs["mcap-zstd"])
    monkeypatch.setattr(ros_messages, "_SLOW", True)
    slow = read_run(logs["mcap-zstd"])
    assert fast.notes == slow.notes
    assert_same_run(fast, slow)


# ------------------------------------------------------------------------------------ codec level


def _serialized(encoding: str, build: Build, n: int, msg_type: str) -> list[bytes]:
    m = Msgs(encoding)
    serialize = m.store.serialize_ros1 if encoding == "ros1" else m.store.serialize_cdr
    rng = np.random.default_rng(3)
    values = rng.normal(size=(n, 10))
    values[:, 3:7] /= np.linalg.norm(values[:, 3:7], axis=1)[:, None]
    return [bytes(serialize(build(m, T0 + i * MS, i, values[i]), msg_type)) for i in range(n)]


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
def test_tf_column_wise_matches_objects(encoding: str) -> None:
    raws = _serialized(encoding, _tf, 40, "tf2_msgs/msg/TFMessage")
    # batches cut anywhere, as chunks are: the message index (rows) runs on across them
    pieces = [batches.Packed.from_bytes(raws[:7]), batches.Packed.from_bytes(raws[7:])]
    fast = codec.decode_tf(pieces, encoding)  # type: ignore[arg-type]
    assert fast is not None
    want = ros_messages._decode_tf(ros_objects.deserialize_all(raws, "tf2_msgs/msg/TFMessage", encoding))  # type: ignore[arg-type]
    assert [d.child for d in fast] == list(want)
    for dec in fast:
        ref = want[dec.child]
        assert dec.parent == ref.frame_id
        np.testing.assert_array_equal(dec.rows, ref.rows)
        np.testing.assert_array_equal(dec.stamp_ns, ref.stamp_ns)
        assert dec.values.tobytes() == ref.values.tobytes()


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
def test_joint_states_with_changing_names_are_left_to_rosbags(encoding: str) -> None:
    raws = _serialized(encoding, _joints(True), 10, "sensor_msgs/msg/JointState")
    assert codec.decode_joint_states_fixed(raws, encoding) is None  # type: ignore[arg-type]
    raws = _serialized(encoding, _joints(False), 10, "sensor_msgs/msg/JointState")
    fast = codec.decode_joint_states_fixed(raws, encoding)  # type: ignore[arg-type]
    assert fast is not None and fast.names == JOINTS and fast.frame_id == ""


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
def test_many_frame_ids_fall_back_to_the_message_loop(encoding: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A frame id that changes in every message (more layouts than MAX_LAYOUTS): same values, one by one."""
    monkeypatch.setattr(codec, "MAX_LAYOUTS", 4)
    raws = _serialized(encoding, _pose(lambda i: f"frame_{i}"), 20, "geometry_msgs/msg/PoseStamped")
    fast = codec.decode_fixed(raws, "geometry_msgs/msg/PoseStamped", encoding)  # type: ignore[arg-type]
    objs = ros_objects.deserialize_all(raws, "geometry_msgs/msg/PoseStamped", encoding)  # type: ignore[arg-type]
    want = ros_messages.decode_objects("geometry_msgs/msg/PoseStamped", objs)
    assert fast.values.tobytes() == want.values.tobytes()
    np.testing.assert_array_equal(fast.stamp_ns, want.stamp_ns)
    assert fast.frame_id == "frame_0" and fast.frame_ids_vary and want.frame_ids_vary


def test_truncated_message_is_a_decode_error() -> None:
    import struct

    raws = _serialized("cdr", _wrench, 3, "geometry_msgs/msg/WrenchStamped")
    with pytest.raises(struct.error):
        codec.decode_fixed([raws[0], raws[1][:30]], "geometry_msgs/msg/WrenchStamped", "cdr")


def test_sqlite3_storage_is_queried_directly(logs: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    """The sqlite3 bag is read without rosbags' reader (which would fail here) and equals the reference."""
    import rosbags.rosbag2

    ref = reference_run(logs["ros2bag-sqlite3"], "ros2bag-sqlite3", ReadOptions(), monkeypatch)

    def refuse(*_args: Any) -> None:
        raise AssertionError("rosbags' reader used")
    monkeypatch.setattr(rosbags.rosbag2, "Reader", refuse)
    assert_same_run(read_run(logs["ros2bag-sqlite3"]), ref)


def test_log_time_beyond_int64_is_reported_not_wrapped(tmp_path: Path) -> None:
    """A corrupted u64 log time past 2262 is neither wrapped to a negative time nor a traceback."""
    from mcap.writer import Writer

    from deftrack_cli.errors import LogError

    m = Msgs("cdr")
    path = tmp_path / "future.mcap"
    with path.open("wb") as handle:
        writer = Writer(handle, chunk_size=256)
        writer.start(profile="ros2", library="test")
        msgdef, _ = m.store.generate_msgdef("geometry_msgs/msg/WrenchStamped", ros_version=2)
        sid = writer.register_schema(name="geometry_msgs/msg/WrenchStamped", encoding="ros2msg", data=msgdef.encode())
        cid = writer.register_channel(topic="/robot/wrench", message_encoding="cdr", schema_id=sid)
        for i, log_ns in enumerate([T0, T0 + MS, 2**63 + 5]):
            msg = _wrench(m, T0 + i * MS, i, np.ones(10))
            data = bytes(m.store.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped"))
            writer.add_message(cid, log_time=log_ns, data=data, publish_time=log_ns)
        writer.finish()  # type: ignore[no-untyped-call]
    try:
        run = read_run(path)
    except LogError as err:
        assert "cannot be decoded" in str(err) or "corrupted" in str(err)
    else:
        assert any("corrupted" in n for n in run.notes)
        wrench = run.get(Role.WRENCH)
        assert wrench is not None and (wrench.t_ns > 0).all()
