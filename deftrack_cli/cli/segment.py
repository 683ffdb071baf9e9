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
    reads_logs,
    user_errors,
    warn,
)
from deftrack_cli.cli.viz_options import Connect, Plot, Rrd, Viewer


@user_errors
@reads_logs
def segment(
    log: LogArg,
    out: Annotated[Path | None, typer.Option("--out", help="Intervals as .csv or .json.")] = None,
    config: ConfigFile = None,
    preset: Preset = None,
    force: Force = False,
    rrd: Rrd = None,
    viewer: Viewer = False,
    connect: Connect = None,
    plot: Plot = None,
    free_space_until: FreeSpaceUntil = None,
    force_bias: ForceBias = None,
    options: Any = None,
) -> None:
    """Split a run into the phases of the paper's section IV: A approach, B exploration, C insertion, D holding."""
    from deftrack_cli.segment import segment_log
    from deftrack_cli.viz.view import ResultSinks

    _, text = segment_log(log, options, config_path=config, preset=preset, out=out, force=force, warn=warn,
                          sinks=ResultSinks(rrd, viewer, connect, plot),
                          overrides=contact_overrides(free_space_until, force_bias))
    typer.echo(text)
