"""``deftrack simulate``: the closed loop of Fig. 2 in pybullet, written as a log with ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from deftrack_cli.cli.common import ConfigFile, Force, quantity_parser, user_errors, warn
from deftrack_cli.cli.viz_options import Connect, Plot, PlotSize, Rrd, TimeWindow, Viewer, result_sinks

SHORT_HELP = "The closed loop in pybullet, written as a log with truth."
EXAMPLES = (
    ("a press on foam whose stiffness steps from 1500 to 3000 N/m at 4 s",
     'deftrack simulate --scenario press --duration 8 --stiffness-profile "step:1500,3000@4" -o press_sim.mcap'),
    ("the peg-in-hole assembly (phases A-D) as a ROS 1 bag, with its Fig. 8 figure",
     "deftrack simulate --scenario assembly --duration 12 --seed 1 -o assembly_sim.bag --plot assembly_sim.png"),
    ("a person holding the part: band-limited stiffness, 2 mm of desired deformation",
     'deftrack simulate --duration 30 --stiffness-profile "operator:7" --deformation 2mm -o operator.mcap'),
)


@user_errors
def simulate(
    out: Annotated[Path, typer.Option("--out", "-o", metavar="FILE", show_default=False,
                                      help="Output log: .mcap, .bag, .csv or a folder name (ROS 2 bag).")],
    scenario: Annotated[Literal["press", "assembly"], typer.Option(
        "--scenario", help="press (the paper's section III) or assembly (section IV, phases A-D).")] = "press",
    duration: Annotated[float, typer.Option(
        "--duration", metavar="TIME", parser=quantity_parser("time"),
        help="Simulated time [s], or with a unit: 90s, 2min.")] = 10.0,
    seed: Annotated[int, typer.Option("--seed", help="Random seed: same seed, same data.")] = 0,
    stiffness_profile: Annotated[str | None, typer.Option(
        "--stiffness-profile", metavar="PROFILE",
        help="K_e(t) [N/m]: const:K, step:K0,K1@T1,..., ramp:K0,K1@T1-T2, sine:K0,AMP,HZ, operator:SEED, "
             "FILE.csv, or per axis x=...;y=...;z=...  [default: the scenario's, from [sim]]")] = None,
    damping_profile: Annotated[str | None, typer.Option(
        "--damping-profile", metavar="PROFILE",
        help="D_e(t) [N·s/m], same grammar.  [default: the scenario's, from [sim]]")] = None,
    deformation: Annotated[float | None, typer.Option(
        "--deformation", metavar="LENGTH", parser=quantity_parser("length"),
        help="Desired deformation x_e^d of the simulated controller [m], or with a unit: 3mm.  "
             "[default: [sim] desired_deformation_m, 3 mm]")] = None,
    contact_model: Annotated[Literal["kelvin-voigt", "hunt-crossley"] | None, typer.Option(
        "--contact-model", help="kelvin-voigt (eq. 6) or hunt-crossley (f = k δ^n + λ δ^n δ̇; the stiffness "
        "profile then gives k [N/m^n], the damping profile λ); press only.  [default: [sim] contact_model, "
        "kelvin-voigt]")] = None,
    hc_exponent: Annotated[float | None, typer.Option(
        "--hc-exponent", metavar="N", help="Hunt-Crossley exponent n, 0.5-3.  [default: [sim] hc_exponent, 1.5]")
    ] = None,
    fmt: Annotated[Literal["mcap", "ros1bag", "ros2bag", "csv"] | None, typer.Option(
        "--format", help="Output format.  [default: from the extension of --out]")] = None,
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
    plot_size: PlotSize = None,
    time_window: TimeWindow = None,
) -> None:
    """Simulate a torque-controlled KUKA iiwa pressing on (or assembling into) an environment whose
    stiffness follows a profile, with the project's observer and control law in the loop."""
    from deftrack_cli.commands.simulate import simulate_to_file
    from deftrack_cli.sim.loop import SimParams

    params = SimParams(scenario=scenario, duration_s=duration, seed=seed, stiffness_profile=stiffness_profile,
                       damping_profile=damping_profile, desired_deformation_m=deformation, gui=gui,
                       contact_model=contact_model, hc_exponent=hc_exponent, joint_state_rate_hz=joint_state_rate)
    typer.echo(simulate_to_file(params, out, fmt, force=force, config_path=config,
                                sinks=result_sinks(rrd, viewer, connect, plot, plot_size, time_window), warn=warn))
