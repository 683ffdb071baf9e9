"""``deftrack estimate LOG``: environment stiffness and damping over time, and the control-law replay."""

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
def estimate(
    log: LogArg,
    config: ConfigFile = None,
    preset: Preset = None,
    normal: Annotated[str | None, typer.Option(
        "--normal", help="Contact normal into the environment: x, y, z, -x, -y, -z or 'nx,ny,nz'.")] = None,
    deformation: Annotated[float | None, typer.Option(
        "--deformation", help="Desired deformation x_d of the control law [m].")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Per-sample table, .csv or .parquet.")] = None,
    summary: Annotated[Path | None, typer.Option("--summary", help="Summary as JSON.")] = None,
    method: Annotated[str, typer.Option(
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
    free_space_until: FreeSpaceUntil = None,
    force_bias: ForceBias = None,
    options: Any = None,
) -> None:
    """Estimate the environment stiffness/damping (EKF, paper eqs. 6-15) and replay the control law (1)-(2)."""
    from deftrack_cli.estimate import estimate_log
    from deftrack_cli.methods import METHODS
    from deftrack_cli.viz.view import ResultSinks

    if method not in METHODS:
        raise typer.BadParameter(f"must be one of {', '.join(METHODS)}", param_hint="--method")

    _, text = estimate_log(log, options, config_path=config, preset=preset, normal=normal,
                           deformation_m=deformation, out=out, summary_path=summary, force=force, warn=warn,
                           sinks=ResultSinks(rrd, viewer, connect, plot),
                           overrides=contact_overrides(free_space_until, force_bias), method=method, compare=compare)
    typer.echo(text)
