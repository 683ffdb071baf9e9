"""Bad input to the ROS-side readers: one LogError / MissingStreamError sentence, never a traceback."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from deftrack_cli.errors import LogError, MissingStreamError
from deftrack_cli.io import read_run, write_run
from deftrack_cli.model import POSE_COLUMNS, POSE_UNITS, WRENCH_COLUMNS, WRENCH_UNITS, Role, Run, Stream

T0 = 1_700_000_000_000_000_000


def small_run(n: int = 5000, with_pose: bool = True) -> Run:
    rng = np.random.default_rng(5)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    streams = [Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t, rng.normal(size=(n, 6)),
                      WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base")]
    if with_pose:
        streams.insert(0, Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t,
                                 np.c_[rng.normal(size=(n, 3)), quat], POSE_COLUMNS, POSE_UNITS, frame_id="base"))
    return Run("memory", "sim", tuple(streams), base_frame="base")


@pytest.mark.parametrize("name", ["empty.mcap", "empty.bag"])
def test_empty_file(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    path.touch()
    with pytest.raises(LogError, match=r"empty\.(mcap|bag).*empty"):
        read_run(path)


def test_truncated_mcap_recovers_the_readable_part(tmp_path: Path) -> None:
    path = write_run(small_run(40_000), tmp_path / "full.mcap")  # several 1 MiB chunks
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    run = read_run(cut)
    note = next(n for n in run.notes if "is truncated" in n)
    assert "the rest is lost" in note and f"of {int(len(data) * 0.6)} bytes" in note
    assert f"the {len(run.pose) + len(run.wrench)} messages of its complete chunks were read" in note
    assert 0 < len(run.pose) < 40_000
    np.testing.assert_array_equal(run.pose.t_ns, T0 + np.arange(len(run.pose)) * 1_000_000)


def test_mcap_cut_before_any_message(tmp_path: Path) -> None:
    path = write_run(small_run(), tmp_path / "full.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:40])
    with pytest.raises(LogError, match=r"cut\.mcap: the MCAP file is truncated .*nothing could be recovered"):
        read_run(cut)


def test_truncated_bag_before_the_first_chunk(tmp_path: Path) -> None:
    path = write_run(small_run(40), tmp_path / "full.bag")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(LogError, match=r"reading .*cut\.bag: the ROS 1 bag is truncated before its first complete "
                                       r"chunk; nothing could be recovered"):
        read_run(cut)


def test_truncated_bag_recovers_complete_chunks(tmp_path: Path) -> None:
    path = write_run(small_run(40_000), tmp_path / "full.bag")
    data = path.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    run = read_run(cut)
    assert 0 < len(run.pose) < 40_000
    np.testing.assert_array_equal(run.pose.t_ns, T0 + np.arange(len(run.pose)) * 1_000_000)
    note = next(n for n in run.notes if "truncated" in n)
    assert f"the bag of {len(data) // 2} bytes is truncated" in note and "the rest is lost" in note


def test_not_a_bag_at_all(tmp_path: Path) -> None:
    path = tmp_path / "junk.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    with pytest.raises(LogError, match=r"junk\.bag"):
        read_run(path)


def test_directory_without_metadata(tmp_path: Path) -> None:
    (tmp_path / "notabag").mkdir()
    with pytest.raises(LogError, match=r"without metadata\.yaml"):
        read_run(tmp_path / "notabag")


def test_ros2_bag_with_missing_storage_file(tmp_path: Path) -> None:
    path = write_run(small_run(50), tmp_path / "bag2")
    for storage in path.glob("*.mcap"):
        storage.unlink()
    with pytest.raises(LogError, match=r"reading .*bag2: the ROS 2 bag cannot be opened"):
        read_run(path)


def test_ros2_bag_with_truncated_storage_recovers(tmp_path: Path) -> None:
    path = write_run(small_run(40_000), tmp_path / "bag2")
    storage = next(path.glob("*.mcap"))
    data = storage.read_bytes()
    storage.write_bytes(data[: len(data) // 2])
    run = read_run(path)
    assert 0 < len(run.pose) < 40_000
    assert any(f"{storage.name}: the MCAP file of" in n and "the rest is lost" in n for n in run.notes)


def test_ros2_bag_with_storage_cut_to_nothing(tmp_path: Path) -> None:
    path = write_run(small_run(50), tmp_path / "bag2")
    storage = next(path.glob("*.mcap"))
    storage.write_bytes(storage.read_bytes()[:30])
    with pytest.raises(LogError, match=r"reading .*\.mcap: the MCAP file is truncated"):
        read_run(path)


@pytest.mark.parametrize("name", ["nopose.mcap", "nopose.bag", "nopose_ros2"])
def test_missing_pose_says_which_option(tmp_path: Path, name: str) -> None:
    run = read_run(write_run(small_run(20, with_pose=False), tmp_path / name))
    assert run.wrench is not None
    with pytest.raises(MissingStreamError, match=r"no measured pose stream found; name it with --pose-topic"):
        _ = run.pose


def test_corrupted_message_bytes(tmp_path: Path) -> None:
    from mcap.writer import Writer

    from deftrack_cli.io.ros_objects import typestore

    path = tmp_path / "bad.mcap"
    msgdef, _ = typestore("cdr").generate_msgdef("geometry_msgs/msg/PoseStamped", ros_version=2)
    with path.open("wb") as handle:
        writer = Writer(handle)
        writer.start(profile="ros2", library="test")
        sid = writer.register_schema(name="geometry_msgs/msg/PoseStamped", encoding="ros2msg", data=msgdef.encode())
        cid = writer.register_channel(topic="/robot/tcp_pose", message_encoding="cdr", schema_id=sid)
        writer.add_message(cid, log_time=T0, data=b"\x00\x01\x00\x00\x01\x00", publish_time=T0)
        writer.finish()
    with pytest.raises(LogError, match=r"bad\.mcap: a message cannot be decoded"):
        read_run(path)


def test_bag_with_wrong_extension_is_sniffed(tmp_path: Path) -> None:
    path = write_run(small_run(10), tmp_path / "run.bag")
    other = tmp_path / "run.mcap"
    shutil.copy(path, other)
    run = read_run(other)
    assert run.format == "ros1bag" and len(run.pose) == 10


@pytest.mark.parametrize("name", ["neg.mcap", "neg.bag", "neg_ros2"])
def test_writers_refuse_times_before_1970(tmp_path: Path, name: str) -> None:
    from deftrack_cli.errors import OutputError

    run = small_run(10)
    pose = run.streams[0]
    shifted = Stream(pose.topic, pose.msg_type, pose.role, pose.t_ns - T0 - 5_000_000, pose.values, pose.columns,
                     pose.units, frame_id="base")
    with pytest.raises(OutputError, match=r"/robot/tcp_pose has timestamps before 1970"):
        write_run(run.with_streams([shifted]), tmp_path / name)
    assert not (tmp_path / name).exists()


def test_writer_library_error_is_an_output_error(tmp_path: Path) -> None:
    from deftrack_cli.errors import OutputError
    from deftrack_cli.io.rosbag2_writer import write_rosbag2

    (tmp_path / "exists").mkdir()
    with pytest.raises(OutputError, match=r"writing .*exists: the ROS 2 bag writer failed"):
        write_rosbag2(small_run(5), tmp_path / "exists")
