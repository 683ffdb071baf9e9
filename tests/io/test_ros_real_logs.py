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
