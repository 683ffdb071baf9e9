"""``deftrack info LOG``: what a log contains and what the reader assumed."""

from __future__ import annotations

import json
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
)


@user_errors
def info(
    log: Annotated[Path, typer.Argument(metavar="LOG", help="MCAP file, ROS 1 .bag, ROS 2 bag folder or CSV.",
                                             show_default=False)],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of the table.")] = False,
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
    """Describe a log: format, duration, streams (role, count, rate, jitter, gaps, units) and assumptions."""
    from deftrack_cli.inspect import describe_log, format_description

    options = read_options(pose_topic, wrench_topic, cmd_topic, tool_frame, wrench_frame, columns, units, rate,
                           allow_clock_jumps)
    description = describe_log(log, options)
    typer.echo(json.dumps(description, indent=2) if as_json else format_description(description))
