"""Regenerate the bundled sample logs from the simulator (deterministic: fixed seeds).

    python sample_logs/regenerate.py            # writes next to this file, overwriting

* ``press.mcap``    — `press` (section III), stiffness steps 1500 -> 3000 -> 1000 N/m, 1 kHz, ROS 2 MCAP.
* ``assembly.bag``  — `assembly` (section IV, phases A-D), per-axis operator-like stiffness, ROS 1 bag;
                      decimated to 200 Hz (pose, wrench, command, true phase) to stay under 2 MB.
* ``press.csv``     — a short `press` with a sinusoidal stiffness, the project's wide CSV, 500 Hz.

Each file carries the ground truth (/deftrack/truth/*) and the run parameters in its metadata.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from deftrack_cli.config import load_config
from deftrack_cli.io import write_run
from deftrack_cli.model import Role, Run
from deftrack_cli.sim.loop import SimParams, simulate

HERE = Path(__file__).resolve().parent


def decimate(run: Run, keep_every: dict[Role, int]) -> Run:
    """Keep every n-th sample of the streams named in ``keep_every`` (a slower recorder)."""
    streams = []
    for s in run.streams:
        n = keep_every.get(s.role, 1)
        streams.append(replace(s, t_ns=s.t_ns[::n], values=s.values[::n]) if n > 1 else s)
    rates = ", ".join(f"{r.value} every {n}th sample" for r, n in keep_every.items())
    return run.with_streams(streams, [f"sample log decimated after simulation: {rates}"])


def main() -> None:
    small = load_config(overrides={"sim.truth_rate_hz": 100.0, "sim.joint_states_rate_hz": 50.0})
    press = simulate(SimParams(scenario="press", duration_s=8.0, seed=1, stiffness_profile="step:1500,3000@3.5,1000@6",
                               config=small, progress=False))
    print(write_run(press, HERE / "press.mcap", force=True))

    assembly = simulate(SimParams(scenario="assembly", duration_s=13.0, seed=2, config=small, progress=False))
    assembly = decimate(assembly, {Role.POSE: 5, Role.WRENCH: 5, Role.CMD_POSE: 5, Role.TRUTH_PHASE: 5})
    print(write_run(assembly, HERE / "assembly.bag", force=True))

    near = load_config(overrides={"sim.truth_rate_hz": 100.0, "sim.joint_states_rate_hz": 50.0,
                                  "sim.approach_clearance_m": 0.012, "sim.rest_position_jitter_m": 0.002})
    csv_run = simulate(SimParams(scenario="press", duration_s=4.0, seed=3, stiffness_profile="sine:2000,400,0.25",
                                 config=near, progress=False))
    csv_run = decimate(csv_run, {Role.POSE: 2, Role.WRENCH: 2, Role.CMD_POSE: 2})
    print(write_run(csv_run, HERE / "press.csv", force=True))


if __name__ == "__main__":
    main()
