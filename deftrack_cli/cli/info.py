"""``deftrack info LOG``: what a log contains and what the reader assumed."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from deftrack_cli.cli.common import reads_logs, user_errors


@user_errors
@reads_logs
def info(
    log: Annotated[Path, typer.Argument(metavar="LOG", help="MCAP file, ROS 1 .bag, ROS 2 bag folder or CSV.",
                                             show_default=False)],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of the table.")] = False,
    options: Any = None,
) -> None:
    """Describe a log: format, duration, streams (role, count, rate, jitter, gaps, units) and assumptions."""
    from deftrack_cli.inspect import describe_log, format_description

    description = describe_log(log, options)
    typer.echo(json.dumps(description, indent=2) if as_json else format_description(description))
