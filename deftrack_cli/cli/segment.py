"""``deftrack segment LOG``: the task phases A-D of a run, with their statistics and evidence."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from deftrack_cli.cli.common import (
    ConfigFile,
    Force,
    ForceBias,
    FreeSpaceUntil,
    LogArg,
    Preset,
    contact_overrides,
    note,
    reads_logs,
    user_errors,
    warn,
)
from deftrack_cli.cli.viz_options import Connect, Plot, PlotSize, Rrd, TimeWindow, Viewer, result_sinks

SHORT_HELP = "Task phases A-D with their statistics and evidence."
EXAMPLES = (
    ("the phases of an assembly, as a table and as CSV", "deftrack segment sample_logs/assembly.bag -o phases.csv"),
    ("the intervals as JSON on stdout (the table goes to stderr)",
     "deftrack segment sample_logs/press.mcap -o - | jq '.intervals[].phase'"),
    ("with the phases shaded in the Fig. 8 figure", "deftrack segment sample_logs/assembly.bag --plot phases.png"),
)


@user_errors
@reads_logs
def segment(
    log: LogArg,
    out: Annotated[Path | None, typer.Option(
        "--out", "-o", metavar="FILE", help="Intervals as .csv or .json; - writes the JSON to stdout (the table "
                                            "then goes to stderr).")] = None,
    config: ConfigFile = None,
    preset: Preset = None,
    force: Force = False,
    rrd: Rrd = None,
    viewer: Viewer = False,
    connect: Connect = None,
    plot: Plot = None,
    plot_size: PlotSize = None,
    time_window: TimeWindow = None,
    free_space_until: FreeSpaceUntil = None,
    force_bias: ForceBias = None,
    options: Any = None,
) -> None:
    """Split a run into the phases of the paper's section IV: A approach, B exploration, C insertion, D holding."""
    from deftrack_cli.commands.segment import STDOUT, segment_log
    from deftrack_cli.segment import segments_json

    result, text = segment_log(log, options, config_path=config, preset=preset, out=out, force=force, warn=warn,
                               sinks=result_sinks(rrd, viewer, connect, plot, plot_size, time_window),
                               overrides=contact_overrides(free_space_until, force_bias))
    if out is not None and str(out) == STDOUT:
        note(text)
        typer.echo(segments_json(result))
    else:
        typer.echo(text)
