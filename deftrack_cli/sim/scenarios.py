"""Scenario state machines: what the reference x⁰ does and what the environment pushes back.

Each scenario is stepped at the physics rate (1 kHz) by :func:`deftrack_cli.sim.loop.simulate`:
it reads the measured (noisy) state, runs the project's contact detector, observer and control
law through the :class:`Controller` (:class:`~deftrack_cli.sim.loop.Tracker`) at their own rates,
and returns the next reference pose and the environment's force.  The true phase (A-D, section IV) is decided from
the simulator's ground truth, not from the controller's belief.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

from deftrack_cli.model import FloatArray
from deftrack_cli.sim.config import SimConfig

if TYPE_CHECKING:
    from deftrack_cli.sim.robot import RobotState

PHASE_A, PHASE_B, PHASE_C, PHASE_D = 0, 1, 2, 3
BoolArray = npt.NDArray[np.bool_]


def kelvin_voigt_force_n(depth_m: float, depth_rate_m_s: float, k_n_per_m: float, d_ns_per_m: float) -> float:
    """Eq. (6) for one port, unilateral: K_e·δ + D_e·δ̇ while in contact (δ > 0), never pulling [N]."""
    if depth_m <= 0.0:
        return 0.0
    return max(0.0, k_n_per_m * depth_m + d_ns_per_m * depth_rate_m_s)


def hunt_crossley_force_n(depth_m: float, depth_rate_m_s: float, k: float, damping: float, exponent: float) -> float:
    """Hunt-Crossley contact, ``k δⁿ + λ δⁿ δ̇`` (k [N/mⁿ], λ [N·s/mⁿ⁺¹]) while in contact (δ > 0), never
    pulling [N]: the stiffness of a soft body that rises with depth (Hunt & Crossley 1975)."""
    if depth_m <= 0.0:
        return 0.0
    power = depth_m ** exponent
    return max(0.0, power * (k + damping * depth_rate_m_s))


def spring_observable(tool_position_m: FloatArray, substrate_displacement_m: FloatArray,
                      spring_force_n: FloatArray, *, load_n: float = 0.3, slip_fraction: float = 0.05,
                      slip_floor_m: float = 1e-5) -> BoolArray:
    """Where the substrate's stiffness is what the tool's contact shows, per step and axis.

    Parameters
    ----------
    tool_position_m : (N, 3) true TCP position [m], base frame
    substrate_displacement_m : (N, 3) substrate displacement s from its rest position [m]
    spring_force_n : (N, 3) the substrate springs' force K_e s [N] (eq. (6) without damping)
    load_n : an axis is loaded from where |K_e s| rises above this until it falls below half of it
    slip_fraction, slip_floor_m : the largest slip that still counts as a spring's deflection

    Returns
    -------
    (N, 3) bool: False where the axis is loaded and the tool has moved relative to the substrate along
    it, since the load began, by more than ``slip_fraction`` of its displacement from the contact
    point's rest (plus ``slip_floor_m``).  There the force is not K_e times the tool's displacement
    (eq. (6) along the tool's motion): the tool slides over the substrate or sinks into its hole (the
    peg's rim inside the hole, issue 14), and F / Δx = K_e s / (s + slip) says nothing about K_e.
    An unloaded axis is True (its K_e is the truth of the next touch).
    """
    p = np.asarray(tool_position_m, dtype=np.float64)
    s = np.asarray(substrate_displacement_m, dtype=np.float64)
    load = np.abs(np.asarray(spring_force_n, dtype=np.float64))
    n = len(p)
    index = np.arange(n)[:, None]
    # loaded with hysteresis: the state of the last crossing (above load_n: on, below load_n / 2: off)
    event = np.where(load >= load_n, 1, np.where(load < 0.5 * load_n, 0, -1))
    last = np.maximum.accumulate(np.where(event >= 0, index, -1), axis=0)
    loaded = np.take_along_axis(event, np.clip(last, 0, None), axis=0) == 1
    loaded &= last >= 0
    began = loaded & ~np.vstack([np.zeros((1, 3), dtype=bool), loaded[:-1]])
    anchor = np.maximum.accumulate(np.where(began, index, 0), axis=0)
    relative = p - s  # where the tool is relative to the substrate (constant while it deflects the spring)
    slip = relative - np.take_along_axis(relative, anchor, axis=0)
    observable: BoolArray = ~loaded | (np.abs(slip) <= slip_fraction * np.abs(s + slip) + slip_floor_m)
    return observable


class Controller(Protocol):
    """What a scenario asks of the controller side of Fig. 2 (:class:`deftrack_cli.sim.loop.Tracker`).

    ``mode``: "approach", "seek", "track", "paused", "release" or "push"; ``control(i)``: the reference
    update Δx⁰ (3,) [m] when a control period is due at step ``i``, else None; the assembly switches it
    off for phase C (:meth:`pause`) and into phase D (:meth:`start_release`, :meth:`start_push`).
    """

    mode: str
    period_steps: int

    def control(self, i: int) -> FloatArray | tuple[float, float, float] | None: ...

    def pause(self) -> None: ...

    def start_release(self, i: int) -> None: ...

    def start_push(self, i: int) -> None: ...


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
    seed, unknown to the controller), or with ``contact_model="hunt-crossley"`` a Hunt-Crossley one
    (the stiffness profile gives k [N/mⁿ], the damping profile λ [N·s/mⁿ⁺¹], ``hc_exponent`` n); its
    force is applied by the simulator at the TCP, unilateral (it pushes, never pulls).  Only the z
    column of the profiles acts (1-DoF experiment).

    True phase: A until the tool really touches the surface, B while the law is still seeking the
    desired deformation, D once the deformation has stayed within 10 % of it for 0.1 s.
    """

    normal_into_env = np.array([0.0, 0.0, -1.0])

    def __init__(self, cfg: SimConfig, rng: np.random.Generator, start_position_m: tuple[float, float, float],
                 start_quaternion_xyzw: tuple[float, float, float, float], tracker: Controller, *,
                 contact_model: str = "kelvin-voigt", hc_exponent: float = 1.5) -> None:
        self.cfg = cfg
        self.tracker = tracker
        self.hunt_crossley = contact_model == "hunt-crossley"
        self.hc_exponent = hc_exponent
        jitter = cfg.rest_position_jitter_m
        self.surface_z_m = start_position_m[2] - cfg.approach_clearance_m + float(rng.uniform(-jitter, jitter))
        self.x0 = list(start_position_m)
        self.q0 = start_quaternion_xyzw
        self.phase = PHASE_A
        self._settled_since_s: float | None = None
        self.phase_began_s: float | None = None
        self._approach_step_m = cfg.approach_speed_m_s * cfg.dt_s
        # one Command, updated in place: the loop reads it before the next step (a new object per
        # step would cost more than the rest of this method)
        self._command = Command((self.x0[0], self.x0[1], self.x0[2]), self.q0)

    def environment_force(self, state: RobotState, k_n_per_m: float, d_ns_per_m: float) -> float:
        """Force of the environment on the tool along +z [N] (eq. (6) or Hunt-Crossley, unilateral)."""
        if self.hunt_crossley:
            return hunt_crossley_force_n(self.surface_z_m - state.position_m[2], -state.velocity_m_s[2], k_n_per_m,
                                         d_ns_per_m, self.hc_exponent)
        return kelvin_voigt_force_n(self.surface_z_m - state.position_m[2], -state.velocity_m_s[2], k_n_per_m,
                                    d_ns_per_m)

    def step(self, t_s: float, i: int, state: RobotState, force_z_n: float) -> Command:
        """Next reference; ``force_z_n`` is the environment's force at this step (applied at the TCP)."""
        tr, x0, cmd = self.tracker, self.x0, self._command
        moved = False
        if tr.mode == "approach":
            x0[2] -= self._approach_step_m
            moved = True
        update = None if i % tr.period_steps else tr.control(i)  # a call per control period, not per step
        if update is not None:
            # plain floats: a numpy scalar here would make every torque of every later step numpy arithmetic
            x0[0] += float(update[0])
            x0[1] += float(update[1])
            x0[2] += float(update[2])
            moved = True
        if moved:
            cmd.x0_position_m = (x0[0], x0[1], x0[2])
        cmd.tool_force_n = (0.0, 0.0, force_z_n) if force_z_n else None
        depth = self.surface_z_m - state.position_m[2]
        if self.phase == PHASE_A and depth > 0.0:
            self.phase = PHASE_B
        if self.phase == PHASE_B and tr.mode == "track":
            error = abs(depth - self.cfg.desired_deformation_m)
            if error < 0.1 * self.cfg.desired_deformation_m:
                self._settled_since_s = self._settled_since_s if self._settled_since_s is not None else t_s
                if t_s - self._settled_since_s >= 0.3:  # the settling window of [phases]
                    self.phase = PHASE_D
                    self.phase_began_s = self._settled_since_s  # D starts where the tracking settled
            else:
                self._settled_since_s = None
        return cmd


class AssemblyScenario:
    """Section IV (Figs. 7-9): a tilted cylindrical peg into a compliant substrate's hole, phases A-D.

    A: approach along −z until the peg's lowest edge touches the plate (the project's contact
    detector).  B: exploration: the reference sweeps along +x over the believed hole position
    (known to ± ``hole_uncertainty_m``) while the law (1)-(2) tracks the desired deformation along
    the surface normal only (f_z^d from K̂_e,z; the x, y set-points are masked, rotations held),
    so the edge stays on the surface.  C: the edge drops into the hole; the orientation reference
    turns upright (rotations enabled) and the reference moves down until the peg is seated and its
    rotation has settled.  D: holding: forces are relaxed, the peg is pushed diagonally into the
    hole's wall and bottom, contact is located per axis, and the deformation of the substrate is
    tracked on x, y and z while its stiffness varies (each axis its own profile).
    """

    def __init__(self, cfg: SimConfig, start_position_m: tuple[float, float, float],
                 tilted_quaternion_xyzw: tuple[float, float, float, float],
                 upright_quaternion_xyzw: tuple[float, float, float, float],
                 hole_center_m: tuple[float, float, float], tracker: Controller) -> None:
        self.cfg = cfg
        self.tracker = tracker
        self.hole = np.array(hole_center_m)
        self.x0 = list(start_position_m)
        self.q_tilt = tilted_quaternion_xyzw
        self.q_upright = upright_quaternion_xyzw
        self.q0 = tilted_quaternion_xyzw
        self.phase = PHASE_A
        self.mode = "approach"
        self.t_mode_s = 0.0
        self.surface_tip_z: float | None = None
        self._still_since_s: float | None = None
        self.phase_began_s: float | None = None
        self.push_direction = np.array([1.0, 1.0, -1.0]) / math.sqrt(3.0)
        self._pressing_n = 0.0
        self._unloaded_steps = 0  # single-sample force glitches of the contact solver are not a drop

    def substrate_force(self, displacement_m: tuple[float, ...], velocity_m_s: tuple[float, ...],
                        truth_k: Sequence[float], truth_d: Sequence[float]) -> tuple[float, float, float]:
        """Spring-damper force of eq. (6) on the substrate's x, y, z joints [N] (plate weight carried)."""
        return (-truth_k[0] * displacement_m[0] - truth_d[0] * velocity_m_s[0],
                -truth_k[1] * displacement_m[1] - truth_d[1] * velocity_m_s[1],
                -truth_k[2] * displacement_m[2] - truth_d[2] * velocity_m_s[2] + self.cfg.substrate_weight_n)

    def _enter(self, mode: str, t_s: float) -> None:
        self.mode, self.t_mode_s = mode, t_s

    def step(self, t_s: float, i: int, state: RobotState, in_contact: bool, force_z_n: float) -> Command:
        """Next reference; ``force_z_n`` is the measured force along +z on the tool [N], ``in_contact`` the
        simulator's truth that the peg touches the substrate (read in phase A only: it ends A)."""
        cfg, tr, dt = self.cfg, self.tracker, self.cfg.dt_s
        tip = state.position_m
        if self.mode == "approach":
            if tr.mode == "approach":
                self.x0[2] -= cfg.approach_speed_m_s * dt
            else:
                self._enter("explore", t_s)
        elif self.mode == "explore":
            if tr.mode == "track":  # the surface is located: sweep over the believed hole position
                self.x0[0] += cfg.search_speed_m_s * dt
                self._pressing_n += 0.002 * (force_z_n - self._pressing_n)  # slow average of the normal force
                if self.surface_tip_z is None:
                    self.surface_tip_z = tip[2]
                self.surface_tip_z = max(self.surface_tip_z - 2e-6, min(self.surface_tip_z + 2e-6, tip[2]))
                # the edge fell into the hole: the tip sinks and the surface no longer carries it
                unloaded = force_z_n < 0.3 * self._pressing_n
                self._unloaded_steps = self._unloaded_steps + 1 if unloaded else 0
                if self.surface_tip_z - tip[2] > cfg.hole_drop_m and self._unloaded_steps >= 20:
                    tr.pause()
                    self.phase = PHASE_C
                    self.x0[0], self.x0[1] = tip[0], tip[1]
                    self._enter("insert", t_s)
        elif self.mode == "insert":
            blend = min(1.0, (t_s - self.t_mode_s) / cfg.insertion_rotation_s)
            self.q0 = _slerp(self.q_tilt, self.q_upright, blend)
            depth = (self.surface_tip_z or tip[2]) - tip[2]
            if depth < cfg.insertion_depth_m:
                self.x0[2] -= cfg.insertion_speed_m_s * dt
            w = state.angular_velocity_rad_s
            spin = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
            if blend >= 1.0 and spin < cfg.settle_rate_rad_s and depth >= cfg.insertion_depth_m:
                self._still_since_s = self._still_since_s if self._still_since_s is not None else t_s
                if t_s - self._still_since_s > cfg.settle_time_s:
                    self.phase = PHASE_D
                    # the truth marks the insertion complete where the steady state began (section IV),
                    # not where the controller confirmed it
                    self.phase_began_s = self._still_since_s
                    tr.start_release(i)
                    self._enter("release", t_s)
            else:
                self._still_since_s = None
        elif self.mode == "release":
            if t_s - self.t_mode_s > cfg.release_time_s:
                tr.start_push(i)
                self._enter("push", t_s)
        elif self.mode == "push":
            if tr.mode == "push":
                step_m = cfg.push_speed_m_s * dt
                self.x0[0] += step_m * self.push_direction[0]
                self.x0[1] += step_m * self.push_direction[1]
                self.x0[2] += step_m * self.push_direction[2]
            elif tr.mode == "track":
                self._enter("hold", t_s)
        update = tr.control(i)
        if update is not None:
            self.x0[0] += float(update[0])
            self.x0[1] += float(update[1])
            self.x0[2] += float(update[2])
        if self.phase == PHASE_A and in_contact:
            self.phase = PHASE_B
        return Command((self.x0[0], self.x0[1], self.x0[2]), self.q0)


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
