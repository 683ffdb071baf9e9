"""Pose from joint states and a URDF (deftrack_cli.io.kinematics), and real robots' logs in: a simulated press
read back from its joint states alone, and re-encoded as franka_msgs/FrankaState only."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sim_helpers import fast_config
from typer.testing import CliRunner

from deftrack_cli.analysis import estimate_run
from deftrack_cli.cli.app import app
from deftrack_cli.errors import ConfigError, MissingStreamError
from deftrack_cli.io import read_run, write_run
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.kinematics import forward_kinematics, load_urdf, urdf_path
from deftrack_cli.model import Role, Run
from deftrack_cli.sim.loop import SimParams, simulate

ROBOTS = ("kuka_iiwa", "franka_panda")


def _matrix(quat_xyzw: Any) -> Any:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(quat_xyzw).as_matrix()


def pybullet_frames(name: str, q: Any) -> tuple[Any, Any, list[str]]:
    """The tip pose composed in double precision from pybullet's own parse of the URDF (its joint frames relative
    to the parent's inertial frame, the inertial frames, the joint axes), and pybullet's getLinkState of it."""
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(urdf_path(name)), useFixedBase=True, physicsClientId=cid)
        infos = [pb.getJointInfo(body, j, physicsClientId=cid) for j in range(pb.getNumJoints(body,
                                                                                          physicsClientId=cid))]
        robot = load_urdf(name)
        tip, _ = robot.default_tip()
        by_child = {info[12].decode(): j for j, info in enumerate(infos)}
        chain = [by_child[joint.child] for joint in robot.chain(tip)]
        movable = [j for j in chain if infos[j][2] != pb.JOINT_FIXED]
        composed, single = [], []
        for row in q:
            for j, value in zip(movable, row, strict=True):
                pb.resetJointState(body, j, float(value), physicsClientId=cid)
            rot, pos = np.eye(3), np.zeros(3)
            for j in chain:
                info = infos[j]
                parent = info[16]
                inertial = pb.getDynamicsInfo(body, parent, physicsClientId=cid)
                pos = pos + rot @ np.array(inertial[3])  # the parent's inertial frame in its link frame
                rot = rot @ _matrix(inertial[4])
                pos = pos + rot @ np.array(info[14])  # the joint frame in the parent's inertial frame; pybullet
                rot = rot @ _matrix(info[15]).T  # reports that rotation inverted (joint -> parent inertial)
                if info[2] == pb.JOINT_REVOLUTE:
                    axis = np.array(info[13])
                    angle = float(row[movable.index(j)])
                    rot = rot @ _matrix(np.append(axis * math.sin(angle / 2), math.cos(angle / 2)))
                elif info[2] == pb.JOINT_PRISMATIC:
                    pos = pos + rot @ (np.array(info[13]) * float(row[movable.index(j)]))
            composed.append(pos)
            single.append(pb.getLinkState(body, chain[-1], computeForwardKinematics=1, physicsClientId=cid)[4])
        return np.array(composed), np.array(single), [infos[j][1].decode() for j in movable]
    finally:
        pb.disconnect(cid)


@pytest.mark.parametrize("name", ROBOTS)
def test_forward_kinematics_matches_pybullet(name: str) -> None:
    robot = load_urdf(name)
    tip, why = robot.default_tip()
    chain = robot.chain(tip)
    movable = [j.name for j in chain if j.kind != "fixed"]
    assert len(movable) == 7
    q = np.random.default_rng(4).uniform(-1.5, 1.5, (40, 7))
    position, rotation = forward_kinematics(chain, q)
    composed, single, names = pybullet_frames(name, q)
    assert names == movable
    # pybullet's own parse of the URDF, composed in double precision
    np.testing.assert_allclose(position, composed, rtol=0, atol=1e-9)
    # pybullet's getLinkState is single precision (its values are all float32-representable): ~15 float32 ulps
    np.testing.assert_allclose(position, single, rtol=0, atol=2e-7)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", rotation, rotation), np.tile(np.eye(3), (40, 1, 1)),
                               atol=1e-12)
    if name == "franka_panda":
        assert tip == "panda_hand" and "branches into panda_grasptarget, panda_leftfinger, panda_rightfinger" in why
    else:
        assert tip == "lbr_iiwa_link_7" and why == "the end of the URDF's chain"


def test_urdf_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file, and not one of the bundled names"):
        load_urdf("ur5")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='a'/><link name='b'/><joint name='j' type='planar'><parent link='a'/>"
                   "<child link='b'/></joint></robot>")
    with pytest.raises(ConfigError, match="of type 'planar'"):
        load_urdf(str(bad))
    bad.write_text("not xml")
    with pytest.raises(ConfigError, match="is not a readable URDF"):
        load_urdf(str(bad))
    two = tmp_path / "two.urdf"
    two.write_text("<robot><link name='a'/><link name='b'/></robot>")
    with pytest.raises(ConfigError, match="expected one root link, found 2"):
        load_urdf(str(two))


# ------------------------------------------------------------------------------------ simulated press

@pytest.fixture(scope="module")
def press(tmp_path_factory: pytest.TempPathFactory) -> tuple[Run, Path]:
    """A 6 s press with joint states at 1 kHz and a noise-free measured TCP position (so that forward
    kinematics of the joint states can be compared with it sample by sample)."""
    config = fast_config(**{"sim.position_noise_m": 0.0})
    run = simulate(SimParams(scenario="press", duration_s=6.0, seed=2, config=config, joint_state_rate_hz=1000.0))
    path = write_run(run, tmp_path_factory.mktemp("press") / "press.mcap")
    return read_run(path), path


def _stiffness(run: Run) -> tuple[float, float]:
    summary = estimate_run(run, fast_config()).summary
    axis = summary["axes"]["z"]
    return float(axis["final_stiffness_n_per_m"]), float(axis["per_contact"][0]["stiffness_n_per_m"])


def test_simulate_records_tool_and_joint_state_rate(press: tuple[Run, Path]) -> None:
    run, _ = press
    joints = run.require(Role.JOINT_STATES)
    assert len(joints) == len(run.pose) == 6000
    assert run.metadata["deftrack.urdf"] == "kuka_iiwa"
    assert run.metadata["deftrack.tool_link"] == "lbr_iiwa_link_7"
    assert [float(v) for v in run.metadata["deftrack.tool_offset_xyz_m"].split(",")] == [0.0, 0.0, 0.045 + 0.1]
    with pytest.raises(ConfigError, match=r"--joint-state-rate 2000.*joint_states_rate_hz must be in"):
        simulate(SimParams(duration_s=1.0, joint_state_rate_hz=2000.0))


def test_pose_from_joint_states_of_a_simulated_press(press: tuple[Run, Path], tmp_path: Path) -> None:
    full, _ = press
    measured = full.pose
    without = Run(full.source, full.format, tuple(s for s in full.streams if s.topic != "/robot/tcp_pose"),
                  full.base_frame, full.tool_frame, full.metadata)
    path = write_run(without, tmp_path / "joints_only.bag")
    run = read_run(path, ReadOptions(urdf="kuka_iiwa"))
    pose = run.pose
    np.testing.assert_array_equal(pose.t_ns, measured.t_ns)
    # pybullet reports the TCP in single precision: forward kinematics in double is within ~0.1 µm of it
    assert float(np.abs(pose.position_m - measured.position_m).max()) < 1e-6
    dots = np.abs(np.einsum("ij,ij->i", pose.quaternion_xyzw, measured.quaternion_xyzw))
    assert float((1.0 - dots).max()) < 1e-9
    assert any("forward kinematics of" in n and "'lbr_iiwa_link_7' (the log's metadata (deftrack.tool_link), with "
               "its tool offset xyz (0, 0, 0.145) m" in n for n in run.notes)
    k_full, per_full = _stiffness(full)
    k_fk, per_fk = _stiffness(run)
    assert abs(k_fk / k_full - 1.0) < 0.01 and abs(per_fk / per_full - 1.0) < 0.01
    # the same through the CLI, and the errors
    result = CliRunner().invoke(app, ["info", str(path), "--urdf", "kuka_iiwa", "--json"])
    assert result.exit_code == 0, result.output
    with pytest.raises(MissingStreamError, match="have no position of panda_joint1"):
        read_run(path, ReadOptions(urdf="franka_panda"))
    with pytest.raises(ConfigError, match=r"--tip-link flange: .* has no such link"):
        read_run(path, ReadOptions(urdf="kuka_iiwa", tip_link="flange"))
    with pytest.raises(ConfigError, match="--tip-link names a link of the URDF given with --urdf"):
        read_run(path, ReadOptions(tip_link="lbr_iiwa_link_7"))
    flange = read_run(path, ReadOptions(urdf="kuka_iiwa", tip_link="lbr_iiwa_link_7")).pose
    np.testing.assert_allclose(np.linalg.norm(flange.position_m - pose.position_m, axis=1), 0.145, atol=1e-12)


FRANKA = ("std_msgs/Header header\nfloat64[7] q\nfloat64[7] dq\nfloat64[6] K_F_ext_hat_K\nfloat64[6] O_F_ext_hat_K\n"
          "float64[16] O_T_EE\nfloat64[16] O_T_EE_d\nfloat64 time\nuint8 robot_mode\n")


def test_press_reencoded_as_franka_state(press: tuple[Run, Path], tmp_path: Path) -> None:
    """Only franka_msgs/FrankaState at 1 kHz (pose in O_T_EE, column-major; wrench in O_F_ext_hat_K): the
    same contact stiffness as the original log within 0.5 %."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    from scipy.spatial.transform import Rotation

    full, _ = press
    pose, wrench = full.pose, full.wrench
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(FRANKA, "franka_msgs/msg/FrankaState"))
    state, header_t, time_t = (store.types[n] for n in ("franka_msgs/msg/FrankaState", "std_msgs/msg/Header",
                                                        "builtin_interfaces/msg/Time"))
    matrices = np.tile(np.eye(4), (len(pose), 1, 1))
    matrices[:, 0:3, 0:3] = Rotation.from_quat(pose.quaternion_xyzw).as_matrix()
    matrices[:, 0:3, 3] = pose.position_m
    column_major = matrices.transpose(0, 2, 1).reshape(-1, 16)
    at = np.searchsorted(wrench.t_ns, pose.t_ns).clip(0, len(wrench) - 1)
    path = tmp_path / "franka.bag"
    with Writer(path) as bag:
        conn = bag.add_connection("/franka_state_controller/franka_states", "franka_msgs/msg/FrankaState",
                                  typestore=store)
        for i, t_ns in enumerate(pose.t_ns.tolist()):
            msg = state(header=header_t(seq=i, stamp=time_t(sec=t_ns // 10**9, nanosec=t_ns % 10**9),
                                        frame_id="panda_link0"),
                        q=np.zeros(7), dq=np.zeros(7), K_F_ext_hat_K=np.zeros(6), O_F_ext_hat_K=wrench.values[at[i]],
                        O_T_EE=column_major[i], O_T_EE_d=column_major[i], time=i * 1e-3, robot_mode=2)
            bag.write(conn, t_ns, store.serialize_ros1(msg, "franka_msgs/msg/FrankaState"))
    result = CliRunner().invoke(app, ["info", str(path), "--json"])
    assert result.exit_code == 0, result.output
    import json

    desc = json.loads(result.stdout)
    assert desc["roles"]["pose"] == desc["roles"]["wrench"] == "/franka_state_controller/franka_states"
    assert (desc["base_frame"], desc["tool_frame"]) == ("panda_link0", "EE")
    franka = read_run(path)
    np.testing.assert_allclose(franka.pose.position_m, pose.position_m, atol=1e-15)
    k_full, per_full = _stiffness(full)
    k_franka, per_franka = _stiffness(franka)
    assert abs(k_franka / k_full - 1.0) < 0.005 and abs(per_franka / per_full - 1.0) < 0.005
