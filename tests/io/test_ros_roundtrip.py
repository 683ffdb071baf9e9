"""Round trips Run -> MCAP / ROS 1 bag / ROS 2 bag writer -> read_run for every type the writers emit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deftrack_cli.io import read_run, write_run
from deftrack_cli.model import (
    PHASE_LABELS,
    POSE_COLUMNS,
    POSE_UNITS,
    VECTOR_COLUMNS,
    WRENCH_COLUMNS,
    WRENCH_UNITS,
    Role,
    Run,
    Stream,
)

FORMATS = {"mcap": "run.mcap", "ros1bag": "run.bag", "ros2bag": "run_ros2"}
T0 = 1_700_000_000_123_456_789

SIM_METADATA = {
    "deftrack.robot_stiffness_n_per_m": "1000,1000,1000",
    "deftrack.kp": "1,1,1",
    "deftrack.scenario": "sponge",
    "deftrack.seed": "7",
    "deftrack.note": "ünïcode, \"quotes\" and = signs",
}


def unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1)[:, None]


def full_run(n: int = 200) -> Run:
    rng = np.random.default_rng(3)
    t = T0 + np.cumsum(rng.integers(1, 3_000_000, size=n)).astype(np.int64)
    t2 = t + 250_000
    pose = Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t,
                  np.c_[rng.normal(size=(n, 3)), unit_quaternions(rng, n)], POSE_COLUMNS, POSE_UNITS, frame_id="base")
    cmd = Stream("/robot/cmd_pose", "geometry_msgs/msg/PoseStamped", Role.CMD_POSE, t2,
                 np.c_[rng.normal(size=(n, 3)), unit_quaternions(rng, n)], POSE_COLUMNS, POSE_UNITS, frame_id="base")
    wrench = Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t2,
                    rng.normal(size=(n, 6)) * 10, WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base")
    joints = Stream("/robot/joint_states", "sensor_msgs/msg/JointState", Role.JOINT_STATES, t,
                    rng.normal(size=(n, 6)),
                    ("a1/position", "a1/velocity", "a1/effort", "a2/position", "a2/velocity", "a2/effort"),
                    ("rad", "rad/s", "N·m", "rad", "rad/s", "N·m"))
    stiffness = Stream("/deftrack/truth/stiffness", "geometry_msgs/msg/Vector3Stamped", Role.TRUTH_STIFFNESS, t,
                       rng.uniform(100, 5000, size=(n, 3)), VECTOR_COLUMNS, ("N/m",) * 3)
    damping = Stream("/deftrack/truth/damping", "geometry_msgs/msg/Vector3Stamped", Role.TRUTH_DAMPING, t,
                     rng.uniform(1, 50, size=(n, 3)), VECTOR_COLUMNS, ("N·s/m",) * 3)
    phase = Stream("/deftrack/truth/phase", "std_msgs/msg/String", Role.TRUTH_PHASE, t,
                   np.minimum(np.arange(n) * 4 // n, 3)[:, None].astype(float), ("label",), ("",), labels=PHASE_LABELS)
    scalar = Stream("/controller/gain", "std_msgs/msg/Float64", Role.OTHER, t, rng.normal(size=(n, 1)), ("data",),
                    ("",))
    vector = Stream("/controller/error", "geometry_msgs/msg/Vector3Stamped", Role.OTHER, t, rng.normal(size=(n, 3)),
                    VECTOR_COLUMNS, ("", "", ""), frame_id="tcp")
    text = Stream("/operator/event", "std_msgs/msg/String", Role.OTHER, t[:3], np.array([[0.0], [1.0], [0.0]]),
                  ("label",), ("",), labels=("start", "stop"))
    return Run("memory", "sim", (pose, cmd, wrench, joints, stiffness, damping, phase, scalar, vector, text),
               base_frame="base", tool_frame="tcp", metadata=SIM_METADATA)


def assert_same_streams(original: Run, read: Run) -> None:
    by_topic = {s.topic: s for s in read.streams}
    for s in original.streams:
        got = by_topic[s.topic]
        assert got.msg_type == s.msg_type, s.topic
        assert got.role is s.role, s.topic
        np.testing.assert_array_equal(got.t_ns, s.t_ns)
        assert got.t_ns.dtype == np.int64
        if s.labels:
            assert [got.label_at(i) for i in range(len(got))] == [s.label_at(i) for i in range(len(s))]
        else:
            np.testing.assert_array_equal(got.values, s.values)
        assert got.columns == s.columns, s.topic
        assert got.units == s.units, s.topic
        assert got.frame_id == s.frame_id, s.topic
    assert len(read.streams) == len(original.streams)


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_roundtrip_every_written_type(tmp_path: Path, fmt: str) -> None:
    run = full_run()
    path = write_run(run, tmp_path / FORMATS[fmt])
    read = read_run(path)
    assert read.format == fmt
    assert_same_streams(run, read)
    assert dict(read.metadata) == SIM_METADATA
    assert (read.base_frame, read.tool_frame) == ("base", "tcp")
    assert read.pose.time_source == "header"
    assert read.get(Role.TRUTH_PHASE) is not None
    assert read.get(Role.TRUTH_PHASE).labels[:4] == PHASE_LABELS  # type: ignore[union-attr]
    assert any("base frame" in n for n in read.notes)


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_roundtrip_without_metadata_or_frames(tmp_path: Path, fmt: str) -> None:
    rng = np.random.default_rng(0)
    t = T0 + np.arange(20, dtype=np.int64) * 1_000_000
    pose = Stream("csv:pose", "csv", Role.POSE, t, np.c_[rng.normal(size=(20, 3)), unit_quaternions(rng, 20)],
                  POSE_COLUMNS, POSE_UNITS)
    run = Run("memory.csv", "csv", (pose,))
    read = read_run(write_run(run, tmp_path / FORMATS[fmt]))
    assert dict(read.metadata) == {}
    assert read.pose.topic == "/robot/tcp_pose"  # a CSV stream name is not a ROS topic: canonical name used
    np.testing.assert_array_equal(read.pose.values, pose.values)


stamps = st.lists(st.integers(min_value=1, max_value=2**31 * 1_000_000_000 - 1), min_size=1, max_size=40,
                  unique=True).map(sorted)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@pytest.mark.parametrize("fmt", list(FORMATS))
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(t_ns=stamps, data=st.data())
def test_roundtrip_property(tmp_path_factory: pytest.TempPathFactory, fmt: str, t_ns: list[int],
                            data: st.DataObject) -> None:
    n = len(t_ns)
    wrench_values = np.array(data.draw(st.lists(st.lists(finite, min_size=6, max_size=6), min_size=n, max_size=n)))
    positions = np.array(data.draw(st.lists(st.lists(finite, min_size=3, max_size=3), min_size=n, max_size=n)))
    raw_q = np.array(data.draw(st.lists(st.lists(st.floats(0.1, 10), min_size=4, max_size=4), min_size=n,
                                        max_size=n)))
    quat = raw_q / np.linalg.norm(raw_q, axis=1)[:, None]
    t = np.array(t_ns, dtype=np.int64)
    pose = Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t, np.c_[positions, quat],
                  POSE_COLUMNS, POSE_UNITS, frame_id="base")
    wrench = Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t, wrench_values,
                    WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base")
    run = Run("memory", "sim", (pose, wrench), base_frame="base", metadata={"k": data.draw(st.text(max_size=20))})
    path = tmp_path_factory.mktemp("prop") / FORMATS[fmt]
    read = read_run(write_run(run, path))
    assert_same_streams(run, read)
    assert dict(read.metadata) == dict(run.metadata)


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_standard_tools_read_what_we_write(tmp_path: Path, fmt: str) -> None:
    """rosbags' AnyReader (embedded definitions) deserializes every message the writers emit."""
    from rosbags.highlevel import AnyReader

    run = full_run(20)
    path = write_run(run, tmp_path / FORMATS[fmt])
    seen: dict[str, int] = {}
    with AnyReader([path]) as reader:
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
            header = getattr(msg, "header", None)
            if header is not None:
                assert header.stamp.sec * 1_000_000_000 + header.stamp.nanosec == t_ns
    assert seen["/robot/joint_states"] == 20 and seen["/deftrack/truth/phase"] == 20
    assert seen["/operator/event"] == 3


def test_mcap_ros2_decodes_our_mcap(tmp_path: Path) -> None:
    """The mcap_ros2 decoder (what Foxglove-style tools use) reads our schemas and messages."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = write_run(full_run(10), tmp_path / "run.mcap")
    with path.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        decoded = {ch.topic: msg for _, ch, _, msg in reader.iter_decoded_messages()}
        assert [m.name for m in reader.iter_metadata()] == ["deftrack"]
        summary = reader.get_summary()
    assert summary is not None
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert decoded["/deftrack/truth/phase"].data == "D"
    assert list(decoded["/robot/joint_states"].name) == ["a1", "a2"]
    assert decoded["/robot/wrench"].header.frame_id == "base"
