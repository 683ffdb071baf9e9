"""Synthetic runs, analysis tables and phases for the viz tests and benchmarks/bench_view.py.

Built against the contracts (model.Run streams, the analysis table's columns, phase intervals),
not against the analysis code, so that the viz can be tested on its own.  No tests here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from deftrack_cli.model import POSE_COLUMNS, POSE_UNITS, WRENCH_COLUMNS, WRENCH_UNITS, Role, Run, Stream

T0_NS = 1_700_000_000_123_456_789  # an absolute epoch stamp with sub-ms digits
REST_Z_M = 0.30
TRUE_STIFFNESS_N_PER_M = (2000.0, 2500.0, 3000.0)


@dataclass(frozen=True)
class Phase:
    phase: str
    start_ns: int
    end_ns: int
    evidence: str


def make_run(duration_s: float = 4.0, rate_hz: float = 1000.0, *, truth: bool = True,
             cmd: bool = True) -> Run:
    """Approach along -z, contact at 25 % of the run, then a slow sinusoidal exploration."""
    n = round(duration_s * rate_hz)
    t_ns = T0_NS + np.round(np.arange(n) * (1e9 / rate_hz)).astype(np.int64)
    t_s = (t_ns - T0_NS) * 1e-9
    contact_s = 0.25 * duration_s
    z = np.where(t_s < contact_s, REST_Z_M + 0.05 * (1 - t_s / contact_s), REST_Z_M - 0.004 * np.minimum(
        1.0, (t_s - contact_s) / 0.5))
    x = 0.5 + 0.01 * np.sin(2 * np.pi * 0.2 * t_s)
    y = 0.1 + 0.005 * np.cos(2 * np.pi * 0.1 * t_s)
    angle = 0.05 * np.sin(2 * np.pi * 0.05 * t_s)
    quat = np.column_stack([np.zeros(n), np.sin(angle / 2), np.zeros(n), np.cos(angle / 2)])
    pose = np.column_stack([x, y, z, quat])
    k = np.array(TRUE_STIFFNESS_N_PER_M)
    deformation = np.column_stack([np.zeros(n), np.zeros(n), np.maximum(0.0, REST_Z_M - z)])
    rng = np.random.default_rng(0)
    force = deformation * k * np.array([0, 0, 1.0]) + rng.normal(0, 0.05, (n, 3))
    wrench = np.column_stack([force, np.zeros((n, 3))])
    streams = [
        Stream("/robot/tcp_pose", "geometry_msgs/msg/PoseStamped", Role.POSE, t_ns, pose, POSE_COLUMNS,
               POSE_UNITS, frame_id="base"),
        # the wrench sensor samples half a period after the pose
        Stream("/robot/wrench", "geometry_msgs/msg/WrenchStamped", Role.WRENCH, t_ns + int(5e8 / rate_hz),
               wrench, WRENCH_COLUMNS, WRENCH_UNITS, frame_id="base"),
    ]
    if cmd:
        cmd_pose = pose.copy()
        cmd_pose[:, 2] -= 0.002 * (t_s > contact_s)
        streams.append(Stream("/robot/cmd_pose", "geometry_msgs/msg/PoseStamped", Role.CMD_POSE, t_ns, cmd_pose,
                              POSE_COLUMNS, POSE_UNITS, frame_id="base"))
    if truth:
        every = max(1, round(rate_hz / 100))
        t_truth = t_ns[::every]
        truth_k = np.tile(k, (len(t_truth), 1))
        streams.append(Stream("/deftrack/truth/stiffness", "geometry_msgs/msg/Vector3Stamped",
                              Role.TRUTH_STIFFNESS, t_truth, truth_k, ("x", "y", "z"), ("N/m",) * 3))
        streams.append(Stream("/deftrack/truth/damping", "geometry_msgs/msg/Vector3Stamped",
                              Role.TRUTH_DAMPING, t_truth, np.full((len(t_truth), 3), 5.0), ("x", "y", "z"),
                              ("N·s/m",) * 3))
        phase_index = np.searchsorted([0.25, 0.5, 0.75], (t_truth - T0_NS) * 1e-9 / duration_s, side="right")
        streams.append(Stream("/deftrack/truth/phase", "std_msgs/msg/String", Role.TRUTH_PHASE, t_truth,
                              phase_index.astype(np.float64), ("label",), ("",), labels=("A", "B", "C", "D")))
    return Run(source="synthetic.mcap", format="mcap", streams=tuple(streams), base_frame="base",
               tool_frame="tool")


def make_table(run: Run) -> pd.DataFrame:
    """Analysis-shaped table at the pose stamps: estimates converge to the truth after contact."""
    pose = run.pose
    t_ns = pose.t_ns
    t_s = (t_ns - run.start_ns) * 1e-9
    contact = pose.position_m[:, 2] < REST_Z_M
    columns: dict[str, object] = {"stamp_ns": t_ns, "time_s": t_s}
    wrench_force = run.wrench.force_n
    for i, a in enumerate("xyz"):
        k_true = TRUE_STIFFNESS_N_PER_M[i]
        since = np.clip(np.cumsum(contact) / 1000.0, 0, None)
        stiffness = np.where(contact, k_true * (1 - np.exp(-since / 0.3)) + 1.0, np.nan)
        std = np.where(contact, 400.0 * np.exp(-since / 0.5) + 20.0, np.nan)
        deformation = np.where(contact, np.maximum(0.0, REST_Z_M - pose.position_m[:, 2]) if a == "z" else 0.0,
                               np.nan)
        columns[f"stiffness_{a}_n_per_m"] = stiffness
        columns[f"stiffness_std_{a}_n_per_m"] = std
        columns[f"damping_{a}_ns_per_m"] = np.where(contact, 5.0, np.nan)
        columns[f"deformation_{a}_m"] = deformation
        columns[f"force_{a}_n"] = wrench_force[:, i]
        columns[f"force_setpoint_{a}_n"] = stiffness * 0.004
        columns[f"ref_update_{a}_m"] = np.where(contact, 1e-5, 0.0)
        columns[f"ref_pose_{a}_m"] = pose.position_m[:, i] - np.where(contact, 0.001, 0.0)
    return pd.DataFrame(columns)


def make_phases(run: Run) -> list[Phase]:
    span = run.end_ns - run.start_ns
    edges = [run.start_ns + round(span * f) for f in (0.0, 0.25, 0.5, 0.75, 1.0)]
    evidence = ["free-space approach", "contact: |f| above 1.2 N for 20 ms",
                "rotation enabled for insertion", "rotations at steady state"]
    return [Phase(label, edges[i], edges[i + 1], evidence[i]) for i, label in enumerate("ABCD")]
