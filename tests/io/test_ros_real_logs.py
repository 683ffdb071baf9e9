"""Real recordings from other groups (../shared/real_logs): they load, or say what is missing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deftrack_cli.errors import MissingStreamError
from deftrack_cli.io import read_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.model import Role

# The team rule is parents[1].parent from a file in tests/; this file is one level deeper (tests/io/).
REAL = Path(__file__).resolve().parents[2].parent / "shared" / "real_logs"

pytestmark = [pytest.mark.real_logs,
              pytest.mark.skipif(not REAL.is_dir(), reason=f"real recordings not found at {REAL}")]


def test_pr2_2010_bag_with_roslib_header_loads() -> None:
    bag = next((REAL / "pr2_2010_bag").glob("*.bag"))
    run = read_run(bag)
    assert run.format == "ros1bag"
    streams = {s.topic: s for s in run.streams}
    assert set(streams) == {"r_arm_controller/state", "l_arm_controller/state"}
    assert len(streams["r_arm_controller/state"]) == 721 and len(streams["l_arm_controller/state"]) == 720
    state = streams["r_arm_controller/state"]
    assert state.msg_type == "pr2_controllers_msgs/msg/JointTrajectoryControllerState"
    assert state.role is Role.OTHER
    assert 7.0 < state.duration_s < 7.5
    with pytest.raises(MissingStreamError, match=r"joints_2010.*no measured pose stream found; name it with "
                                                 r"--pose-topic"):
        _ = run.pose


def test_json_mcap_loads_tf_pose_joint_states_and_metadata() -> None:
    path = next((REAL / "json_mcap").glob("*.mcap"))
    run = read_run(path)
    assert run.format == "mcap"
    topics = {s.topic: s for s in run.streams}
    assert {"/tf", "/tf_static", "/joint_states", "/robot_state", "/action", "/vr_controller",
            "/robot_description"} <= set(topics)
    joints = run.require(Role.JOINT_STATES)
    assert len(joints) == 4 and "fr3_joint1/position" in joints.columns
    assert joints.time_source == "header"
    # its /tf only ever holds two identity transforms (world -> base -> fr3_link0): no tool pose from TF
    assert run.get(Role.POSE) is None
    assert any("no TF transform changes over the log" in n and "--tool-frame" in n for n in run.notes)
    pose = read_run(path, ReadOptions(tool_frame="fr3_link0")).pose  # asked for: the chain as it is
    assert pose.topic == "/tf"
    assert np.all(pose.t_ns > 1_700_000_000 * 10**9)  # the messages with time 0 were not used as stamps
    assert run.metadata["recording_metadata.robot_type"] == "franka"
    assert any("log time 0" in n for n in run.notes)
    assert topics["/robot_state"].fields[:4] == ("joint_positions[]", "joint_velocities[]", "joint_efforts[]",
                                                 "cartesian_position[]")
    assert run.get(Role.WRENCH) is None
    assert 0 < run.end_ns - run.start_ns < 5 * 10**9  # the messages at log time 0 do not stretch the 2 s recording


def test_franka_state_is_pose_and_wrench() -> None:
    from typer.testing import CliRunner

    from deftrack_cli.cli.app import app

    bag = REAL / "franka_state" / "calib_0108.bag"
    result = CliRunner().invoke(app, ["info", str(bag), "--json"])
    assert result.exit_code == 0, result.output
    import json

    desc = json.loads(result.stdout)
    topic = "/franka_state_controller/franka_states"
    assert desc["roles"]["pose"] == desc["roles"]["wrench"] == topic
    assert (desc["base_frame"], desc["tool_frame"]) == ("O", "EE")
    assert [s["role"] for s in desc["streams"] if s["topic"] == topic] == ["pose", "wrench"]
    run = read_run(bag)
    assert len(run.pose) == len(run.wrench) == 32
    np.testing.assert_allclose(run.pose.position_m[0], [0.43783, 0.00017, 0.94066], atol=1e-5)  # O_T_EE[12:15]
    camera = next(s for s in run.streams if s.topic == "/camera/color/camera_info")
    assert "K[9]" in camera.fields


def test_abb_push_custom_cartesian_log_and_tf_frames() -> None:
    bag = REAL / "abb_push" / "Test_st_1.bag"
    run = read_run(bag, ReadOptions(pose_topic="/robot2_CartesianLog:x,y,z,qx,qy,qz,q0", units={"position": "mm"}))
    pose = run.pose
    assert pose.topic == "/robot2_CartesianLog" and len(pose) == 476
    np.testing.assert_allclose(pose.position_m[0], [0.360, -0.300, 0.217])
    # the ATI sensor's frame link_ft resolved through /tf into its root (the pose names no frame: a warning)
    assert any("its frame_id 'link_ft' rotated through /tf" in w and "TF root 'map'" in w for w in run.read_warnings)
    # through /tf to the probe: the future-dated static links do not move the pose's stamps
    tf = read_run(bag, ReadOptions(pose_topic="/tf", tool_frame="link_probe"))
    assert abs(int(tf.pose.t_ns[0]) - int(tf.wrench.t_ns[0])) < 50_000_000
    assert not any("stamps look offset" in w for w in tf.read_warnings)
    assert any("link_ft -> link_probe never changes" in n and "0.500 s after their log time" in n for n in tf.notes)
    assert any("rotated into the pose's base frame 'map' through /tf" in n for n in tf.notes)


def test_iiwa_forearm_inverted_transform() -> None:
    run = read_run(REAL / "iiwa_forearm" / "forearm_r2.bag")
    assert (run.base_frame, run.tool_frame) == ("iiwa_link_0", "tool_link_ee")
    assert any("inverted ('iiwa_link_0' -> 'tool_link_ee'" in n for n in run.notes)
    from deftrack_cli.io.tf_tree import compose

    raw = read_run(REAL / "iiwa_forearm" / "forearm_r2.bag", ReadOptions(pose_topic="/tool_link_ee_pose:transform"))
    assert not any("inverted" in n for n in raw.notes)  # fields as they are
    identity = compose(raw.pose.values, run.pose.values)
    np.testing.assert_allclose(identity, np.tile([0, 0, 0, 0, 0, 0, 1.0], (len(identity), 1)), atol=1e-9)
    assert any("rotated from the tool frame into the base frame" in n for n in run.notes)
