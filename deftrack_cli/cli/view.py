"""``deftrack view LOG``: the whole analysis (estimate, control-law replay, phases) in Rerun or a figure."""

from __future__ import annotations

from typing import Any

import typer

from deftrack_cli.cli.common import (
    ConfigFile,
    ControlPeriod,
    Deformation,
    Force,
    Kp,
    LogArg,
    Normal,
    Preset,
    RobotStiffness,
    control_overrides,
    reads_logs,
    user_errors,
    warn,
)
from deftrack_cli.cli.viz_options import Connect, Plot, PlotSize, Rrd, TimeWindow, Viewer, result_sinks

SHORT_HELP = "The analysis in the Rerun viewer, as a .rrd file, or as Fig. 8."
EXAMPLES = (
    ("open the Rerun viewer on a run", "deftrack view sample_logs/press.mcap"),
    ("save a recording (works without a display) and the Fig. 8 figure",
     "deftrack view sample_logs/assembly.bag --rrd assembly.rrd --plot assembly.png"),
    ("a figure for a paper column, of the seconds that matter",
     "deftrack view sample_logs/press.mcap --plot press.pdf --plot-size 3.5x4.5 --time-window 1:7"),
    ("stream to a viewer on your laptop", "deftrack view sample_logs/press.mcap --connect rerun+http://laptop:9876/proxy"),
)


@user_errors
@reads_logs
def view(
    log: LogArg,
    rrd: Rrd = None,
    viewer: Viewer = False,
    connect: Connect = None,
    plot: Plot = None,
    plot_size: PlotSize = None,
    time_window: TimeWindow = None,
    force: Force = False,
    config: ConfigFile = None,
    preset: Preset = None,
    normal: Normal = None,
    deformation: Deformation = None,
    kp: Kp = None,
    robot_stiffness: RobotStiffness = None,
    control_period: ControlPeriod = None,
    options: Any = None,
) -> None:
    """Show a log and its analysis in the Rerun viewer (spawned when no --rrd, --connect or --plot is
    given), save it as a .rrd recording, and/or draw the four panels of the paper's Fig. 8."""
    from deftrack_cli.commands.view import view_log

    sinks = result_sinks(None, False, None, plot, plot_size, time_window)
    text = view_log(log, options, config_path=config, preset=preset, normal=normal,
                    control=control_overrides(deformation, kp, robot_stiffness, control_period),
                    rrd=rrd, spawn=viewer, connect_url=connect, plot=plot, figure=sinks.figure, force=force, warn=warn)
    if text:
        typer.echo(text)
