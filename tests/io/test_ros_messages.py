"""Message-type conversion, role detection, time source, TF frames and wrench frames.

Types the writers do not emit (TFMessage, Odometry, Pose, Wrench, TransformStamped, ...) are
written here directly with rosbags' writers and the mcap package.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deftrack_cli.errors import MissingStreamError
from deftrack_cli.io import read_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.ros_objects import typestore
from deftrack_cli.model import Role

FORMATS = ("mcap", "ros1bag", "ros2bag")
T0 = 1_700_000_000_000_000_000
MS = 1_000_000

# A message builder gets (types namespace, t_ns, i) and returns a message object.
Builder = Callable[["Types", int, int], Any]


class Types:
    """Message constructors of one typestore (ROS 1 headers carry ``seq``)."""

    def __init__(self, encoding: str) -> None:
        self.store = typestore("cdr" if encoding == "cdr" else "ros1")
        self.t = self.store.types

    def header(self, t_ns: int, frame: str) -> Any:
        header = self.t["std_msgs/msg/Header"]
        stamp = self.t["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        if "seq" in header.__dataclass_fields__:
            return header(seq=0, stamp=stamp, frame_id=frame)
        return header(stamp=stamp, frame_id=frame)

    def vec(self, x: float, y: float, z: float) -> Any:
        return self.t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def point(self, x: float, y: float, z: float) -> Any:
        return self.t["geometry_msgs/msg/Point"](x=x, y=y, z=z)

    def quat(self, q: Sequence[float]) -> Any:
        return self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def pose(self, p: Sequence[float], q: Sequence[float]) -> Any:
        return self.t["geometry_msgs/msg/Pose"](position=self.point(*p), orientation=self.quat(q))

    def pose_stamped(self, t_ns: int, frame: str, p: Sequence[float], q: Sequence[float] = (0, 0, 0, 1)) -> Any:
        return self.t["geometry_msgs/msg/PoseStamped"](header=self.header(t_ns, frame), pose=self.pose(p, q))

    def wrench(self, f: Sequence[float], tq: Sequence[float] = (0, 0, 0)) -> Any:
        return self.t["geometry_msgs/msg/Wrench"](force=self.vec(*f), torque=self.vec(*tq))

    def wrench_stamped(self, t_ns: int, frame: str, f: Sequence[float], tq: Sequence[float] = (0, 0, 0)) -> Any:
        return self.t["geometry_msgs/msg/WrenchStamped"](header=self.header(t_ns, frame), wrench=self.wrench(f, tq))

    def transform(self, t_ns: int, parent: str, child: str, p: Sequence[float],
                  q: Sequence[float] = (0, 0, 0, 1)) -> Any:
        tf = self.t["geometry_msgs/msg/Transform"](translation=self.vec(*p), rotation=self.quat(q))
        return self.t["geometry_msgs/msg/TransformStamped"](header=self.header(t_ns, parent), child_frame_id=child,
                                                            transform=tf)

    def tf(self, transforms: list[Any]) -> Any:
        return self.t["tf2_msgs/msg/TFMessage"](transforms=transforms)


Topic = tuple[str, str, list[tuple[int, Builder]]]  # topic, type, (log time, builder)


def write_log(path: Path, fmt: str, topics: Sequence[Topic]) -> Path:
    """Write messages of any standard type to MCAP (ROS 2 CDR), a ROS 1 bag or a ROS 2 bag."""
    encoding = "ros1" if fmt == "ros1bag" else "cdr"
    types = Types(encoding)
    serialize = types.store.serialize_ros1 if encoding == "ros1" else types.store.serialize_cdr
    msgs = sorted(((log_ns, k, i, build) for k, (_, _, items) in enumerate(topics)
                   for i, (log_ns, build) in enumerate(items)), key=lambda m: m[0])
    if fmt == "mcap":
        from mcap.writer import Writer

        with path.open("wb") as handle:
            writer = Writer(handle)
            writer.start(profile="ros2", library="test")
            ids = []
            for topic, msg_type, _ in topics:
                msgdef, _ = types.store.generate_msgdef(msg_type, ros_version=2)
                sid = writer.register_schema(name=msg_type, encoding="ros2msg", data=msgdef.encode())
                ids.append(writer.register_channel(topic=topic, message_encoding="cdr", schema_id=sid))
            for log_ns, k, i, build in msgs:
                data = bytes(serialize(build(types, log_ns, i), topics[k][1]))
                writer.add_message(ids[k], log_time=log_ns, data=data, publish_time=log_ns)
            writer.finish()
        return path
    if fmt == "ros1bag":
        from rosbags.rosbag1 import Writer as Writer1

        with Writer1(path) as bag1:
            conns = [bag1.add_connection(topic, msg_type, typestore=types.store) for topic, msg_type, _ in topics]
            for log_ns, k, i, build in msgs:
                bag1.write(conns[k], log_ns, bytes(serialize(build(types, log_ns, i), topics[k][1])))
        return path
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as bag2:
        conns = [bag2.add_connection(topic, msg_type, typestore=types.store) for topic, msg_type, _ in topics]
        for log_ns, k, i, build in msgs:
            bag2.write(conns[k], log_ns, bytes(serialize(build(types, log_ns, i), topics[k][1])))
    return path


def log_path(tmp_path: Path, fmt: str) -> Path:
    return tmp_path / {"mcap": "log.mcap", "ros1bag": "log.bag", "ros2bag": "log_ros2"}[fmt]


def series(n: int, build: Builder, step_ns: int = MS, start: int = T0) -> list[tuple[int, Builder]]:
    return [(start + i * step_ns, build) for i in range(n)]


def pose_at(types: Types, t: int, i: int) -> Any:
    return types.pose_stamped(t, "base", (0.1 * i, 0.0, 0.5))


@pytest.mark.parametrize("fmt", FORMATS)
def test_types_the_writers_do_not_emit(tmp_path: Path, fmt: str) -> None:
    topics: list[Topic] = [
        ("/odom", "nav_msgs/msg/Odometry", series(5, lambda ty, t, i: ty.t["nav_msgs/msg/Odometry"](
            header=ty.header(t, "odom"), child_frame_id="base_link",
            pose=ty.t["geometry_msgs/msg/PoseWithCovariance"](pose=ty.pose((i, 2, 3), (0, 0, 0, 1)),
                                                              covariance=np.zeros(36)),
            twist=ty.t["geometry_msgs/msg/TwistWithCovariance"](
                twist=ty.t["geometry_msgs/msg/Twist"](linear=ty.vec(0, 0, 0), angular=ty.vec(0, 0, 0)),
                covariance=np.zeros(36))))),
        ("/bare_pose", "geometry_msgs/msg/Pose", series(4, lambda ty, t, i: ty.pose((1, i, 0), (0, 0, 0, 2)))),
        ("/ft", "geometry_msgs/msg/Wrench", series(3, lambda ty, t, i: ty.wrench((i, 0, -1), (0, 0.5, 0)))),
        ("/gain", "std_msgs/msg/Float64", series(3, lambda ty, t, i: ty.t["std_msgs/msg/Float64"](data=2.5 * i))),
        ("/tcp_tf", "geometry_msgs/msg/TransformStamped",
         series(3, lambda ty, t, i: ty.transform(t, "base", "tool0", (0, 0, i)))),
        ("/note", "std_msgs/msg/String", series(2, lambda ty, t, i: ty.t["std_msgs/msg/String"](data=f"n{i}"))),
    ]
    run = read_run(write_log(log_path(tmp_path, fmt), fmt, topics))
    by = {s.topic: s for s in run.streams}
    odom = by["/odom"]
    assert odom.role is Role.POSE  # Odometry preferred over TransformStamped and Pose
    np.testing.assert_array_equal(odom.position_m[:, 0], np.arange(5.0))
    assert odom.time_source == "header"
    assert (run.base_frame, run.tool_frame) == ("odom", "base_link")
    assert by["/bare_pose"].role is Role.OTHER
    np.testing.assert_allclose(by["/bare_pose"].values[0], [1, 0, 0, 0, 0, 0, 1])  # quaternion normalised
    assert by["/bare_pose"].time_source == "log"
    ft = by["/ft"]
    assert ft.role is Role.WRENCH and ft.time_source == "log"
    np.testing.assert_array_equal(ft.values[2], [2, 0, -1, 0, 0.5, 0])
    np.testing.assert_array_equal(by["/gain"].values[:, 0], [0, 2.5, 5])
    assert by["/gain"].columns == ("data",)
    tcp = by["/tcp_tf"]
    assert tcp.role is Role.OTHER and tcp.frame_id == "base"
    np.testing.assert_array_equal(tcp.position_m[:, 2], [0, 1, 2])
    assert [by["/note"].label_at(i) for i in range(2)] == ["n0", "n1"]


def tf_tree_topics(moving_child: str = "tool0") -> list[Topic]:
    """world -> base -> link1 -> <moving_child>, plus base -> camera; link1 turns 90° about z."""
    s = float(np.sqrt(0.5))

    def dyn(ty: Types, t: int, i: int) -> Any:
        return ty.tf([ty.transform(t, "base", "link1", (0, 0, 1.0), (0, 0, s, s)),
                      ty.transform(t, "link1", moving_child, (0.1 * i, 0, 0))])

    def static(ty: Types, t: int, i: int) -> Any:
        return ty.tf([ty.transform(0, "world", "base", (1.0, 0, 0)), ty.transform(0, "base", "camera", (0, 1, 0))])

    return [("/tf", "tf2_msgs/msg/TFMessage", series(6, dyn)),
            ("/tf_static", "tf2_msgs/msg/TFMessage", [(T0, static)])]


@pytest.mark.parametrize("fmt", FORMATS)
def test_tf_tool_frame_by_name_and_chain(tmp_path: Path, fmt: str) -> None:
    run = read_run(write_log(log_path(tmp_path, fmt), fmt, tf_tree_topics()))
    pose = run.pose
    assert pose.topic == "/tf" and pose.msg_type == "tf2_msgs/msg/TFMessage"
    assert (run.base_frame, run.tool_frame) == ("world", "tool0")
    # tool0 is 0.1*i along link1's x, which is base's y; base is 1 m along world x; link1 1 m up.
    np.testing.assert_allclose(pose.position_m, [[1.0, 0.1 * i, 1.0] for i in range(6)], atol=1e-12)
    note = next(n for n in run.notes if "tool frame 'tool0'" in n)
    assert "candidates: base, camera, link1, tool0" in note
    assert "world -> base -> link1 -> tool0" in note


def test_tf_leaf_when_no_name_looks_like_a_tool(tmp_path: Path) -> None:
    run = read_run(write_log(tmp_path / "log.mcap", "mcap", tf_tree_topics("wrist_3")))
    assert run.tool_frame == "wrist_3"
    assert any("deepest leaf" in n and "--tool-frame" in n for n in run.notes)


def test_tf_tool_frame_option_and_unknown_frame(tmp_path: Path) -> None:
    path = write_log(tmp_path / "log.mcap", "mcap", tf_tree_topics())
    run = read_run(path, ReadOptions(tool_frame="link1"))
    assert run.tool_frame == "link1"
    np.testing.assert_allclose(run.pose.position_m[0], [1.0, 0.0, 1.0])
    with pytest.raises(MissingStreamError, match=r"--tool-frame 'flange'.*child frames: base, camera, link1, tool0"):
        read_run(path, ReadOptions(tool_frame="flange"))


@pytest.mark.parametrize("fmt", FORMATS)
def test_log_time_fallback_when_header_stamps_are_zero(tmp_path: Path, fmt: str) -> None:
    topics: list[Topic] = [
        ("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped",
         series(5, lambda ty, t, i: ty.pose_stamped(0, "base", (i, 0, 0)), step_ns=3 * MS)),
        ("/robot/wrench", "geometry_msgs/msg/WrenchStamped",  # sim time from 0: far outside the log's range
         series(5, lambda ty, t, i: ty.wrench_stamped(1_000_000 + i * MS, "base", (0, 0, i)), step_ns=3 * MS)),
    ]
    run = read_run(write_log(log_path(tmp_path, fmt), fmt, topics))
    expected = T0 + np.arange(5) * 3 * MS
    assert run.pose.time_source == "log" and run.wrench.time_source == "log"
    np.testing.assert_array_equal(run.pose.t_ns, expected)
    np.testing.assert_array_equal(run.wrench.t_ns, expected)
    assert any("/robot/tcp_pose: header stamps are zero, log time used" in n for n in run.notes)
    assert any("/robot/wrench: header stamps are outside the recording's time range" in n for n in run.notes)


def test_header_stamps_preferred_over_log_time(tmp_path: Path) -> None:
    topics: list[Topic] = [("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped",
                            series(4, lambda ty, t, i: ty.pose_stamped(t - 2 * MS, "base", (i, 0, 0))))]
    run = read_run(write_log(tmp_path / "log.mcap", "mcap", topics))
    assert run.pose.time_source == "header"
    np.testing.assert_array_equal(run.pose.t_ns, T0 - 2 * MS + np.arange(4) * MS)


def two_pose_topics() -> list[Topic]:
    return [
        ("/arm/pose", "geometry_msgs/msg/PoseStamped", series(3, pose_at)),
        ("/arm/desired_pose", "geometry_msgs/msg/PoseStamped", series(3, pose_at)),
        ("/camera/pose", "geometry_msgs/msg/PoseStamped", series(3, pose_at)),
        ("/ft_sensor", "geometry_msgs/msg/WrenchStamped",
         series(3, lambda ty, t, i: ty.wrench_stamped(t, "base", (0, 0, 1)))),
    ]


@pytest.mark.parametrize("fmt", FORMATS)
def test_roles_by_type_and_name_and_overrides(tmp_path: Path, fmt: str) -> None:
    path = write_log(log_path(tmp_path, fmt), fmt, two_pose_topics())
    run = read_run(path)
    assert run.pose.topic == "/arm/pose"
    assert run.require(Role.CMD_POSE).topic == "/arm/desired_pose"
    assert run.wrench.topic == "/ft_sensor"
    assert any("/camera/pose: also looks like pose, but /arm/pose is used" in n for n in run.notes)
    run = read_run(path, ReadOptions(pose_topic="camera/pose", cmd_topic="/arm/pose"))
    assert run.pose.topic == "/camera/pose"
    assert run.require(Role.CMD_POSE).topic == "/arm/pose"
    assert {s.topic: s.role for s in run.streams}["/arm/desired_pose"] is Role.OTHER
    run = read_run(path, ReadOptions(tool_frame="tool0"))
    assert "--tool-frame tool0 ignored: the log has no TF (tf2_msgs/TFMessage) topic" in run.notes


def test_override_naming_a_missing_or_wrong_topic(tmp_path: Path) -> None:
    path = write_log(tmp_path / "log.mcap", "mcap", two_pose_topics())
    with pytest.raises(MissingStreamError, match=r"--pose-topic /robot/pose is not in the log \(topics: "
                                                 r"/arm/pose \(geometry_msgs/msg/PoseStamped\)"):
        read_run(path, ReadOptions(pose_topic="/robot/pose"))
    with pytest.raises(MissingStreamError, match=r"--wrench-topic /arm/pose is a geometry_msgs/msg/PoseStamped"):
        read_run(path, ReadOptions(wrench_topic="/arm/pose"))


@pytest.mark.parametrize("fmt", FORMATS)
def test_tool_frame_wrench_is_rotated_into_base(tmp_path: Path, fmt: str) -> None:
    s = float(np.sqrt(0.5))
    topics: list[Topic] = [
        ("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped",  # tool turned 90° about base z
         series(4, lambda ty, t, i: ty.pose_stamped(t, "base", (0, 0, 0), (0, 0, s, s)))),
        ("/robot/wrench", "geometry_msgs/msg/WrenchStamped",
         series(4, lambda ty, t, i: ty.wrench_stamped(t, "ft_sensor", (1, 0, 0), (0, 2, 0)))),
    ]
    path = write_log(log_path(tmp_path, fmt), fmt, topics)
    run = read_run(path)
    np.testing.assert_allclose(run.wrench.force_n, [[0, 1, 0]] * 4, atol=1e-12)
    np.testing.assert_allclose(run.wrench.torque_nm, [[-2, 0, 0]] * 4, atol=1e-12)
    assert run.wrench.frame_id == "base"
    # a frame that is neither the pose's base nor its tool frame, with no TF to tell: a warning names it
    assert any("its frame_id 'ft_sensor' is neither the pose's base frame 'base'" in w and "--wrench-frame" in w
               for w in run.read_warnings)
    kept = read_run(path, ReadOptions(wrench_frame="base"))
    np.testing.assert_array_equal(kept.wrench.force_n, [[1, 0, 0]] * 4)


def test_json_mcap_with_jsonschema_and_without_schema(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "json.mcap"
    with path.open("wb") as handle:
        writer = Writer(handle)
        writer.start(profile="", library="test")
        sid = writer.register_schema(name="geometry_msgs/PoseStamped", encoding="jsonschema",
                                     data=json.dumps({"type": "object"}).encode())
        pose_ch = writer.register_channel(topic="/pose", message_encoding="json", schema_id=sid)
        wid = writer.register_schema(name="geometry_msgs/msg/WrenchStamped", encoding="jsonschema", data=b"{}")
        wrench_ch = writer.register_channel(topic="/wrench", message_encoding="json", schema_id=wid)
        free_ch = writer.register_channel(topic="/free", message_encoding="json", schema_id=0)
        for i in range(3):
            t = T0 + i * MS
            stamp = {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}
            pose = {"header": {"stamp": stamp, "frame_id": "base"},
                    "pose": {"position": {"x": i, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}}
            wrench = {"header": {"stamp": stamp, "frame_id": "base"},
                      "wrench": {"force": {"x": 0, "y": 0, "z": -i}, "torque": {"x": 0, "y": 0, "z": 0}}}
            writer.add_message(pose_ch, log_time=0 if i == 0 else t, data=json.dumps(pose).encode(), publish_time=t)
            writer.add_message(wrench_ch, log_time=t, data=json.dumps(wrench).encode(), publish_time=t)
            writer.add_message(free_ch, log_time=t, data=b'{"a": 1}', publish_time=t)
        writer.add_metadata("recorder", {"robot": "panda"})
        writer.finish()
    run = read_run(path)
    np.testing.assert_array_equal(run.pose.position_m[:, 0], [0, 1, 2])
    np.testing.assert_array_equal(run.pose.t_ns, T0 + np.arange(3) * MS)  # header stamps, despite log time 0
    np.testing.assert_array_equal(run.wrench.force_n[:, 2], [0, -1, -2])
    free = next(s for s in run.streams if s.topic == "/free")
    assert free.role is Role.OTHER and len(free) == 3 and free.values.shape == (3, 0)
    assert dict(run.metadata) == {"recorder.robot": "panda"}


def test_other_types_are_listed_with_counts(tmp_path: Path) -> None:
    topics: list[Topic] = [
        ("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", series(3, pose_at)),
        ("/imu", "sensor_msgs/msg/Imu", series(7, lambda ty, t, i: ty.t["sensor_msgs/msg/Imu"](
            header=ty.header(t, "imu"), orientation=ty.quat((0, 0, 0, 1)), orientation_covariance=np.zeros(9),
            angular_velocity=ty.vec(0, 0, 0), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=ty.vec(0, 0, 0), linear_acceleration_covariance=np.zeros(9)))),
    ]
    run = read_run(write_log(tmp_path / "log.bag", "ros1bag", topics))
    imu = next(s for s in run.streams if s.topic == "/imu")
    assert (imu.role, imu.msg_type, len(imu), imu.columns) == (Role.OTHER, "sensor_msgs/msg/Imu", 7, ())
    np.testing.assert_array_equal(imu.t_ns, T0 + np.arange(7) * MS)


@pytest.mark.parametrize("compression", ["BZ2", "LZ4"])
def test_compressed_ros1_bag(tmp_path: Path, compression: str) -> None:
    from rosbags.rosbag1 import Writer as Writer1

    types = Types("ros1")
    path = tmp_path / "compressed.bag"
    writer = Writer1(path)
    writer.set_compression(getattr(Writer1.CompressionFormat, compression))
    with writer:
        conn = writer.add_connection("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", typestore=types.store)
        for i in range(50):
            t = T0 + i * MS
            writer.write(conn, t, bytes(types.store.serialize_ros1(pose_at(types, t, i), conn.msgtype)))
    run = read_run(path)
    np.testing.assert_allclose(run.pose.position_m[:, 0], 0.1 * np.arange(50))
    np.testing.assert_array_equal(run.pose.t_ns, T0 + np.arange(50) * MS)


def write_ros2_bag(path: Path, storage: str, start: int, n: int) -> None:
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    types = Types("cdr")
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    with Writer2(path, version=8, storage_plugin=plugin) as writer:
        writer.set_custom_data("deftrack.kp", "2,2,2")
        conn = writer.add_connection("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", typestore=types.store)
        for i in range(start, start + n):
            t = T0 + i * MS
            writer.write(conn, t, bytes(types.store.serialize_cdr(pose_at(types, t, i), conn.msgtype)))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_storage_and_split_bag(tmp_path: Path, storage: str) -> None:
    from ruamel.yaml import YAML

    first, second = tmp_path / "split", tmp_path / "part2"
    write_ros2_bag(first, storage, 0, 30)
    write_ros2_bag(second, storage, 30, 20)
    run = read_run(first)
    assert len(run.pose) == 30 and run.metadata["deftrack.kp"] == "2,2,2"
    # Make a split bag: move part 2's storage file in and list it in metadata.yaml, as rosbag2 does.
    yaml = YAML(typ="safe")
    meta = yaml.load((first / "metadata.yaml").read_text())
    meta2 = yaml.load((second / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    info = meta["rosbag2_bagfile_information"]
    extra = Path(meta2["relative_file_paths"][0])
    target = f"split_1{extra.suffix}"
    (second / extra.name).rename(first / target)
    info["relative_file_paths"].append(target)
    info["message_count"] += meta2["message_count"]
    info["topics_with_message_count"][0]["message_count"] += meta2["message_count"]
    info["duration"]["nanoseconds"] = 49 * MS
    with (first / "metadata.yaml").open("w") as handle:
        yaml.dump(meta, handle)
    run = read_run(first)
    np.testing.assert_array_equal(run.pose.t_ns, T0 + np.arange(50) * MS)
    np.testing.assert_allclose(run.pose.position_m[:, 0], 0.1 * np.arange(50))
    assert f"split bag: its 2 storage files split{extra.suffix}, {target} were read as one run" in run.notes


def test_tf_pose_is_written_back_as_pose_stamped(tmp_path: Path) -> None:
    from deftrack_cli.io import write_run

    run = read_run(write_log(tmp_path / "log.mcap", "mcap", tf_tree_topics()))
    again = read_run(write_run(run, tmp_path / "again.bag"))
    assert again.pose.topic == "/robot/tcp_pose" and again.pose.msg_type == "geometry_msgs/msg/PoseStamped"
    np.testing.assert_array_equal(again.pose.values, run.pose.values)
    assert (again.base_frame, again.tool_frame) == ("world", "tool0")


@pytest.mark.parametrize(("compression", "chunked"), [("NONE", True), ("LZ4", True), ("ZSTD", True), ("NONE", False)])
def test_mcap_chunk_variants(tmp_path: Path, compression: str, chunked: bool) -> None:
    from mcap.writer import CompressionType, Writer

    types = Types("cdr")
    path = tmp_path / "variant.mcap"
    msgdef, _ = types.store.generate_msgdef("geometry_msgs/msg/PoseStamped", ros_version=2)
    with path.open("wb") as handle:
        writer = Writer(handle, compression=getattr(CompressionType, compression), use_chunking=chunked,
                        chunk_size=2000)
        writer.start(profile="ros2", library="test")
        sid = writer.register_schema(name="geometry_msgs/msg/PoseStamped", encoding="ros2msg", data=msgdef.encode())
        cid = writer.register_channel(topic="/robot/tcp_pose", message_encoding="cdr", schema_id=sid)
        for i in range(300):
            t = T0 + i * MS
            raw = bytes(types.store.serialize_cdr(pose_at(types, t, i), "geometry_msgs/msg/PoseStamped"))
            writer.add_message(cid, log_time=t, publish_time=t, data=raw)
        writer.add_metadata("deftrack", {"deftrack.seed": "3"})
        writer.finish()
    run = read_run(path)
    np.testing.assert_array_equal(run.pose.t_ns, T0 + np.arange(300) * MS)
    np.testing.assert_allclose(run.pose.position_m[:, 0], 0.1 * np.arange(300))
    assert dict(run.metadata) == {"deftrack.seed": "3"}


def test_pose_rows_normalised_only_where_off_unit_across_blocks() -> None:
    from deftrack_cli.errors import DataError
    from deftrack_cli.io.ros_messages import _NORM_BLOCK_ROWS, _normalise_pose_rows

    values = np.zeros((2 * _NORM_BLOCK_ROWS + 10, 7))
    values[:, 6] = 1.0
    values[:, 0] = np.arange(len(values))
    assert _normalise_pose_rows("log", "/pose", values) is values  # all unit: the same array, no copy
    off = [5, _NORM_BLOCK_ROWS - 1, _NORM_BLOCK_ROWS, 2 * _NORM_BLOCK_ROWS + 9]  # both sides of each block edge
    scaled = values.copy()
    scaled[off, 3:7] = [0.0, 0.0, 2.0, 2.0]
    out = _normalise_pose_rows("log", "/pose", scaled)
    np.testing.assert_allclose(out[off, 3:7], np.tile([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], (len(off), 1)))
    untouched = np.setdiff1d(np.arange(len(values)), off)
    assert np.array_equal(out[untouched], values[untouched]) and np.array_equal(out[:, :3], values[:, :3])
    scaled[_NORM_BLOCK_ROWS + 3, 3:7] = 0.0
    with pytest.raises(DataError, match="1 zero quaternions"):
        _normalise_pose_rows("log", "/pose", scaled)
