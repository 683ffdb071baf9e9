"""``deftrack view LOG``: the whole analysis (estimate, control-law replay, phases) in Rerun or a figure."""

from __future__ import annotations

from typing import Annotated, Any

import typer

from deftrack_cli.cli.common import ConfigFile, Force, LogArg, Preset, reads_logs, user_errors, warn
from deftrack_cli.cli.viz_options import Connect, Plot, Rrd, Viewer


@user_errors
@reads_logs
def view(
    log: LogArg,
    rrd: Rrd = None,
    viewer: Viewer = False,
    connect: Connect = None,
    plot: Plot = None,
    force: Force = False,
    config: ConfigFile = None,
    preset: Preset = None,
    normal: Annotated[str | None, typer.Option(
        "--normal", help="Contact normal into the environment: x, y, z, -x, -y, -z or 'nx,ny,nz'.")] = None,
    deformation: Annotated[float | None, typer.Option(
        "--deformation", help="Desired deformation x_d of the control law (m).")] = None,
    options: Any = None,
) -> None:
    """Show a log and its analysis in the Rerun viewer (spawned when no --rrd, --connect or --plot is
    given), save it as a .rrd recording, and/or draw the four panels of the paper's Fig. 8."""
    from deftrack_cli.viz.view import view_log

    text = view_log(log, options, config_path=config, preset=preset, normal=normal, deformation_m=deformation,
                    rrd=rrd, spawn=viewer, connect_url=connect, plot=plot, force=force, warn=warn)
    if text:
        typer.echo(text)
