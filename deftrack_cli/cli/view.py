"""``deftrack view LOG``: the whole analysis (estimate, control-law replay, phases) in Rerun or a figure."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from deftrack_cli.cli.common import (
    AllowClockJumps,
    CmdTopic,
    Columns,
    PoseTopic,
    RateHz,
    ToolFrame,
    Units,
    WrenchFrameOpt,
    WrenchTopic,
    read_options,
    user_errors,
    warn,
)
from deftrack_cli.cli.viz_options import Connect, Plot, Rrd, Viewer


@user_errors
def view(
    log: Annotated[Path, typer.Argument(metavar="LOG", help="MCAP file, ROS 1 .bag, ROS 2 bag folder or CSV.",
                                             show_default=False)],
    rrd: Rrd = None,
    viewer: Viewer = False,
    connect: Connect = None,
    plot: Plot = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite existing output files.")] = False,
    config: Annotated[Path | None, typer.Option("--config", help="TOML configuration file.")] = None,
    preset: Annotated[str | None, typer.Option("--preset", help="Configuration preset (default, paper).")] = None,
    normal: Annotated[str | None, typer.Option(
        "--normal", help="Contact normal into the environment: x, y, z, -x, -y, -z or 'nx,ny,nz'.")] = None,
    deformation: Annotated[float | None, typer.Option(
        "--deformation", help="Desired deformation x_d of the control law (m).")] = None,
    pose_topic: PoseTopic = None,
    wrench_topic: WrenchTopic = None,
    cmd_topic: CmdTopic = None,
    tool_frame: ToolFrame = None,
    wrench_frame: WrenchFrameOpt = None,
    columns: Columns = None,
    units: Units = None,
    rate: RateHz = None,
    allow_clock_jumps: AllowClockJumps = False,
) -> None:
    """Show a log and its analysis in the Rerun viewer (spawned when no --rrd, --connect or --plot is
    given), save it as a .rrd recording, and/or draw the four panels of the paper's Fig. 8."""
    from deftrack_cli.viz.view import view_log

    options = read_options(pose_topic, wrench_topic, cmd_topic, tool_frame, wrench_frame, columns, units, rate,
                           allow_clock_jumps)
    text = view_log(log, options, config_path=config, preset=preset, normal=normal, deformation_m=deformation,
                    rrd=rrd, spawn=viewer, connect_url=connect, plot=plot, force=force, warn=warn)
    if text:
        typer.echo(text)
