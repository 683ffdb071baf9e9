"""``deftrack info LOG``: what a log contains and what the reader assumed."""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer

from deftrack_cli.cli.common import LogArg, reads_logs, user_errors

SHORT_HELP = "What a log holds (streams, rates, units) and what was assumed."
EXAMPLES = (
    ("the streams of a log, their rates and units, and every assumption", "deftrack info sample_logs/press.mcap"),
    ("the same as JSON", "deftrack info sample_logs/assembly.bag --json | jq '.streams[].topic'"),
    ("a CSV whose columns say no units, read in mm and ms",
     "deftrack info press_mm.csv --units position=mm --units time=ms"),
)


@user_errors
@reads_logs
def info(
    log: LogArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of the table.")] = False,
    options: Any = None,
) -> None:
    """Describe a log: format, duration, streams (role, count, rate, jitter, gaps, units) and assumptions."""
    from deftrack_cli.commands.info import describe_log, format_description

    description = describe_log(log, options)
    typer.echo(json.dumps(description, indent=2) if as_json else format_description(description))
