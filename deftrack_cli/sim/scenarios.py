"""Scenario state machines: what the reference x⁰ does and what the environment pushes back.

Each scenario is stepped at the physics rate (1 kHz) by :func:`deftrack_cli.sim.loop.simulate`:
it reads the measured (noisy) state, runs the project's contact detector, observer and control
law through :class:`~deftrack_cli.sim.loop.Tracker` at their own rates, and returns the next
reference pose and the environment's force.  The true phase (A-D, section IV) is decided from
the simulator's ground truth, not from the controller's belief.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from deftrack_cli.sim.loop import SimConfig, Tracker
    from deftrack_cli.sim.profiles import Profile
    from deftrack_cli.sim.robot import RobotState

PHASE_A, PHASE_B, PHASE_C, PHASE_D = 0, 1, 2, 3


def kelvin_voigt_force_n(depth_m: float, depth_rate_m_s: float, k_n_per_m: float, d_ns_per_m: float) -> float:
    """Eq. (6) for one port, unilateral: K_e·δ + D_e·δ̇ while in contact (δ > 0), never pulling [N]."""
    if depth_m <= 0.0:
        return 0.0
    return max(0.0, k_n_per_m * depth_m + d_ns_per_m * depth_rate_m_s)


@dataclass
class Command:
    """What a scenario asks for at one step."""

    x0_position_m: tuple[float, float, float]
    x0_quaternion_xyzw: tuple[float, float, float, float]
    tool_force_n: tuple[float, float, float] | None = None
    substrate_force_n: tuple[float, float, float] | None = None


class PressScenario:
    """Section III (Figs. 4-6): approach along −z, detect contact, estimate and track the deformation.

    The environment is a Kelvin-Voigt half-space (eq. (6)) below ``surface_z_m`` (randomised by the
    seed, unknown to the controller); its force is applied by the simulator at the TCP, unilateral
    (it pushes, never pulls).
    """

    normal_into_env = np.array([0.0, 0.0, -1.0])

    def __init__(self, cfg: SimConfig, rng: np.random.Generator, start_position_m: tuple[float, float, float],
                 start_quaternion_xyzw: tuple[float, float, float, float], stiffness: Profile,
                 damping: Profile, tracker: Tracker) -> None:
        self.cfg = cfg
        self.tracker = tracker
        jitter = cfg.rest_position_jitter_m
        self.surface_z_m = start_position_m[2] - cfg.approach_clearance_m + float(rng.uniform(-jitter, jitter))
        self.x0 = list(start_position_m)
        self.q0 = start_quaternion_xyzw
        self.k_z = stiffness  # only the z column acts in this 1-DoF experiment
        self.d_z = damping
        self.phase = PHASE_A
        self._settled_since_s: float | None = None

    def environment_force(self, state: RobotState, k_n_per_m: float, d_ns_per_m: float) -> float:
        """Force of the environment on the tool along +z [N] (eq. (6), unilateral)."""
        return kelvin_voigt_force_n(self.surface_z_m - state.position_m[2], -state.velocity_m_s[2], k_n_per_m,
                                    d_ns_per_m)

    def step(self, t_s: float, i: int, state: RobotState, force_z_n: float) -> Command:
        """Next reference; ``force_z_n`` is the environment's force at this step (applied at the TCP)."""
        tr = self.tracker
        dt = self.cfg.dt_s
        if tr.mode == "approach":
            self.x0[2] -= self.cfg.approach_speed_m_s * dt
        update = tr.control(i)
        if update is not None:
            self.x0[0] += update[0]
            self.x0[1] += update[1]
            self.x0[2] += update[2]
        depth = self.surface_z_m - state.position_m[2]
        if self.phase == PHASE_A and depth > 0.0:
            self.phase = PHASE_B
        if self.phase == PHASE_B and tr.mode == "track":
            error = abs(depth - self.cfg.desired_deformation_m)
            if error < 0.1 * self.cfg.desired_deformation_m:
                self._settled_since_s = self._settled_since_s if self._settled_since_s is not None else t_s
                if t_s - self._settled_since_s >= 0.1:
                    self.phase = PHASE_D
            else:
                self._settled_since_s = None
        return Command((self.x0[0], self.x0[1], self.x0[2]), self.q0, (0.0, 0.0, force_z_n) if force_z_n else None)


class AssemblyScenario:
    """Section IV (Figs. 7-9): tilted peg, compliant substrate with a hole, phases A-D.

    A approach along −z until the peg's first edge touches the plate; B exploration: slide in x, y
    keeping the edge in contact (force set-points masked: f_x^d = f_y^d = f_z^d), rotations held;
    C insertion once the peg drops into the hole: orientation reference returned to upright
    (rotations enabled) until the rotation settles; D holding a desired deformation of the
    substrate while its stiffness varies on all axes.  The substrate's springs are applied by the
    simulator on three prismatic joints, and pybullet's rigid contact pushes the plate.
    """

    def __init__(self, cfg: SimConfig, rng: np.random.Generator, start_position_m: tuple[float, float, float],
                 start_quaternion_xyzw: tuple[float, float, float, float], stiffness: Profile,
                 damping: Profile, tracker: Tracker, hole_center_m: tuple[float, float, float],
                 upright_quaternion_xyzw: tuple[float, float, float, float]) -> None:
        self.cfg = cfg
        self.tracker = tracker
        self.hole = np.array(hole_center_m)
        self.x0 = list(start_position_m)
        self.q_tilt = start_quaternion_xyzw
        self.q_upright = upright_quaternion_xyzw
        self.q0 = start_quaternion_xyzw
        # The believed hole position: off by up to hole_uncertainty_m in x and y.
        unc = cfg.hole_uncertainty_m
        self.believed = self.hole[:2] + rng.uniform(-unc, unc, 2)
        self.search_center = self.believed.copy()
        self.phase = PHASE_A
        self.mode = "approach"
        self.t_mode_s = 0.0
        self.search_angle = 0.0
        self.rotation_blend = 0.0
        self.depth_at_contact = 0.0
        self.tip_z_contact = 0.0
        self._last_rot: tuple[float, float, float] | None = None
        self._still_since_s: float | None = None

    def substrate_force(self, displacement_m: tuple[float, ...], velocity_m_s: tuple[float, ...],
                        truth_k: tuple[float, float, float], truth_d: tuple[float, float, float]
                        ) -> tuple[float, float, float]:
        """Spring-damper force of eq. (6) on the substrate's x, y, z joints [N]."""
        return (-truth_k[0] * displacement_m[0] - truth_d[0] * velocity_m_s[0],
                -truth_k[1] * displacement_m[1] - truth_d[1] * velocity_m_s[1],
                -truth_k[2] * displacement_m[2] - truth_d[2] * velocity_m_s[2])

    def step(self, t_s: float, i: int, state: RobotState, truth_k: tuple[float, float, float],
             truth_d: tuple[float, float, float], displacement: tuple[float, ...], velocity: tuple[float, ...],
             tool_contact: bool) -> Command:
        cfg, tr, dt = self.cfg, self.tracker, self.cfg.dt_s
        tip = state.position_m
        if self.mode == "approach":
            self.x0[2] -= cfg.approach_speed_m_s * dt
            if tr.mode != "approach":
                self.mode = "explore"
                self.t_mode_s = t_s
        elif self.mode == "explore":
            # Spiral around the believed hole position, the edge kept on the surface by force tracking.
            omega = cfg.search_speed_m_s / max(cfg.search_radius_step_m, 1e-4)
            self.search_angle += dt * cfg.search_speed_m_s / max(
                0.5e-3, cfg.search_radius_step_m * self.search_angle / (2 * math.pi) + 0.5e-3)
            radius = cfg.search_radius_step_m * self.search_angle / (2 * math.pi)
            target = self.search_center + radius * np.array([math.cos(self.search_angle),
                                                             math.sin(self.search_angle)])
            step_xy = np.clip(target - np.array(self.x0[:2]), -omega * dt, omega * dt)
            self.x0[0] += float(step_xy[0])
            self.x0[1] += float(step_xy[1])
            # The tip drops into the hole: the surface is no longer under it.
            if tr.contact_onset_position is not None and \
                    tr.contact_onset_position[2] - tip[2] > cfg.hole_drop_m:
                self.mode = "insert"
                self.t_mode_s = t_s
                self.phase = PHASE_C
                self.x0[0], self.x0[1] = float(tip[0]), float(tip[1])
        elif self.mode == "insert":
            self.rotation_blend = min(1.0, (t_s - self.t_mode_s) / cfg.insertion_rotation_s)
            self.q0 = _slerp(self.q_tilt, self.q_upright, self.rotation_blend)
            self.x0[0] += float(np.clip(self.hole[0] + displacement[0] - self.x0[0], -1e-5, 1e-5)) * 0
            self.x0[2] -= cfg.insertion_speed_m_s * dt
            rot = state.angular_velocity_rad_s
            spin = math.sqrt(rot[0] ** 2 + rot[1] ** 2 + rot[2] ** 2)
            seated = self.hole[2] + displacement[2] - tip[2] > cfg.insertion_depth_m
            if self.rotation_blend >= 1.0 and spin < cfg.settle_rate_rad_s and seated:
                self._still_since_s = self._still_since_s if self._still_since_s is not None else t_s
                if t_s - self._still_since_s > cfg.settle_time_s:
                    self.mode = "hold"
                    self.phase = PHASE_D
                    tr.start_holding(i)
            else:
                self._still_since_s = None
        update = tr.control(i)
        if update is not None and self.mode in ("explore", "hold"):
            self.x0[0] += update[0]
            self.x0[1] += update[1]
            self.x0[2] += update[2]
        if self.phase == PHASE_A and tool_contact:
            self.phase = PHASE_B
        return Command((self.x0[0], self.x0[1], self.x0[2]), self.q0,
                       substrate_force_n=self.substrate_force(displacement, velocity, truth_k, truth_d))


def _slerp(a: tuple[float, ...], b: tuple[float, ...], s: float) -> tuple[float, float, float, float]:
    """Spherical interpolation of quaternions x, y, z, w."""
    qa, qb = np.array(a), np.array(b)
    dot = float(qa @ qb)
    if dot < 0:
        qb, dot = -qb, -dot
    if dot > 0.9995:
        out = qa + s * (qb - qa)
    else:
        theta = math.acos(dot)
        out = (math.sin((1 - s) * theta) * qa + math.sin(s * theta) * qb) / math.sin(theta)
    out /= np.linalg.norm(out)
    return float(out[0]), float(out[1]), float(out[2]), float(out[3])
