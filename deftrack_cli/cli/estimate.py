"""``deftrack estimate LOG``: environment stiffness and damping over time, and the control-law replay."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import typer

from deftrack_cli.cli.common import (
    ConfigFile,
    ControlPeriod,
    Deformation,
    Force,
    ForceBias,
    FreeSpaceUntil,
    Kp,
    LogArg,
    Normal,
    Preset,
    RobotStiffness,
    contact_overrides,
    control_overrides,
    note,
    reads_logs,
    user_errors,
    warn,
)
from deftrack_cli.cli.viz_options import Connect, Plot, PlotSize, Rrd, TimeWindow, Viewer, result_sinks

SHORT_HELP = "Stiffness and damping over time (EKF), control-law replay."
EXAMPLES = (
    ("the estimate, its per-sample table and the JSON summary",
     "deftrack estimate sample_logs/press.mcap -o est.csv --summary est.json"),
    ("the summary as JSON on stdout (the table goes to stderr)",
     "deftrack estimate sample_logs/assembly.bag --summary - | jq .truth_metrics"),
    ("a CSV whose column names say no units, in mm and ms; the law replayed with your gains",
     "deftrack estimate press_mm.csv --units position=mm --units time=ms --kp 0.05 --deformation 3mm"),
    ("and the Fig. 8 figure", "deftrack estimate sample_logs/assembly.bag --plot assembly.png"),
)


@user_errors
@reads_logs
def estimate(
    log: LogArg,
    out: Annotated[Path | None, typer.Option("--out", "-o", metavar="FILE",
                                             help="Per-sample table, .csv or .parquet.")] = None,
    summary: Annotated[Path | None, typer.Option(
        "--summary", metavar="FILE.json", help="Summary as JSON; - writes it to stdout (the table then goes to "
                                               "stderr).")] = None,
    config: ConfigFile = None,
    preset: Preset = None,
    normal: Normal = None,
    deformation: Deformation = None,
    kp: Kp = None,
    robot_stiffness: RobotStiffness = None,
    control_period: ControlPeriod = None,
    method: Annotated[Literal["ekf", "rls", "window-ls", "hunt-crossley"], typer.Option(
        "--method", help="Estimator reported: ekf (the paper's filter), rls (recursive least squares with "
        "forgetting), window-ls (sliding-window least squares) or hunt-crossley (k δ^n + λ δ^n δ̇, "
        "as dF/dδ).")] = "ekf",
    compare: Annotated[bool, typer.Option(
        "--compare", help="Run every method on the same contact geometry and show them side by side.")] = False,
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
    """Estimate the environment stiffness and damping over time with the EKF of the paper (eqs. 6-15)
    or another estimator, replay the deformation-tracking control law (eqs. 1-2) and compare it with
    the logged command."""
    from deftrack_cli.commands.estimate import estimate_log, is_stdout, summary_json

    result, text = estimate_log(log, options, config_path=config, preset=preset, normal=normal,
                                control=control_overrides(deformation, kp, robot_stiffness, control_period),
                                out=out, summary_path=summary, force=force, warn=warn,
                                sinks=result_sinks(rrd, viewer, connect, plot, plot_size, time_window),
                                overrides=contact_overrides(free_space_until, force_bias), method=method,
                                compare=compare)
    if is_stdout(summary):
        note(text)
        typer.echo(summary_json(result.summary))
    else:
        typer.echo(text)
