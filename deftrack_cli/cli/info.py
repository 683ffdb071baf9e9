"""``deftrack info LOG``: what a log contains and what the reader assumed."""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer

from deftrack_cli.cli.common import LogArg, reads_logs, user_errors


@user_errors
@reads_logs
def info(
    log: LogArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of the table.")] = False,
    options: Any = None,
) -> None:
    """Describe a log: format, duration, streams (role, count, rate, jitter, gaps, units) and assumptions."""
    from deftrack_cli.inspect import describe_log, format_description

    description = describe_log(log, options)
    typer.echo(json.dumps(description, indent=2) if as_json else format_description(description))
