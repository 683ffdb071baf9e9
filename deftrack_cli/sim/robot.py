"""The torque-controlled KUKA iiwa in pybullet: the only module that imports pybullet.

The robot runs the Cartesian impedance law of eqs. (4)-(5) at the physics rate (1 kHz):

    τ = Jᵀ(q)·(−K·Δx − D·ẋ) + g(q) + C(q, q̇)·q̇ + N(q)·(−d_ns·q̇)

with Δx = x − x⁰ (position and a small-angle orientation error), g + C·q̇ from pybullet's inverse
dynamics at zero acceleration, and N = I − Jᵀ·(J·Jᵀ)⁻¹·J the null-space projector.  pybullet's
default velocity motors are disabled (VELOCITY_CONTROL with force 0) and its hidden joint and link
damping is set to zero, so that the only dissipation is the one the controller commands.

pybullet pitfalls handled here: calculateJacobian / calculateInverseDynamics get plain Python lists
(numpy arrays crash the process) covering every movable joint.

Speed (issue 4): pybullet's own calls are most of a 1 kHz step, so the world keeps them few.  The
iiwa's joint limits are not given to pybullet's constraint solver (their rows would be solved at
every step, whether a joint is near its limit or not); :meth:`SimWorld.check` stops the run with
an error instead if a joint ever reaches one.  The simulated environment's force on the tool is
added to the commanded joint torques as J_vᵀ·f (what applyExternalForce at the TCP does), and J,
g + C·q̇ are refreshed every ``model_period_steps``.
"""

from __future__ import annotations

import math
import os
import re
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from deftrack_cli.errors import SimError

FloatArray = npt.NDArray[np.float64]

# Joint configuration with the flange pointing straight down (q6 = π − q2 + q4).
HOME_Q_RAD: tuple[float, ...] = (0.0, 0.6, 0.0, -1.4, 0.0, math.pi - 2.0, 0.0)
EE_LINK = 6
URDF_NAME = "kuka_iiwa"  # pybullet_data's kuka_iiwa/model.urdf (deftrack_cli.io.kinematics resolves the name)
FLANGE_LINK = "lbr_iiwa_link_7"  # the URDF link the tool is fixed to
# pybullet keeps a contact point while the shapes are closer than this [m].  Its default, 2 cm, kept
# points on every block of the hole's wall and on the slabs around it (the peg stands in a 1.2 mm gap):
# ~50 points in phase D, each a solver row with its friction, solved 50 times a step, though only the
# few touching ones ever carry force (the others' impulses are clamped to zero).  The tool moves at most
# ~20 µm per step, so a point 1 mm away is found again long before it can touch.
CONTACT_BREAKING_THRESHOLD_M = 1e-3


@dataclass(frozen=True)
class ImpedanceGains:
    """Diagonal Cartesian impedance of the controlled robot, eq. (4).

    stiffness_n_per_m, damping_ns_per_m : (3,) translational K [N/m] and D [N·s/m]
    rot_stiffness_nm_per_rad, rot_damping_nms_per_rad : (3,) rotational K [N·m/rad], D [N·m·s/rad]
    nullspace_damping_nms_per_rad : joint damping applied in the null space of J
    """

    stiffness_n_per_m: FloatArray
    damping_ns_per_m: FloatArray
    rot_stiffness_nm_per_rad: FloatArray
    rot_damping_nms_per_rad: FloatArray
    nullspace_damping_nms_per_rad: float = 0.5


@dataclass(frozen=True)
class PegSpec:
    """A cylindrical tool fixed to the flange: radius [m], length [m], mass [kg], tilt about y [rad]."""

    radius_m: float = 0.01
    length_m: float = 0.06
    mass_kg: float = 0.05
    tilt_rad: float = 0.0


@dataclass(frozen=True)
class SubstrateSpec:
    """A plate with a round blind hole, on three spring-loaded prismatic joints (x, y, z).

    The springs (K_e, D_e per axis, eq. (6)) are applied by the simulator every step.
    ``hole_center_m`` is the centre of the hole's mouth on the top surface, at rest.  The hole is
    a polygon of ``segments`` boxes (pybullet has no concave primitives for moving bodies).
    """

    hole_center_m: tuple[float, float, float]
    hole_radius_m: float = 0.0112
    hole_depth_m: float = 0.015
    plate_half_m: float = 0.05
    mass_kg: float = 0.2
    friction: float = 0.15
    segments: int = 16


@dataclass(slots=True)
class RobotState:
    """Measured state after a physics step (world = base frame); plain tuples, cheap to make at 1 kHz."""

    q_rad: tuple[float, ...]
    dq_rad_s: tuple[float, ...]
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    velocity_m_s: tuple[float, float, float]
    angular_velocity_rad_s: tuple[float, float, float]
    tau_nm: Sequence[float] = ()  # the joint torques commanded for the step that led here [N·m]


def orientation_error(q: tuple[float, ...], q0: tuple[float, ...]) -> tuple[float, float, float]:
    """Rotation vector [rad] of q·q0⁻¹ (quaternions x, y, z, w), base frame; pure floats for speed."""
    ax, ay, az, aw = q
    bx, by, bz, bw = -q0[0], -q0[1], -q0[2], q0[3]
    ex = aw * bx + ax * bw + ay * bz - az * by
    ey = aw * by - ax * bz + ay * bw + az * bx
    ez = aw * bz + ax * by - ay * bx + az * bw
    ew = aw * bw - ax * bx - ay * by - az * bz
    if ew < 0:
        ex, ey, ez, ew = -ex, -ey, -ez, -ew
    s = math.sqrt(ex * ex + ey * ey + ez * ez)
    scale = 2.0 if s < 1e-12 else 2.0 * math.atan2(s, ew) / s
    return ex * scale, ey * scale, ez * scale


def _import_pybullet() -> tuple[Any, Any]:
    """pybullet and pybullet_data, without the "pybullet build time: ..." line its C extension writes to
    the process's stderr when first imported (every `deftrack simulate` printed it)."""
    if "pybullet" not in sys.modules:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            with open(os.devnull, "w") as devnull:
                os.dup2(devnull.fileno(), 2)
            import pybullet
        finally:
            os.dup2(saved, 2)
            os.close(saved)
    import pybullet
    import pybullet_data

    return pybullet, pybullet_data


class SimWorld:
    """pybullet world: the iiwa with its tool (a probe or a peg), optionally the compliant substrate.

    The tool is a fixed link added to the iiwa URDF whose frame is the TCP (the tool tip), so that
    pybullet gives the TCP pose and twist directly.

    Parameters
    ----------
    gains : ImpedanceGains
    dt_s : physics and impedance-control period [s] (1 ms)
    peg : tool geometry (a thin probe for ``press``, the tilted peg for ``assembly``)
    substrate : optional compliant plate with a hole
    gui : open the pybullet window (needs a display)
    model_period_steps : J, g + C·q̇ and the null-space projector are refreshed every this many steps
    """

    def __init__(self, gains: ImpedanceGains, dt_s: float = 1e-3, peg: PegSpec | None = None,
                 substrate: SubstrateSpec | None = None, gui: bool = False,
                 home_q_rad: tuple[float, ...] = HOME_Q_RAD, model_period_steps: int = 1) -> None:
        pb, pybullet_data = _import_pybullet()
        self.pb = pb
        if gui:
            if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
                raise SimError("--gui needs a display but DISPLAY is not set; run without --gui (DIRECT mode) "
                               "or from a desktop session")
            self.client = pb.connect(pb.GUI)
            if self.client < 0:
                raise SimError("pybullet could not open its window on this display; run without --gui")
        else:
            self.client = pb.connect(pb.DIRECT)
        self.gains = gains
        self.gui = gui
        self.dt_s = dt_s
        self.model_period_steps = max(1, int(model_period_steps))
        cid = self.client
        pb.setTimeStep(dt_s, physicsClientId=cid)
        pb.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
        # (a process-wide setting in Bullet, read when a pair of shapes starts a contact manifold)
        pb.setPhysicsEngineParameter(contactBreakingThreshold=CONTACT_BREAKING_THRESHOLD_M, physicsClientId=cid)
        self._tmpdir = tempfile.TemporaryDirectory(prefix="deftrack-sim-")
        urdf = self._urdf_with_tool(Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf",
                                    peg or PegSpec(radius_m=0.005, length_m=0.1, mass_kg=0.02))
        self.robot = pb.loadURDF(str(urdf), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                 physicsClientId=cid)
        n_links = pb.getNumJoints(self.robot, physicsClientId=cid)
        self.ee_link = n_links - 1  # the tool link
        self.joints = [j for j in range(n_links)
                       if pb.getJointInfo(self.robot, j, physicsClientId=cid)[2] != pb.JOINT_FIXED]
        self.joint_names = [pb.getJointInfo(self.robot, j, physicsClientId=cid)[1].decode() for j in self.joints]
        n = len(self.joints)
        self._zeros = [0.0] * n
        for link in range(-1, n_links):
            pb.changeDynamics(self.robot, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              physicsClientId=cid)
        for j, qj in zip(self.joints, home_q_rad, strict=True):
            pb.resetJointState(self.robot, j, qj, 0.0, physicsClientId=cid)
        pb.setJointMotorControlArray(self.robot, self.joints, pb.VELOCITY_CONTROL, forces=self._zeros,
                                     physicsClientId=cid)
        self._kp = [float(v) for v in (*gains.stiffness_n_per_m, *gains.rot_stiffness_nm_per_rad)]
        self._kd = [float(v) for v in (*gains.damping_ns_per_m, *gains.rot_damping_nms_per_rad)]
        # per joint its column of J (6 plain floats) and its torque bias, refreshed every model_period_steps
        # (the torque of each step is a few dozen float operations: numpy would cost more than it saves)
        self._columns: tuple[tuple[float, ...], ...] = tuple((0.0,) * 7 for _ in range(n))
        # rows of d_ns·N (the null-space projector times its damping), plain floats like J
        self._null_damping_rows: list[tuple[float, ...]] = [tuple(r) for r in
                                                            (gains.nullspace_damping_nms_per_rad * np.eye(n)).tolist()]
        self._eye, self._eps6 = np.eye(n), 1e-9 * np.eye(6)
        self._steps = 0
        # Only the tool collides (with the substrate); the arm's meshes would only cost time.
        for link in range(-1, n_links - 1):
            pb.setCollisionFilterGroupMask(self.robot, link, 0, 0, physicsClientId=cid)
        if substrate is None:
            pb.setCollisionFilterGroupMask(self.robot, self.ee_link, 0, 0, physicsClientId=cid)
        self.substrate_id: int | None = None
        self.substrate = substrate
        if substrate is not None:
            self._build_substrate(substrate)
        self.state = self.read()

    # --- construction -------------------------------------------------------------------------
    def _urdf_with_tool(self, urdf: Path, peg: PegSpec) -> Path:
        """The iiwa URDF plus a fixed tool link whose frame is at the tool tip (mesh paths made absolute)."""
        text = urdf.read_text(encoding="utf-8")
        text = text.replace('filename="meshes/', f'filename="{urdf.parent}/meshes/')
        # Only the tool collides (with the substrate): the arm's collision meshes, which its collision
        # filter left out anyway, would only cost time in every step (the inertia is the URDF's).
        text = re.sub(r"<collision>.*?</collision>", "", text, flags=re.DOTALL)
        if not self.gui:  # nothing is drawn in DIRECT mode: loading the visual meshes would only cost time
            text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.DOTALL)
        # The joint limits, kept here and checked by check(); pybullet gets lower > upper, which
        # makes it create no limit constraint (their solver rows would cost every step).
        limit = re.compile(r'lower="([^"]+)" upper="([^"]+)"')
        self.joint_limits_rad = [(float(lo), float(hi)) for lo, hi in limit.findall(text)]
        text = limit.sub('lower="1" upper="-1"', text)
        # the TCP in the flange's frame: what a log's metadata gives forward kinematics (deftrack_cli.io.kinematics)
        self.tool_offset_xyz_m = (0.0, 0.0, 0.045 + peg.length_m)
        self.tool_offset_rpy_rad = (0.0, peg.tilt_rad, 0.0)
        xyz, rpy = (" ".join(repr(v) for v in vec) for vec in (self.tool_offset_xyz_m, self.tool_offset_rpy_rad))
        half = peg.length_m / 2.0
        box = f'<cylinder radius="{peg.radius_m!r}" length="{peg.length_m!r}"/>'
        shape = f'<origin rpy="0 0 0" xyz="0 0 {-half!r}"/><geometry>{box}</geometry>'
        visual = f"<visual>{shape}</visual>" if self.gui else ""
        link = f"""
  <joint name="tool_joint" type="fixed">
    <parent link="{FLANGE_LINK}"/>
    <child link="tool"/>
    <origin rpy="{rpy}" xyz="{xyz}"/>
  </joint>
  <link name="tool">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 {-half!r}"/>
      <mass value="{peg.mass_kg!r}"/>
      <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/>
    </inertial>
    {visual}
    <collision>{shape}</collision>
  </link>
</robot>"""
        text = text[: text.rindex("</robot>")] + link
        out = Path(self._tmpdir.name) / "iiwa_tool.urdf"
        out.write_text(text, encoding="utf-8")
        return out

    def _build_substrate(self, spec: SubstrateSpec) -> None:
        """A light x-y-z prismatic chain carrying a plate with a round blind hole (boxes around it)."""
        pb, cid = self.pb, self.client
        r, depth, a = spec.hole_radius_m, spec.hole_depth_m, spec.plate_half_m
        half_z = depth / 2.0
        n = min(spec.segments, 16)
        width = 0.01  # radial width of each wall block
        chord = 2.0 * (r + width) * math.tan(math.pi / n) + 1e-4
        halves, places, turns = [], [], []
        for k in range(n):  # the wall of the hole: blocks tangent to the circle of radius r
            phi = 2.0 * math.pi * k / n
            halves.append([width / 2.0, chord / 2.0, half_z])
            places.append([(r + width / 2.0) * math.cos(phi), (r + width / 2.0) * math.sin(phi), -half_z])
            turns.append(list(pb.getQuaternionFromEuler([0.0, 0.0, phi])))
        outer = r + width - 0.002  # the rest of the plate: four slabs around the wall ring
        slab = (a - outer) / 2.0
        for sx, sy, hx, hy in ((1, 0, slab, a), (-1, 0, slab, a), (0, 1, outer, slab), (0, -1, outer, slab)):
            halves.append([hx, hy, half_z])
            places.append([sx * (outer + slab), sy * (outer + slab), -half_z])
            turns.append([0.0, 0.0, 0.0, 1.0])
        halves.append([a, a, 0.005])  # the bottom of the blind hole
        places.append([0.0, 0.0, -depth - 0.005])
        turns.append([0.0, 0.0, 0.0, 1.0])
        # pybullet keeps at most 16 children per compound shape: the wall ring is one link, the
        # slabs and the bottom a second link fixed to it.
        shapes = []
        for part in (range(n), range(n, len(halves))):
            shapes.append(pb.createCollisionShapeArray(
                [pb.GEOM_BOX] * len(part), halfExtents=[halves[k] for k in part],
                collisionFramePositions=[places[k] for k in part],
                collisionFrameOrientations=[turns[k] for k in part], physicsClientId=cid))
        visual = -1
        if self.gui:  # visual arrays of more than ~16 shapes crash pybullet: show the slabs and the bottom
            shown = list(range(n, len(halves)))
            visual = pb.createVisualShapeArray(
                [pb.GEOM_BOX] * len(shown), halfExtents=[halves[k] for k in shown],
                visualFramePositions=[places[k] for k in shown], visualFrameOrientations=[turns[k] for k in shown],
                rgbaColors=[[0.6, 0.7, 0.9, 1.0]] * len(shown), physicsClientId=cid)
        light = 0.02
        self.substrate_id = pb.createMultiBody(
            baseMass=0.0, basePosition=list(spec.hole_center_m),
            linkMasses=[light, light, spec.mass_kg / 2.0, spec.mass_kg / 2.0],
            linkCollisionShapeIndices=[-1, -1, shapes[0], shapes[1]], linkVisualShapeIndices=[-1, -1, -1, visual],
            linkPositions=[[0, 0, 0]] * 4, linkOrientations=[[0, 0, 0, 1]] * 4,
            linkInertialFramePositions=[[0, 0, 0]] * 4, linkInertialFrameOrientations=[[0, 0, 0, 1]] * 4,
            linkParentIndices=[0, 1, 2, 3],
            linkJointTypes=[pb.JOINT_PRISMATIC, pb.JOINT_PRISMATIC, pb.JOINT_PRISMATIC, pb.JOINT_FIXED],
            linkJointAxis=[[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]], physicsClientId=cid)
        sid = self.substrate_id
        pb.setJointMotorControlArray(sid, [0, 1, 2], pb.VELOCITY_CONTROL, forces=[0.0] * 3, physicsClientId=cid)
        for link in range(-1, 4):
            pb.changeDynamics(sid, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              lateralFriction=spec.friction, physicsClientId=cid)
        pb.changeDynamics(self.robot, self.ee_link, lateralFriction=spec.friction, physicsClientId=cid)
        # The wrist F/T sensor: the reaction at the tool's fixed joint.
        pb.enableJointForceTorqueSensor(self.robot, self.ee_link, 1, physicsClientId=cid)
        self._tool_mass_kg = pb.getDynamicsInfo(self.robot, self.ee_link, physicsClientId=cid)[0]
        self._tool_com_local = list(pb.getDynamicsInfo(self.robot, self.ee_link, physicsClientId=cid)[3])

    # --- stepping -----------------------------------------------------------------------------
    def read(self, joints: bool = True) -> RobotState:
        """TCP pose / twist in the base frame, and the joint states (kept from before unless ``joints``).

        The link frame is recomputed by forward kinematics: without it pybullet returns the one from
        before its last integration (one step old).
        """
        ls = self.pb.getLinkState(self.robot, self.ee_link, 1, 1, physicsClientId=self.client)
        if joints or not hasattr(self, "state"):
            js = self.pb.getJointStates(self.robot, self.joints, physicsClientId=self.client)
            q, dq = tuple([s[0] for s in js]), tuple([s[1] for s in js])
        else:
            q, dq = self.state.q_rad, self.state.dq_rad_s
        return RobotState(q, dq, ls[4], ls[5], ls[6], ls[7])

    def _refresh_model(self, q: list[float], dq: list[float]) -> None:
        pb, cid = self.pb, self.client
        lin, ang = pb.calculateJacobian(self.robot, self.ee_link, [0.0, 0.0, 0.0], q, dq, self._zeros,
                                        physicsClientId=cid)
        if self._steps % (10 * self.model_period_steps) == 0:  # the projector varies slowly with q
            jac = np.array((lin, ang)).reshape(6, -1)
            null = self._eye - jac.T @ np.linalg.solve(jac @ jac.T + self._eps6, jac)
            self._null_damping_rows = [tuple(r) for r in (self.gains.nullspace_damping_nms_per_rad * null).tolist()]
        # g(q) + C(q, q̇)·q̇, and the null-space damping −d_ns·N·q̇, held until the next refresh (plain
        # floats: on 7-vectors numpy's per-call overhead costs more than the arithmetic)
        gravity_coriolis = pb.calculateInverseDynamics(self.robot, q, dq, self._zeros, physicsClientId=cid)
        d0, d1, d2, d3, d4, d5, d6 = dq  # the iiwa's 7 joints
        bias = [g - (n0 * d0 + n1 * d1 + n2 * d2 + n3 * d3 + n4 * d4 + n5 * d5 + n6 * d6)
                for g, (n0, n1, n2, n3, n4, n5, n6) in zip(gravity_coriolis, self._null_damping_rows, strict=True)]
        # per joint: its column of J (J_v then J_w, 6 floats) and its torque bias, what step() sums
        self._columns = tuple(zip(*lin, *ang, bias, strict=True))

    def step(self, x0_position_m: tuple[float, ...], x0_quaternion_xyzw: tuple[float, ...],
             tool_force_n: tuple[float, float, float] | None = None,
             substrate_force_n: tuple[float, float, float] | None = None, read_joints: bool = False) -> RobotState:
        """One step: impedance torques (eqs. (4)-(5)), optional external force at the TCP, physics.

        Parameters
        ----------
        x0_position_m : (3,) reference position x⁰ [m]
        x0_quaternion_xyzw : (4,) reference orientation
        tool_force_n : (3,) force the simulated environment applies at the TCP [N], base frame; it
            acts through the joints as J_vᵀ·f, added to the commanded torques
        substrate_force_n : (3,) spring-damper force on the substrate's prismatic joints [N]
        read_joints : refresh the joint states of the returned state and give it the commanded
            torques (otherwise the previous joint states are kept, which saves time)

        Plain floats throughout: at 1 kHz the Python around pybullet costs as much as its physics.
        """
        pb, cid, st = self.pb, self.client, self.state
        steps = self._steps
        if steps % self.model_period_steps == 0:
            self._refresh_model(list(st.q_rad), list(st.dq_rad_s))
        p, v, w = st.position_m, st.velocity_m_s, st.angular_velocity_rad_s
        rx, ry, rz = orientation_error(st.quaternion_xyzw, x0_quaternion_xyzw)
        kp0, kp1, kp2, kp3, kp4, kp5 = self._kp
        kd0, kd1, kd2, kd3, kd4, kd5 = self._kd
        # eq. (4): f_r = −K·Δx − D·ẋ, then eq. (5) through Jᵀ, plus g + C·q̇ and null-space damping
        f0 = -kp0 * (p[0] - x0_position_m[0]) - kd0 * v[0]
        f1 = -kp1 * (p[1] - x0_position_m[1]) - kd1 * v[1]
        f2 = -kp2 * (p[2] - x0_position_m[2]) - kd2 * v[2]
        m0, m1, m2 = -kp3 * rx - kd3 * w[0], -kp4 * ry - kd4 * w[1], -kp5 * rz - kd5 * w[2]
        e0 = e1 = e2 = 0.0
        if tool_force_n is not None:
            e0, e1, e2 = tool_force_n
        g0, g1, g2 = f0 + e0, f1 + e1, f2 + e2  # the environment's force joins the controller's
        tau = [b + (j0 * g0 + j1 * g1 + j2 * g2 + j3 * m0 + j4 * m1 + j5 * m2)
               for j0, j1, j2, j3, j4, j5, b in self._columns]
        pb.setJointMotorControlArray(self.robot, self.joints, pb.TORQUE_CONTROL, forces=tau, physicsClientId=cid)
        if substrate_force_n is not None and self.substrate_id is not None:
            pb.setJointMotorControlArray(self.substrate_id, [0, 1, 2], pb.TORQUE_CONTROL,
                                         forces=list(substrate_force_n), physicsClientId=cid)
        # (the client id passed by position: pybullet parses keyword arguments on every call)
        pb.stepSimulation(cid)
        self._steps = steps = steps + 1
        # what read() does, inline
        ls = pb.getLinkState(self.robot, self.ee_link, 1, 1, cid)
        if read_joints or steps % self.model_period_steps == 0:
            js = pb.getJointStates(self.robot, self.joints, cid)
            q, dq = tuple([s[0] for s in js]), tuple([s[1] for s in js])
        else:
            q, dq = st.q_rad, st.dq_rad_s
        commanded: Sequence[float] = ()
        if read_joints:  # what the controller commanded: without the environment's share
            commanded = [t - (j0 * e0 + j1 * e1 + j2 * e2) for t, (j0, j1, j2, *_) in zip(tau, self._columns,
                                                                                           strict=True)]
        self.state = state = RobotState(q, dq, ls[4], ls[5], ls[6], ls[7], commanded)
        return state

    def check(self, t_s: float) -> None:
        """Stop with a clear error when the simulation diverged or a joint reached its limit.

        Raises
        ------
        SimError
        """
        st = self.state
        if not all(math.isfinite(v) for v in st.position_m) or abs(st.position_m[2]) > 5.0:
            raise SimError(f"the simulation became unstable at t = {t_s:.3f} s; lower the robot or "
                           "environment stiffness or the damping")
        for name, qj, (lower, upper) in zip(self.joint_names, st.q_rad, self.joint_limits_rad, strict=True):
            if not lower <= qj <= upper:
                raise SimError(f"joint {name} reached its limit ({qj:.3f} rad, range {lower:.3f} to {upper:.3f}) "
                               f"at t = {t_s:.3f} s; the scenario asks for a pose the iiwa cannot reach")

    def substrate_state(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Displacement [m] and velocity [m/s] of the substrate from its rest position, per axis."""
        if self.substrate_id is None:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        js = self.pb.getJointStates(self.substrate_id, [0, 1, 2], physicsClientId=self.client)
        return tuple(s[0] for s in js), tuple(s[1] for s in js)

    def in_contact(self) -> bool:
        """Ground truth: does the tool touch the substrate now (a contact point at distance <= 0)?

        pybullet also reports points of shapes that are still apart, up to CONTACT_BREAKING_THRESHOLD_M.
        """
        if self.substrate_id is None:
            return False
        points = self.pb.getContactPoints(self.robot, self.substrate_id, physicsClientId=self.client)
        return any(point[8] <= 0.0 for point in points)  # [8]: contactDistance [m], negative when penetrating

    def contact_wrench(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Force [N] and torque about the TCP [N·m] the environment applies to the tool, base frame.

        What a wrist F/T sensor with tool-gravity compensation measures: the reaction at the tool's
        fixed joint, rotated to the base frame, minus the tool's own weight (its inertia, 50 g at
        low accelerations, is neglected as a real compensation would).  Plain floats: it runs at every
        F/T sample, where numpy's per-call overhead on 3-vectors would cost more than the arithmetic.
        """
        if self.substrate_id is None:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        fx, fy, fz, tx, ty, tz = self.pb.getJointState(self.robot, self.ee_link, physicsClientId=self.client)[2]
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = self.pb.getMatrixFromQuaternion(self.state.quaternion_xyzw)  # row-major
        cx, cy, cz = self._tool_com_local
        weight_z = -9.81 * self._tool_mass_kg
        force = (-(r0 * fx + r1 * fy + r2 * fz), -(r3 * fx + r4 * fy + r5 * fz),
                 -(r6 * fx + r7 * fy + r8 * fz) - weight_z)
        # minus arm × weight, the arm being the tool's centre of mass in the base frame and weight = (0, 0, w):
        # (arm_y·w, −arm_x·w, 0)
        arm_x, arm_y = r0 * cx + r1 * cy + r2 * cz, r3 * cx + r4 * cy + r5 * cz
        torque = (-(r0 * tx + r1 * ty + r2 * tz) - arm_y * weight_z, -(r3 * tx + r4 * ty + r5 * tz) + arm_x * weight_z,
                  -(r6 * tx + r7 * ty + r8 * tz))
        return force, torque

    def close(self) -> None:
        try:
            self.pb.disconnect(physicsClientId=self.client)
        finally:
            self._tmpdir.cleanup()
