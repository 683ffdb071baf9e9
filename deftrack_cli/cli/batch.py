"""``deftrack batch PATHS... --out results.parquet``: estimate (and segment) many logs, one row per run."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from deftrack_cli.cli.common import ConfigFile, Force, Preset, reads_logs, user_errors

SHORT_HELP = "Many logs, over a parameter grid, into one table."
EXAMPLES = (
    ("every log of a folder, on two processes", "deftrack batch sample_logs -o results.parquet --jobs 2"),
    ("a sweep of the observer's process noise (a grid over all logs)",
     "deftrack batch 'runs/*.mcap' -o sweep.csv --set observer.process_psd=[0.1,4e6,1,10],[0.1,4e5,1,10]"),
    ("on an existing Dask cluster", "deftrack batch runs -o results.parquet --scheduler tcp://cluster:8786"),
)


@user_errors
@reads_logs
def batch(
    paths: Annotated[list[str], typer.Argument(
        metavar="PATH", show_default=False,
        help="Log files, folders (searched recursively for *.mcap, *.bag, *.csv and ROS 2 bag folders) "
             "and glob patterns.")],
    out: Annotated[Path, typer.Option("--out", "-o", metavar="FILE",
                                      help="Results table, .parquet or .csv (one row per run).", show_default=False)],
    jobs: Annotated[int | None, typer.Option(
        "--jobs", metavar="N", min=1, help="Local worker processes; 1 runs in this process.  [default: the CPU "
                                           "count]", show_default=False)] = None,
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", metavar="tcp://HOST:PORT",
        help="Run on an existing Dask distributed scheduler; its workers must see the logs at the same paths.")] = None,
    scheduler_timeout: Annotated[float, typer.Option(
        "--scheduler-timeout", metavar="SECONDS", min=0.1,
        help="How long to wait for the scheduler and its first worker [s].")] = 5.0,
    sets: Annotated[list[str] | None, typer.Option(
        "--set", metavar="KEY=V1,V2",
        help="Sweep a configuration key over values in TOML syntax, e.g. observer.process_psd=[0.1,4e6,1,10],"
             "[0.1,1e7,1,10]; several --set make a grid.")] = None,
    config: ConfigFile = None,
    preset: Preset = None,
    no_segment: Annotated[bool, typer.Option("--no-segment", help="Only estimate; skip the phase segmentation.")]
    = False,
    force: Force = False,
    options: Any = None,
) -> None:
    """Estimate (and segment) many logs, over a parameter grid, into one table; a failed run is recorded, not fatal."""
    from deftrack_cli.commands.batch import run_batch

    result = run_batch(paths, out, sets=sets or (), config_path=config, preset=preset, options=options,
                       segment=not no_segment, jobs=jobs, scheduler=scheduler, scheduler_timeout_s=scheduler_timeout,
                       force=force)
    typer.echo(result.report())
