"""Frames done right: TF looked up like tf2, tf/tfMessage, wrench frames through /tf, inverted poses,
pose/wrench time offsets."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_ros_fields import MS, T0, header, log_path, pose_msg, store_with, write_bag

from deftrack_cli.io import read_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.tf_tree import Link, Tree, compose, invert, sample, slerp
from deftrack_cli.model import Role

TF1 = "tf/msg/tfMessage"
TF2 = "tf2_msgs/msg/TFMessage"
OMEGA = 2.0  # rad/s: link1 turns about base z


def transform(st: Any, t_ns: int, parent: str, child: str, p: tuple[float, float, float],
              q: tuple[float, float, float, float] = (0, 0, 0, 1)) -> Any:
    t = st.types
    vec = t["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2])
    rot = t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
    return t["geometry_msgs/msg/TransformStamped"](header=header(st, t_ns, parent), child_frame_id=child,
                                                   transform=t["geometry_msgs/msg/Transform"](translation=vec,
                                                                                              rotation=rot))


def turning(t_ns: int) -> tuple[float, float, float, float]:
    angle = OMEGA * (t_ns - T0) * 1e-9
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def wrench_msg(st: Any, t_ns: int, frame: str, f: tuple[float, float, float]) -> Any:
    t = st.types
    vec = t["geometry_msgs/msg/Vector3"]
    return t["geometry_msgs/msg/WrenchStamped"](header=header(st, t_ns, frame), wrench=t["geometry_msgs/msg/Wrench"](
        force=vec(x=f[0], y=f[1], z=f[2]), torque=vec(x=0.0, y=0.0, z=0.0)))


def test_slerp_invert_and_sampling() -> None:
    q0 = np.array([[0.0, 0, 0, 1]])
    q1 = np.array([[0.0, 0, math.sin(0.5), math.cos(0.5)]])  # 1 rad about z
    np.testing.assert_allclose(slerp(q0, q1, np.array([0.25])), [[0, 0, math.sin(0.125), math.cos(0.125)]])
    np.testing.assert_allclose(slerp(q0, -q1, np.array([0.5])), [[0, 0, math.sin(0.25), math.cos(0.25)]])  # short arc
    pose = np.array([[1.0, 2.0, 3.0, 0.0, 0.0, math.sin(0.5), math.cos(0.5)]])
    np.testing.assert_allclose(compose(pose, invert(pose)), [[0, 0, 0, 0, 0, 0, 1]], atol=1e-15)
    link = Link("b", "a", np.array([0, 10], np.int64), np.array([[0.0, 0, 0, 0, 0, 0, 1], [1.0, 0, 0, 0, 0, 0, 1]]),
                "/tf", False)
    values, outside = sample(link, np.array([-5, 0, 4, 10, 20], np.int64))
    np.testing.assert_allclose(values[:, 0], [0, 0, 0.4, 1, 1])
    assert outside == 2
    tree = Tree({"b": link})
    assert tree.lookup("a", "b", np.array([5], np.int64)) is not None and tree.lookup("a", "zz", np.array([5])) is None


@pytest.mark.parametrize("msg_type", [TF1, TF2])
def test_tf_interpolated_per_stamp_statics_timeless(tmp_path: Path, msg_type: str) -> None:
    """base -> link1 turns at 100 Hz; link1 -> tool moves at 1 kHz; tool -> probe is a 'static' on /tf stamped
    0.5 s ahead (an old static_transform_publisher); world -> base on /tf_static."""
    store = store_with("ros1", {TF1: "geometry_msgs/TransformStamped[] transforms\n"} if msg_type == TF1 else {})
    tf_cls = store.types[msg_type]

    def dynamic(st: Any, t_ns: int, i: int) -> Any:
        items = [transform(st, t_ns, "link1", "tool", (0.1 + 0.001 * i, 0.0, 0.0))]
        if i % 10 == 0:
            items.append(transform(st, t_ns, "base", "link1", (0.0, 0.0, 1.0), turning(t_ns)))
        if i % 20 == 0:
            items.append(transform(st, t_ns + 500 * MS, "tool", "probe", (0.0, 0.0, -0.2)))
        return tf_cls(transforms=items)

    def static(st: Any, t_ns: int, i: int) -> Any:
        return tf_cls(transforms=[transform(st, 0, "world", "base", (5.0, 0.0, 0.0))])

    path = write_bag(tmp_path / "tf.bag", "ros1bag", store, [("/tf", msg_type, 101, dynamic),
                                                            ("/tf_static", msg_type, 1, static)])
    run = read_run(path, ReadOptions(tool_frame="probe"))
    pose = run.pose
    assert pose.topic == "/tf" and pose.msg_type == msg_type
    assert (run.base_frame, run.tool_frame) == ("world", "probe")
    np.testing.assert_array_equal(pose.t_ns, T0 + np.arange(101) * MS)  # the tool link's stamps, not +0.5 s
    angle = OMEGA * np.arange(101) * 1e-3  # link1 interpolated between its 10 ms samples
    reach = 0.1 + 0.001 * np.arange(101)
    expected = np.column_stack([5.0 + reach * np.cos(angle), reach * np.sin(angle), np.full(101, 1.0 - 0.2)])
    np.testing.assert_allclose(pose.position_m, expected, atol=1e-12)
    assert any("tool -> probe never changes over its 6 messages, stamped up to 0.500 s after their log time; taken "
               "as a static transform" in n for n in run.notes)
    assert any("static links held at any time: probe, base" in n for n in run.notes)
    auto = read_run(path)  # no --tool-frame: a moving frame, never the static probe or /tf_static
    assert auto.tool_frame == "tool" and auto.pose.topic == "/tf"


def test_constant_tf_is_no_pose(tmp_path: Path) -> None:
    store = store_with("ros1", {})

    def tf(st: Any, t_ns: int, i: int) -> Any:
        return st.types[TF2](transforms=[transform(st, t_ns, "base", "tool0", (0.0, 0.0, 0.5))])

    path = write_bag(tmp_path / "still.bag", "ros1bag", store, [("/tf_static", TF2, 1, tf), ("/tf", TF2, 5, tf)])
    run = read_run(path)
    assert run.get(Role.POSE) is None
    assert any("no TF transform changes over the log" in n for n in run.notes)
    asked = read_run(path, ReadOptions(tool_frame="tool0"))
    np.testing.assert_allclose(asked.pose.position_m, [[0, 0, 0.5]] * 5)


def test_wrench_frame_resolved_through_tf(tmp_path: Path) -> None:
    """The F/T sensor frame hangs off the flange (turned 90° about z); the pose is the flange's in base."""
    s = math.sqrt(0.5)
    store = store_with("ros1", {})

    def tf(st: Any, t_ns: int, i: int) -> Any:
        return st.types[TF2](transforms=[transform(st, t_ns, "base", "flange", (0.5, 0.0, 0.3), turning(t_ns)),
                                         transform(st, t_ns, "flange", "ft_sensor", (0, 0, 0.05), (0, 0, s, s))])

    def pose(st: Any, t_ns: int, i: int) -> Any:
        return st.types["geometry_msgs/msg/PoseStamped"](header=header(st, t_ns, "base"),
                                                         pose=pose_msg(st, (0.5, 0, 0.3), turning(t_ns)))

    def pose_no_frame(st: Any, t_ns: int, i: int) -> Any:
        return st.types["geometry_msgs/msg/PoseStamped"](header=header(st, t_ns, ""),
                                                         pose=pose_msg(st, (0.5, 0, 0.3), turning(t_ns)))

    def ft(st: Any, t_ns: int, i: int) -> Any:
        return wrench_msg(st, t_ns, "ft_sensor", (1.0, 0.0, 0.0))

    topics = [("/tf", TF2, 50, tf), ("/tcp", "geometry_msgs/msg/PoseStamped", 50, pose),
              ("/ft", "geometry_msgs/msg/WrenchStamped", 50, ft)]
    run = read_run(write_bag(tmp_path / "a.bag", "ros1bag", store, topics, step_ns=10 * MS))
    angle = OMEGA * np.arange(50) * 0.01 + math.pi / 2  # sensor x = flange y = base direction at angle
    np.testing.assert_allclose(run.wrench.force_n, np.column_stack([np.cos(angle), np.sin(angle), np.zeros(50)]),
                               atol=1e-12)
    assert any("its frame_id 'ft_sensor' rotated into the pose's base frame 'base' through /tf" in n for n in run.notes)
    assert not run.read_warnings
    topics[1] = ("/tcp", "geometry_msgs/msg/PoseStamped", 50, pose_no_frame)
    rooted = read_run(write_bag(tmp_path / "b.bag", "ros1bag", store, topics, step_ns=10 * MS))
    np.testing.assert_allclose(rooted.wrench.force_n, run.wrench.force_n, atol=1e-12)
    assert any("into the TF root 'base', because the pose /tcp does not name its frame" in w
               for w in rooted.read_warnings)
    chosen = read_run(write_bag(tmp_path / "c.bag", "ros1bag", store, topics, step_ns=10 * MS),
                      ReadOptions(wrench_frame="base"))
    np.testing.assert_array_equal(chosen.wrench.force_n, [[1, 0, 0]] * 50)


def test_inverted_transform_detected_or_forced(tmp_path: Path) -> None:
    """An iiwa publishing the base in the tool frame (frame_id tool_link_ee, child iiwa_link_0)."""
    store = store_with("ros1", {})
    s = math.sqrt(0.5)
    tool_in_base = np.array([[0.6, 0.1 * i, 0.2, 0.0, 0.0, s, s] for i in range(5)])
    base_in_tool = invert(tool_in_base)

    def inverted(st: Any, t_ns: int, i: int) -> Any:
        v = base_in_tool[i]
        return transform(st, t_ns, "tool_link_ee", "iiwa_link_0", (v[0], v[1], v[2]), (v[3], v[4], v[5], v[6]))

    def ft(st: Any, t_ns: int, i: int) -> Any:
        return wrench_msg(st, t_ns, "tool_link_ee", (1.0, 0.0, 0.0))

    path = write_bag(tmp_path / "inv.bag", "ros1bag", store, [
        ("/tool_link_ee_pose", "geometry_msgs/msg/TransformStamped", 5, inverted),
        ("/cartesian_wrench_tool", "geometry_msgs/msg/WrenchStamped", 5, ft)])
    run = read_run(path)
    np.testing.assert_allclose(run.pose.values, tool_in_base, atol=1e-12)
    assert (run.base_frame, run.tool_frame) == ("iiwa_link_0", "tool_link_ee")
    assert any("inverted ('iiwa_link_0' -> 'tool_link_ee'" in n and "named like a robot base" in n for n in run.notes)
    np.testing.assert_allclose(run.wrench.force_n, [[0, 1, 0]] * 5, atol=1e-12)  # tool frame, turned 90° about z

    def plain(st: Any, t_ns: int, i: int) -> Any:
        return st.types["geometry_msgs/msg/PoseStamped"](header=header(st, t_ns, "base"),
                                                         pose=pose_msg(st, tuple(base_in_tool[i, :3]),
                                                                       tuple(base_in_tool[i, 3:])))

    forced_path = write_bag(tmp_path / "plain.bag", "ros1bag", store, [
        ("/pose", "geometry_msgs/msg/PoseStamped", 5, plain)])
    assert not any("inverted" in n for n in read_run(forced_path).notes)
    forced = read_run(forced_path, ReadOptions(invert_pose=True))
    np.testing.assert_allclose(forced.pose.values, tool_in_base, atol=1e-12)
    assert any("because --invert-pose" in n for n in forced.notes)


def test_pose_wrench_offset_is_a_warning(tmp_path: Path) -> None:
    store = store_with("ros1", {})

    def pose(st: Any, t_ns: int, i: int) -> Any:  # stamped 0.5 s ahead of the wrench
        return st.types["geometry_msgs/msg/PoseStamped"](header=header(st, t_ns + 500 * MS, "base"),
                                                         pose=pose_msg(st, (0.0, 0.0, 0.01 * i), (0, 0, 0, 1)))

    def ft(st: Any, t_ns: int, i: int) -> Any:
        return wrench_msg(st, t_ns, "base", (0.0, 0.0, 1.0))

    topics = [("/pose", "geometry_msgs/msg/PoseStamped", 200, pose),
              ("/ft", "geometry_msgs/msg/WrenchStamped", 200, ft)]
    run = read_run(write_bag(log_path(tmp_path, "ros1bag"), "ros1bag", store, topics, step_ns=10 * MS))
    (warning,) = run.read_warnings
    assert warning.startswith("the pose /pose starts 0.500 s after and ends 0.500 s after the wrench /ft: their "
                              "stamps look offset")
