"""Synthetic Kelvin-Voigt contact runs with known K_e(t), D_e(t): pure numpy, for tests and benchmarks.

A massless impedance-controlled tool (eq. 4, stiffness K, damping D along the normal) approaches
a Kelvin-Voigt environment (eq. 6) whose rest position the caller does not tell the observer,
then an oracle deformation-tracking law (eqs. 1-2 with the true K_e) holds a desired deformation
with a small sinusoidal excitation while K_e(t), D_e(t) follow piecewise-linear profiles (steps
are two knots at the same time).  Between 1 kHz simulation steps the 1-D dynamics are solved
exactly, so the pose (1 kHz) and the wrench (500 Hz, phase-shifted) are sampled from the exact
trajectory at their own jittered stamps, then noise is added.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from deftrack_cli.io.cleanup import pose_stream
from deftrack_cli.model import VECTOR_COLUMNS, WRENCH_COLUMNS, WRENCH_UNITS, FloatArray, IntArray, Role, Run, Stream

Knots = tuple[tuple[float, float], ...]

DEFAULT_STIFFNESS: Knots = ((0.0, 1000.0), (2.5, 1000.0), (2.5, 3000.0), (4.5, 3000.0), (4.5, 600.0),
                            (6.5, 600.0), (7.5, 4500.0), (9.0, 4500.0))
DEFAULT_DAMPING: Knots = ((0.0, 20.0),)


@dataclass(frozen=True)
class SyntheticSpec:
    """What to generate.  Times in s from the log start; SI units.

    ``stiffness_knots`` / ``damping_knots``: (time_s, value) knots, linear between, a repeated
    time is a step.  ``normal``: into the environment.  ``force_on_environment``: False logs the
    force on the tool (the usual F/T convention, opposite sign).  ``wrench_end_s``: stop the
    wrench stream early.  ``lift_intervals``: (start_s, end_s) stretches where the tool is pulled
    off the surface (contact lost, then regained).
    """

    duration_s: float = 9.0
    stiffness_knots: Knots = DEFAULT_STIFFNESS
    damping_knots: Knots = DEFAULT_DAMPING
    normal: tuple[float, float, float] = (0.0, 0.0, -1.0)
    rest_offset_m: float = 0.005  # distance from the start position to the surface along the normal
    approach_speed_m_per_s: float = 0.01
    robot_stiffness_n_per_m: float = 1000.0
    robot_damping_ns_per_m: float = 60.0
    kp: float = 0.5
    control_period_s: float = 0.01
    desired_deformation_m: float = 0.002
    excitation_m: float = 0.0003
    excitation_hz: float = 1.0
    pose_rate_hz: float = 1000.0
    wrench_rate_hz: float = 500.0
    jitter_s: float = 30e-6
    wrench_phase_s: float = 0.37e-3
    position_noise_m: float = 20e-6
    force_noise_n: float = 0.15
    force_bias_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    force_on_environment: bool = False
    start_position_m: tuple[float, float, float] = (0.45, -0.1, 0.30)
    start_ns: int = 1_700_000_000_000_000_000
    truth_rate_hz: float = 1000.0
    with_cmd_pose: bool = True
    wrench_end_s: float | None = None
    lift_intervals: tuple[tuple[float, float], ...] = ()
    seed: int = 0


def profile(knots: Sequence[tuple[float, float]], t_s: FloatArray) -> FloatArray:
    """Piecewise-linear profile through ``knots`` (a repeated time is a step), held at the ends."""
    times = np.array([k[0] for k in knots], dtype=np.float64)
    values = np.array([k[1] for k in knots], dtype=np.float64)
    out: FloatArray = np.interp(t_s, times, values)
    # np.interp with a repeated knot returns the left value exactly at the step; take the right one
    for i in range(1, len(times)):
        if times[i] == times[i - 1]:
            out = np.where(t_s == times[i], values[i], out)
    return out


def _stamps(rng: np.random.Generator, rate_hz: float, phase_s: float, end_s: float, jitter_s: float) -> FloatArray:
    t = np.arange(phase_s, end_s, 1.0 / rate_hz)
    t = t + rng.normal(0.0, jitter_s, len(t)) if jitter_s > 0 else t
    t = np.sort(np.clip(t, 0.0, None))
    keep = np.concatenate([[True], np.diff(t) > 1e-7])
    out: FloatArray = t[keep]
    return out


def _to_ns(start_ns: int, t_s: FloatArray) -> IntArray:
    out: IntArray = start_ns + np.round(t_s * 1e9).astype(np.int64)
    return out


def generate(spec: SyntheticSpec | None = None) -> Run:
    """Generate a run with POSE, WRENCH, CMD_POSE (optional), TRUTH_STIFFNESS and TRUTH_DAMPING streams.

    The true rest position is in ``run.metadata["deftrack.truth.rest_position_m"]`` (tests compare
    against it; the observer never reads it).
    """
    spec = spec or SyntheticSpec()
    rng = np.random.default_rng(spec.seed)
    n_vec = np.asarray(spec.normal, dtype=np.float64)
    n_vec = n_vec / np.linalg.norm(n_vec)
    start = np.asarray(spec.start_position_m, dtype=np.float64)
    rest = start + spec.rest_offset_m * n_vec
    h = 1e-3
    steps = int(np.ceil(spec.duration_s / h)) + 1
    t_grid: FloatArray = np.arange(steps, dtype=np.float64) * h
    k_e = profile(spec.stiffness_knots, t_grid)
    d_e = profile(spec.damping_knots, t_grid)
    k_r, d_r = spec.robot_stiffness_n_per_m, spec.robot_damping_ns_per_m
    period_steps = max(1, round(spec.control_period_s / h))
    # u: coordinate along the normal, 0 at the start, surface at rest_offset_m
    u_eq = spec.rest_offset_m
    u = np.zeros(steps)
    u_ss = np.zeros(steps)
    tau = np.zeros(steps)
    u0_hist = np.zeros(steps)
    u_now: float = 0.0
    u0: float = 0.0
    tracking = False
    lifts = spec.lift_intervals
    for i in range(steps):
        t = t_grid[i]
        lifting = any(a <= t < b for a, b in lifts)
        delta = u_now - u_eq
        in_contact = delta > 0
        if lifting:
            u0 -= spec.approach_speed_m_per_s * h * 3
            tracking = False
        elif not tracking:
            u0 += spec.approach_speed_m_per_s * h
            if in_contact and k_e[i] * delta > 0.5:
                tracking = True
        elif i % period_steps == 0:
            desired = spec.desired_deformation_m + spec.excitation_m * np.sin(2 * np.pi * spec.excitation_hz * t)
            force = k_e[i] * max(delta, 0.0)
            u0 += spec.kp / k_r * (k_e[i] * desired - force)
        c = 1.0 if in_contact else 0.0
        k_tot = k_r + c * k_e[i]
        u_ss[i] = (k_r * u0 + c * k_e[i] * u_eq) / k_tot
        tau[i] = (d_r + c * d_e[i]) / k_tot
        u[i] = u_now
        u0_hist[i] = u0
        u_now = float(u_ss[i] + (u_now - u_ss[i]) * np.exp(-h / tau[i]))

    def state_at(ts: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        k = np.clip((ts / h).astype(np.int64), 0, steps - 1)
        decay = np.exp(-(ts - t_grid[k]) / tau[k])
        pos = u_ss[k] + (u[k] - u_ss[k]) * decay
        vel = -(u[k] - u_ss[k]) / tau[k] * decay
        return pos, vel, k_e[k], d_e[k]

    t_pose = _stamps(rng, spec.pose_rate_hz, 0.0, spec.duration_s, spec.jitter_s)
    wrench_end = spec.duration_s if spec.wrench_end_s is None else spec.wrench_end_s
    t_wrench = _stamps(rng, spec.wrench_rate_hz, spec.wrench_phase_s, wrench_end, spec.jitter_s)
    pos_u, _, _, _ = state_at(t_pose)
    position = start + pos_u[:, None] * n_vec + rng.normal(0.0, spec.position_noise_m, (len(t_pose), 3))
    wu, wv, wk, wd = state_at(t_wrench)
    w_delta = wu - u_eq
    f_env = np.where(w_delta > 0, np.maximum(wk * w_delta + wd * wv, 0.0), 0.0)
    sign = 1.0 if spec.force_on_environment else -1.0
    force = sign * f_env[:, None] * n_vec + np.asarray(spec.force_bias_n) + rng.normal(
        0.0, spec.force_noise_n, (len(t_wrench), 3))
    wrench_values = np.concatenate([force, rng.normal(0.0, 0.005, (len(t_wrench), 3))], axis=1)
    quat = np.tile([0.0, 1.0, 0.0, 0.0], (len(t_pose), 1))  # tool pointing down
    ns_pose, ns_wrench = _to_ns(spec.start_ns, t_pose), _to_ns(spec.start_ns, t_wrench)
    streams = [
        pose_stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, ns_pose, position, quat,
                    frame_id="base"),
        Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, ns_wrench, wrench_values,
               WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base"),
    ]
    if spec.with_cmd_pose:
        k = np.clip((t_pose / h).astype(np.int64), 0, steps - 1)
        cmd = start + u0_hist[k][:, None] * n_vec
        streams.append(pose_stream("/robot/cmd_pose", "geometry_msgs/msg/PoseStamped", Role.CMD_POSE, ns_pose,
                                   cmd, quat, frame_id="base"))
    t_truth: FloatArray = np.arange(0.0, spec.duration_s, 1.0 / spec.truth_rate_hz)
    ns_truth = _to_ns(spec.start_ns, t_truth)
    axis_mask = (np.abs(n_vec) > 1e-9).astype(np.float64)
    truth_k = profile(spec.stiffness_knots, t_truth)[:, None] * axis_mask
    truth_d = profile(spec.damping_knots, t_truth)[:, None] * axis_mask
    streams += [
        Stream("/deftrack/truth/stiffness", "geometry_msgs/msg/Vector3Stamped", Role.TRUTH_STIFFNESS, ns_truth,
               truth_k, VECTOR_COLUMNS, ("N/m",) * 3, frame_id="base"),
        Stream("/deftrack/truth/damping", "geometry_msgs/msg/Vector3Stamped", Role.TRUTH_DAMPING, ns_truth,
               truth_d, VECTOR_COLUMNS, ("N·s/m",) * 3, frame_id="base"),
    ]
    metadata = {
        "deftrack.scenario": "synthetic",
        "deftrack.robot_stiffness_n_per_m": ",".join([f"{k_r:g}"] * 3),
        "deftrack.kp": ",".join([f"{spec.kp:g}"] * 3),
        "deftrack.desired_deformation_m": f"{spec.desired_deformation_m:g}",
        "deftrack.force_noise_n": f"{spec.force_noise_n:g}",
        "deftrack.control_period_s": f"{spec.control_period_s:g}",
        "deftrack.seed": str(spec.seed),
        "deftrack.truth.rest_position_m": ",".join(f"{v:.9f}" for v in rest),
    }
    return Run("synthetic", "synthetic", tuple(streams), base_frame="base", tool_frame="tool", metadata=metadata,
               notes=("synthetic Kelvin-Voigt run generated by deftrack_cli.synthetic",))
