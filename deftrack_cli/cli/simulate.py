"""``deftrack simulate``: the closed loop of Fig. 2 in pybullet, written as a log with ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from deftrack_cli.cli.common import ConfigFile, Force, user_errors, warn
from deftrack_cli.cli.viz_options import Connect, Plot, Rrd, Viewer


@user_errors
def simulate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output log: .mcap (default format), .bag, .csv or "
                                      "a folder name (ROS 2 bag).", show_default=False)],
    scenario: Annotated[str, typer.Option("--scenario", help="press (section III) or assembly (section IV).")
                        ] = "press",
    duration: Annotated[float, typer.Option("--duration", help="Simulated time (s).")] = 10.0,
    seed: Annotated[int, typer.Option("--seed", help="Random seed: same seed, same data.")] = 0,
    stiffness_profile: Annotated[str | None, typer.Option(
        "--stiffness-profile", help="K_e(t) in N/m: const:K, step:K0,K1@T1,..., ramp:K0,K1@T1-T2, "
        "sine:K0,AMP,HZ, operator:SEED, FILE.csv, or per axis x=...;y=...;z=... (default from the sim "
        "config).")] = None,
    damping_profile: Annotated[str | None, typer.Option(
        "--damping-profile", help="D_e(t) in N·s/m, same grammar.")] = None,
    deformation: Annotated[float | None, typer.Option(
        "--deformation", help="Desired deformation x_e^d in m (default from the sim config).")] = None,
    contact_model: Annotated[str | None, typer.Option(
        "--contact-model", help="kelvin-voigt (eq. 6) or hunt-crossley (f = k δ^n + λ δ^n δ̇; the stiffness "
        "profile then gives k in N/m^n, the damping profile λ); press only (default from the sim config).")] = None,
    hc_exponent: Annotated[float | None, typer.Option(
        "--hc-exponent", help="Hunt-Crossley exponent n, 0.5-3 (default from the sim config: 1.5).")] = None,
    fmt: Annotated[str | None, typer.Option("--format", help="mcap, ros1bag, ros2bag or csv.")] = None,
    force: Force = False,
    config: ConfigFile = None,
    gui: Annotated[bool, typer.Option("--gui", help="Show the pybullet window (needs a display).")] = False,
    joint_state_rate: Annotated[float | None, typer.Option(
        "--joint-state-rate", help="Rate [Hz] of /robot/joint_states, up to the physics rate (1000; default "
        "from the sim config).")] = None,
    rrd: Rrd = None,
    viewer: Viewer = False,
    connect: Connect = None,
    plot: Plot = None,
) -> None:
    """Simulate a torque-controlled KUKA iiwa pressing on (or assembling into) an environment whose
    stiffness follows a profile, with the project's observer and control law in the loop."""
    from deftrack_cli.sim.loop import SimParams, simulate_to_file
    from deftrack_cli.viz.view import ResultSinks

    params = SimParams(scenario=scenario, duration_s=duration, seed=seed, stiffness_profile=stiffness_profile,
                       damping_profile=damping_profile, desired_deformation_m=deformation, gui=gui,
                       contact_model=contact_model, hc_exponent=hc_exponent, joint_state_rate_hz=joint_state_rate)
    typer.echo(simulate_to_file(params, out, fmt, force=force, config_path=config,
                                sinks=ResultSinks(rrd, viewer, connect, plot), warn=warn))
