"""Fields of any message whose definition the log embeds: ``--pose-topic TOPIC:FIELDS``, FrankaState,
PoseArray, the numeric fields ``info`` lists, and the CSV-only options refused for a bag.

Custom types are registered in a fresh rosbags typestore and written with rosbags' writers; the
column-wise reader (:mod:`deftrack_cli.io.ros_fields`) is checked against rosbags' own
deserialisation of the same bytes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from deftrack_cli.cli.app import app
from deftrack_cli.errors import ConfigError, DataError, MissingStreamError
from deftrack_cli.io import read_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.fast.batches import Packed
from deftrack_cli.io.ros_fields import FieldError, numeric_fields, parse_definition, read_binary, read_json
from deftrack_cli.io.ros_select import parse_topic_option
from deftrack_cli.model import Role

T0 = 1_700_000_000_000_000_000
MS = 1_000_000

ITEM = "string name\nfloat64 value\nint32[2] pair\n"
CUSTOM = ("std_msgs/Header header\nstring label\nfloat64[16] T\nfloat32 f\nint16[] counts\ngeometry_msgs/Pose pose\n"
          "test_msgs/Item[] items\nuint8[] blob\nbool flag\n")
FRANKA = ("std_msgs/Header header\nfloat64[7] q\nfloat64[6] K_F_ext_hat_K\nfloat64[6] O_F_ext_hat_K\n"
          "float64[16] O_T_EE\nfloat64 time\nuint8 ROBOT_MODE_MOVE=2\nuint8 robot_mode\n")
CARTESIAN_LOG = "string date\nstring time\nfloat64 timeStamp\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 q0\n" \
                "float64 qx\nfloat64 qy\nfloat64 qz\n"


def store_with(encoding: str, defs: dict[str, str]) -> Any:
    """A fresh typestore (ROS 1 Noetic or ROS 2 Humble) with the custom types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if encoding == "ros1" else Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    if "tf2_msgs/msg/TFMessage" not in store.fielddefs:  # Noetic's store has no tf2_msgs
        defs = {"tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n", **defs}
    for name, text in defs.items():
        types |= get_types_from_msg(text, name)
    store.register(types)
    return store


def header(store: Any, t_ns: int, frame: str = "") -> Any:
    stamp = store.types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    cls = store.types["std_msgs/msg/Header"]
    if "seq" in cls.__dataclass_fields__:
        return cls(seq=7, stamp=stamp, frame_id=frame)
    return cls(stamp=stamp, frame_id=frame)


def pose_msg(store: Any, p: Sequence[float], q: Sequence[float]) -> Any:
    t = store.types
    return t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                       orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))


Make = Callable[[Any, int, int], Any]  # (store, t_ns, i) -> message


def write_bag(path: Path, fmt: str, store: Any, topics: Sequence[tuple[str, str, int, Make]],
              step_ns: int = MS, first: int = 0) -> Path:
    """Write ``n`` messages per topic (log time T0 + i step, i from ``first``) as a ROS 1 bag, an MCAP (ros2msg
    schemas) or a ROS 2 bag; the definitions embedded are the typestore's."""
    encoding = "ros1" if fmt == "ros1bag" else "cdr"
    serialize = store.serialize_ros1 if encoding == "ros1" else store.serialize_cdr
    msgs = sorted(((T0 + i * step_ns, k, i) for k, (_, _, n, _) in enumerate(topics)
                   for i in range(first, first + n)))
    if fmt == "mcap":
        from mcap.writer import Writer

        with path.open("wb") as handle:
            writer = Writer(handle)
            writer.start(profile="ros2", library="test")
            ids = []
            for topic, msg_type, _, _ in topics:
                text, _ = store.generate_msgdef(msg_type, ros_version=2)
                sid = writer.register_schema(name=msg_type, encoding="ros2msg", data=text.encode())
                ids.append(writer.register_channel(topic=topic, message_encoding="cdr", schema_id=sid))
            for t_ns, k, i in msgs:
                writer.add_message(ids[k], log_time=t_ns, publish_time=t_ns,
                                   data=bytes(serialize(topics[k][3](store, t_ns, i), topics[k][1])))
            writer.finish()
        return path
    if fmt == "ros1bag":
        from rosbags.rosbag1 import Writer as Writer1

        with Writer1(path) as bag:
            conns = [bag.add_connection(topic, msg_type, typestore=store) for topic, msg_type, _, _ in topics]
            for t_ns, k, i in msgs:
                bag.write(conns[k], t_ns, bytes(serialize(topics[k][3](store, t_ns, i), topics[k][1])))
        return path
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as bag2:
        conns = [bag2.add_connection(topic, msg_type, typestore=store) for topic, msg_type, _, _ in topics]
        for t_ns, k, i in msgs:
            bag2.write(conns[k], t_ns, bytes(serialize(topics[k][3](store, t_ns, i), topics[k][1])))
    return path


def log_path(tmp_path: Path, fmt: str) -> Path:
    return tmp_path / {"mcap": "log.mcap", "ros1bag": "log.bag", "ros2bag": "log_ros2"}[fmt]


FORMATS = ("ros1bag", "mcap", "ros2bag")


def custom_message(store: Any, t_ns: int, i: int) -> Any:
    """Strings, sequences and nested sequences whose lengths vary with i: several wire layouts."""
    t = store.types
    items = [t["test_msgs/msg/Item"](name="n" * (j + i % 3), value=10.0 * i + j, pair=np.array([i, -j], np.int32))
             for j in range(i % 3)]
    return t["test_msgs/msg/Custom"](
        header=header(store, t_ns, "base"), label="x" * (i % 5), T=np.arange(16, dtype=np.float64) + i,
        f=np.float32(0.5 * i), counts=np.arange(i % 4, dtype=np.int16), pose=pose_msg(store, (i, 2.0, 3.0),
                                                                                       (0, 0, 0, 1)),
        items=items, blob=np.zeros(200 * (i % 2), np.uint8), flag=bool(i % 2))


@pytest.mark.parametrize("encoding", ["ros1", "cdr"])
def test_binary_fields_match_rosbags_over_varying_layouts(encoding: str) -> None:
    store = store_with(encoding, {"test_msgs/msg/Item": ITEM, "test_msgs/msg/Custom": CUSTOM})
    serialize = store.serialize_ros1 if encoding == "ros1" else store.serialize_cdr
    msgs = [custom_message(store, T0 + i * MS, i) for i in range(60)]
    raws = [bytes(serialize(m, "test_msgs/msg/Custom")) for m in msgs]
    text, _ = store.generate_msgdef("test_msgs/msg/Custom", ros_version=1 if encoding == "ros1" else 2)
    defn = parse_definition("test_msgs/msg/Custom", text, "ros1msg" if encoding == "ros1" else "ros2msg", encoding)
    # two batches, the first of mixed lengths: the reader groups by length and by layout
    pieces = [Packed.from_bytes(raws[:37]), Packed.from_bytes(raws[37:])]
    out = read_binary(pieces, defn, encoding, ["T[12]", "f", "pose.position", "T"])
    assert out.names[:5] == ("T[12]", "f", "pose.position.x", "pose.position.y", "pose.position.z")
    assert out.has_stamp and out.frame_id == "base"
    for i, msg in enumerate(msgs):
        expected = [msg.T[12], msg.f, msg.pose.position.x, msg.pose.position.y, msg.pose.position.z, *msg.T]
        np.testing.assert_array_equal(out.values[i], expected)
        assert out.stamp_ns[i] == T0 + i * MS
    # a field inside a sequence of messages, where the first message has that element
    firsts = [i for i in range(60) if i % 3 == 2]
    some = read_binary([Packed.from_bytes([raws[i] for i in firsts])], defn, encoding, ["items[1].value",
                                                                                        "items[1].pair"])
    np.testing.assert_array_equal(some.values, [[10.0 * i + 1, i, -1] for i in firsts])
    with pytest.raises(FieldError, match="no numeric field 'T\\[16\\]'"):
        read_binary(pieces, defn, encoding, ["T[16]"])
    with pytest.raises(FieldError, match="values in some messages"):  # counts[] changes length
        read_binary(pieces, defn, encoding, ["counts"])
    with pytest.raises(FieldError, match="shorter than its definition"):
        read_binary([Packed.from_bytes([raws[1][:30]])], defn, encoding, ["f"])
    fields = numeric_fields(defn)
    assert fields[:4] == ["T[16]", "f", "counts[]", "pose.position.x"]
    assert "items[].value" in fields and "items[].pair[2]" in fields
    assert not any(f.startswith(("header", "blob", "flag", "label")) for f in fields)


def test_json_fields_and_schema_listing() -> None:
    schema = {"type": "object", "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "cartesian_position": {"type": "array", "items": {"type": "number"}}, "gripper": {"type": "number"},
        "name": {"type": "string"}}}
    defn = parse_definition("x.State", json.dumps(schema), "jsonschema", "json")
    assert numeric_fields(defn) == ["cartesian_position[]", "gripper"]
    msgs = [{"timestamp": {"sec": 5, "nsec": i}, "cartesian_position": [i, 2, 3, 0, 0, 0.5], "gripper": 1}
            for i in range(3)]
    out = read_json(msgs, ["cartesian_position"])
    assert out.names == tuple(f"cartesian_position[{i}]" for i in range(6))
    np.testing.assert_array_equal(out.stamp_ns, [5_000_000_000, 5_000_000_001, 5_000_000_002])
    np.testing.assert_array_equal(out.values[:, 0], [0, 1, 2])


def test_topic_option_grammar() -> None:
    assert parse_topic_option("/a", "--pose-topic", Role.POSE) == ("/a", None)
    _, spec = parse_topic_option("/a:x,y,z,qx,qy,qz,q0", "--pose-topic", Role.POSE)
    assert spec is not None and spec.paths == ("x", "y", "z", "qx", "qy", "qz", "q0") and not any(spec.keys)
    _, spec = parse_topic_option("/a:T:row-major", "--pose-topic", Role.POSE)
    assert spec is not None and spec.layout == "row-major"
    _, spec = parse_topic_option("/poses:2", "--pose-topic", Role.POSE)
    assert spec is not None and spec.paths == ("poses[2]",)
    _, spec = parse_topic_option("/ft:fx=f.x,fy=f.y,fz=f.z", "--wrench-topic", Role.WRENCH)
    assert spec is not None and spec.keys == ("fx", "fy", "fz")
    for bad, match in (("/a:", "name the fields"), ("/a:x,,y", "name the fields"), (":x", "no topic"),
                       ("/a:T:diagonal", "not a matrix layout"), ("/a:q=x", "unknown key 'q'"),
                       ("/a:x=a,b", "every field a key")):
        with pytest.raises(ConfigError, match=match):
            parse_topic_option(bad, "--pose-topic", Role.POSE)
    with pytest.raises(ConfigError, match="an index selects a pose"):
        parse_topic_option("/ft:3", "--wrench-topic", Role.WRENCH)


def _matrix(p: Sequence[float], yaw: float, column_major: bool) -> list[float]:
    c, s = math.cos(yaw), math.sin(yaw)
    m = np.array([[c, -s, 0, p[0]], [s, c, 0, p[1]], [0, 0, 1, p[2]], [0, 0, 0, 1]])
    return list((m.T if column_major else m).reshape(-1))


def franka_message(store: Any, t_ns: int, i: int) -> Any:
    return store.types["franka_msgs/msg/FrankaState"](
        header=header(store, t_ns), q=np.zeros(7), K_F_ext_hat_K=np.array([9.0, 9, 9, 0, 0, 0]),
        O_F_ext_hat_K=np.array([0.0, 0, -i, 0.1, 0, 0]), O_T_EE=np.array(_matrix((0.5, 0.01 * i, 0.3), 0.1 * i, True)),
        time=0.001 * i, robot_mode=2)


@pytest.mark.parametrize("fmt", FORMATS)
def test_franka_state_is_pose_and_wrench(tmp_path: Path, fmt: str) -> None:
    encoding = "ros1" if fmt == "ros1bag" else "cdr"
    store = store_with(encoding, {"franka_msgs/msg/FrankaState": FRANKA})
    path = write_bag(log_path(tmp_path, fmt), fmt, store,
                     [("/franka_state_controller/franka_states", "franka_msgs/msg/FrankaState", 6, franka_message)])
    run = read_run(path)
    pose, wrench = run.pose, run.wrench
    assert pose.topic == wrench.topic == "/franka_state_controller/franka_states"
    assert (run.base_frame, run.tool_frame) == ("O", "EE")
    np.testing.assert_allclose(pose.position_m, [[0.5, 0.01 * i, 0.3] for i in range(6)], atol=1e-15)
    yaw = 2 * np.arctan2(pose.quaternion_xyzw[:, 2], pose.quaternion_xyzw[:, 3])
    np.testing.assert_allclose(yaw, 0.1 * np.arange(6), atol=1e-12)
    np.testing.assert_array_equal(wrench.force_n[:, 2], -np.arange(6.0))  # O_F_ext_hat_K, not K_F_ext_hat_K
    np.testing.assert_array_equal(pose.t_ns, T0 + np.arange(6) * MS)
    assert any("FrankaState read as pose from O_T_EE and wrench from O_F_ext_hat_K" in n for n in run.notes)
    assert any("read column-major" in n for n in run.notes)
    assert any("base frame, because its frame_id 'O' is the pose's base frame" in n for n in run.notes)
    # another field as the wrench, the 4x4 read from the values
    other = read_run(path, ReadOptions(wrench_topic="/franka_state_controller/franka_states:K_F_ext_hat_K"))
    np.testing.assert_array_equal(other.wrench.force_n[:, 0], np.full(6, 9.0))
    assert other.pose.topic == "/franka_state_controller/franka_states"


@pytest.mark.parametrize("fmt", ["ros1bag", "mcap"])
def test_custom_message_pose_in_mm_and_its_errors(tmp_path: Path, fmt: str) -> None:
    encoding = "ros1" if fmt == "ros1bag" else "cdr"
    store = store_with(encoding, {"robot_comm/msg/robot_CartesianLog": CARTESIAN_LOG})
    s = math.sqrt(0.5)

    def log(st: Any, t_ns: int, i: int) -> Any:
        return st.types["robot_comm/msg/robot_CartesianLog"](date="2015-08-14", time="03:26:16", timeStamp=983.0 + i,
                                                             x=360.0 + i, y=-300.0, z=217.0, q0=s, qx=0.0, qy=0.0,
                                                             qz=s)

    def ft(st: Any, t_ns: int, i: int) -> Any:
        t = st.types
        vec = t["geometry_msgs/msg/Vector3"]
        return t["geometry_msgs/msg/WrenchStamped"](header=header(st, t_ns, ""), wrench=t["geometry_msgs/msg/Wrench"](
            force=vec(x=0.0, y=0.0, z=-1.0 * i), torque=vec(x=0.0, y=0.0, z=0.0)))

    path = write_bag(log_path(tmp_path, fmt), fmt, store, [("/robot2_CartesianLog", "robot_comm/msg/robot_CartesianLog",
                                                            5, log), ("/ft", "geometry_msgs/msg/WrenchStamped", 5, ft)])
    plain = read_run(path)
    assert plain.get(Role.POSE) is None
    listed = next(st for st in plain.streams if st.topic == "/robot2_CartesianLog")
    assert listed.fields == ("timeStamp", "x", "y", "z", "q0", "qx", "qy", "qz")
    spec = "/robot2_CartesianLog:x,y,z,qx,qy,qz,q0"
    run = read_run(path, ReadOptions(pose_topic=spec, units={"position": "mm"}))
    np.testing.assert_allclose(run.pose.position_m, [[0.360 + 0.001 * i, -0.3, 0.217] for i in range(5)])
    np.testing.assert_allclose(run.pose.quaternion_xyzw[0], [0, 0, s, s])
    assert run.pose.time_source == "log"  # the message has no header
    assert any("x, y, z in mm, converted to m" in n for n in run.notes)
    assert any("quaternion x, y, z, w from qx, qy, qz, q0" in n for n in run.notes)
    # without --units: the size of the numbers is called out
    metres = read_run(path, ReadOptions(pose_topic=spec))
    assert any(n.startswith("warning: pose /robot2_CartesianLog: positions reach") and "--units position=mm" in n
               for n in metres.notes)
    with pytest.raises(MissingStreamError, match=r"robot_CartesianLog.*name the fields to read: --pose-topic "
                                                 r"/robot2_CartesianLog:FIELDS \(numeric fields: timeStamp, x, y"):
        read_run(path, ReadOptions(pose_topic="/robot2_CartesianLog"))
    with pytest.raises(MissingStreamError, match=r"no numeric field 'w'.*numeric fields: timeStamp"):
        read_run(path, ReadOptions(pose_topic="/robot2_CartesianLog:x,y,z,qx,qy,qz,w"))
    with pytest.raises(ConfigError, match="the fields give 2 values"):
        read_run(path, ReadOptions(pose_topic="/robot2_CartesianLog:x,y"))
    with pytest.raises(ConfigError, match="--units: 'kg' is not a unit of length"):
        read_run(path, ReadOptions(pose_topic=spec, units={"position": "kg"}))
    keyed = read_run(path, ReadOptions(pose_topic="/robot2_CartesianLog:x=x,y=y,z=z,qw=q0,qx=qx,qy=qy,qz=qz",
                                       units={"position": "mm"}))
    np.testing.assert_allclose(keyed.pose.values, run.pose.values)


@pytest.mark.parametrize("fmt", FORMATS)
def test_fields_of_a_recording_in_parts(tmp_path: Path, fmt: str) -> None:
    """--pose-topic TOPIC:FIELDS reaches every part's reader: split files given as paths, a folder of splits,
    one storage file of a ROS 2 bag beside its metadata.yaml."""
    encoding = "ros1" if fmt == "ros1bag" else "cdr"
    store = store_with(encoding, {"robot_comm/msg/robot_CartesianLog": CARTESIAN_LOG})

    def log(st: Any, t_ns: int, i: int) -> Any:
        return st.types["robot_comm/msg/robot_CartesianLog"](date="", time="", timeStamp=float(i), x=360.0 + i,
                                                             y=-300.0, z=217.0, q0=1.0, qx=0.0, qy=0.0, qz=0.0)

    suffix = {"ros1bag": ".bag", "mcap": ".mcap", "ros2bag": ""}[fmt]
    folder = tmp_path / "splits"
    folder.mkdir()
    parts = [write_bag(folder / f"log_{k}{suffix}", fmt, store,
                       [("/robot2_CartesianLog", "robot_comm/msg/robot_CartesianLog", 5, log)], first=5 * k)
             for k in range(2)]
    options = ReadOptions(pose_topic="/robot2_CartesianLog:x,y,z,qx,qy,qz,q0", units={"position": "mm"})
    expected = [[0.360 + 0.001 * i, -0.3, 0.217] for i in range(10)]
    runs = [read_run(parts, options)]
    if fmt != "ros2bag":
        runs.append(read_run(folder, options))
    for run in runs:
        np.testing.assert_allclose(run.pose.position_m, expected)
        assert any(n.startswith("read as one log from 2 parts") for n in run.notes)
    if fmt == "ros2bag":  # a storage file beside the metadata.yaml that lists it: that file, under the bag
        storage = next(parts[1].glob("*.mcap"))
        alone = read_run(storage, options)
        np.testing.assert_allclose(alone.pose.position_m, expected[5:])


def test_csv_only_options_refused_for_a_bag(tmp_path: Path) -> None:
    store = store_with("ros1", {"franka_msgs/msg/FrankaState": FRANKA})
    path = write_bag(tmp_path / "log.bag", "ros1bag", store,
                     [("/franka_states", "franka_msgs/msg/FrankaState", 3, franka_message)])
    for options, match in ((ReadOptions(columns={"x": "PosX"}), "--columns maps the columns of a CSV file, but this "
                                                                 "is a ROS 1 bag"),
                           (ReadOptions(rate_hz=100.0), "--rate is for CSV files"),
                           (ReadOptions(units={"position": "mm"}), "--units converts CSV columns"),
                           (ReadOptions(units={"time": "ms"}, pose_topic="/franka_states:O_T_EE"), "--units time")):
        with pytest.raises(ConfigError, match=match):
            read_run(path, options)
    result = CliRunner().invoke(app, ["info", str(path), "--columns", "x=PosX"])
    assert result.exit_code == 1 and result.output.count("error:") == 1 and "Traceback" not in result.output


def test_matrix_layouts_found_given_or_refused(tmp_path: Path) -> None:
    store = store_with("ros1", {"test_msgs/msg/M": "std_msgs/Header header\nfloat64[16] m\nfloat64[16] r\n"
                                                    "float64[16] z\nfloat64[6] rpy\n"})

    def msg(st: Any, t_ns: int, i: int) -> Any:
        return st.types["test_msgs/msg/M"](header=header(st, t_ns, "base"),
                                           m=np.array(_matrix((0.1, 0.2, 0.3 + i), 0.5, False)),
                                           r=np.array(_matrix((0.1, 0.2, 0.3), 0.5, True)),
                                           z=np.array(_matrix((0, 0, 0), 0.5, False)),
                                           rpy=np.array([1.0, 2, 3, 0, 0, 90.0]))

    path = write_bag(tmp_path / "m.bag", "ros1bag", store, [("/m", "test_msgs/msg/M", 3, msg)])
    row = read_run(path, ReadOptions(pose_topic="/m:m"))
    np.testing.assert_allclose(row.pose.position_m[2], [0.1, 0.2, 2.3])
    assert any("read row-major because its entries 12, 13, 14, 15 are 0, 0, 0, 1" in n for n in row.notes)
    col = read_run(path, ReadOptions(pose_topic="/m:r"))
    np.testing.assert_allclose(col.pose.values[0], row.pose.values[0], atol=1e-15)
    with pytest.raises(DataError, match="not a homogeneous transform in column-major order"):
        read_run(path, ReadOptions(pose_topic="/m:m:column-major"))
    with pytest.raises(ConfigError, match="add :column-major or :row-major"):
        read_run(path, ReadOptions(pose_topic="/m:z"))
    given = read_run(path, ReadOptions(pose_topic="/m:z:row-major"))
    np.testing.assert_allclose(given.pose.quaternion_xyzw[0], [0, 0, math.sin(0.25), math.cos(0.25)])
    rpy = read_run(path, ReadOptions(pose_topic="/m:rpy", units={"position": "mm", "angle": "deg"}))
    np.testing.assert_allclose(rpy.pose.values[0], [0.001, 0.002, 0.003, 0, 0, s := math.sqrt(0.5), s])
    assert any("roll, pitch, yaw = rpy[3:6] in deg" in n for n in rpy.notes)


@pytest.mark.parametrize("fmt", FORMATS)
def test_pose_array_by_index(tmp_path: Path, fmt: str) -> None:
    encoding = "ros1" if fmt == "ros1bag" else "cdr"
    store = store_with(encoding, {})

    def poses(st: Any, t_ns: int, i: int) -> Any:
        return st.types["geometry_msgs/msg/PoseArray"](header=header(st, t_ns, "world"), poses=[
            pose_msg(st, (k, i, 0), (0, 0, 0, 1)) for k in range(3)])

    path = write_bag(log_path(tmp_path, fmt), fmt, store, [("/markers", "geometry_msgs/msg/PoseArray", 4, poses)])
    run = read_run(path, ReadOptions(pose_topic="/markers:2"))
    np.testing.assert_array_equal(run.pose.position_m, [[2, i, 0] for i in range(4)])
    assert run.base_frame == "world"
    with pytest.raises(MissingStreamError, match="pick one of its poses with --pose-topic /markers:INDEX"):
        read_run(path, ReadOptions(pose_topic="/markers"))
    with pytest.raises(MissingStreamError, match="no numeric field 'poses\\[3\\]'"):
        read_run(path, ReadOptions(pose_topic="/markers:3"))


def test_info_lists_fields_and_franka_roles(tmp_path: Path) -> None:
    store = store_with("ros1", {"franka_msgs/msg/FrankaState": FRANKA,
                                "robot_comm/msg/robot_CartesianLog": CARTESIAN_LOG})

    def log(st: Any, t_ns: int, i: int) -> Any:
        return st.types["robot_comm/msg/robot_CartesianLog"](date="", time="", timeStamp=0.0, x=1.0, y=2.0, z=3.0,
                                                             q0=1.0, qx=0.0, qy=0.0, qz=0.0)

    path = write_bag(tmp_path / "log.bag", "ros1bag", store, [
        ("/franka_states", "franka_msgs/msg/FrankaState", 3, franka_message),
        ("/cart", "robot_comm/msg/robot_CartesianLog", 3, log)])
    result = CliRunner().invoke(app, ["info", str(path), "--json"])
    assert result.exit_code == 0, result.output
    desc = json.loads(result.stdout)
    assert desc["roles"]["pose"] == desc["roles"]["wrench"] == "/franka_states"
    cart = next(s for s in desc["streams"] if s["topic"] == "/cart")
    assert cart["fields"] == ["timeStamp", "x", "y", "z", "q0", "qx", "qy", "qz"]
    text = CliRunner().invoke(app, ["info", str(path)]).stdout
    assert "/cart: timeStamp, x, y, z, q0, qx, qy, qz" in text
    assert "frames     base: O   tool: EE" in text


def test_franka_ros2_robot_state_with_stamped_messages(tmp_path: Path) -> None:
    """franka_ros2's FrankaRobotState carries the pose and wrench as PoseStamped / WrenchStamped."""
    store = store_with("cdr", {"franka_msgs/msg/FrankaRobotState": "std_msgs/Header header\n"
                               "geometry_msgs/PoseStamped o_t_ee\ngeometry_msgs/WrenchStamped o_f_ext_hat_k\n"})

    def state(st: Any, t_ns: int, i: int) -> Any:
        t = st.types
        vec = t["geometry_msgs/msg/Vector3"]
        return t["franka_msgs/msg/FrankaRobotState"](
            header=header(st, t_ns, "fr3_link0"),
            o_t_ee=t["geometry_msgs/msg/PoseStamped"](header=header(st, t_ns, "fr3_link0"),
                                                     pose=pose_msg(st, (0.3, 0.0, 0.5 - 0.001 * i), (1, 0, 0, 0))),
            o_f_ext_hat_k=t["geometry_msgs/msg/WrenchStamped"](header=header(st, t_ns, "fr3_link0"),
                                                              wrench=t["geometry_msgs/msg/Wrench"](
                                                                  force=vec(x=0.0, y=0.0, z=float(i)),
                                                                  torque=vec(x=0.0, y=0.0, z=0.0))))

    run = read_run(write_bag(tmp_path / "fr3.mcap", "mcap", store,
                             [("/franka_robot_state_broadcaster/robot_state", "franka_msgs/msg/FrankaRobotState", 4,
                               state)]))
    np.testing.assert_allclose(run.pose.position_m[:, 2], 0.5 - 0.001 * np.arange(4))
    np.testing.assert_allclose(run.pose.quaternion_xyzw[0], [1, 0, 0, 0])
    np.testing.assert_array_equal(run.wrench.force_n[:, 2], np.arange(4.0))
    assert run.base_frame == "fr3_link0"
    assert any("read as pose from o_t_ee.pose and wrench from o_f_ext_hat_k.wrench" in n for n in run.notes)
