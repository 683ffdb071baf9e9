"""``deftrack view`` as a library call: read a log, run the whole analysis (contact, EKF,
control-law replay, phases) and show it in Rerun and/or as the static Fig. 8 figure.

Order matters for the user: output paths are checked and the viewer is reached *before* the
analysis runs, so a bad path or a missing display is reported in seconds, not after minutes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from deftrack_cli.errors import DataError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.model import Role, Run


def run_phases(run: Run, contacts: Sequence[Any], config: Any) -> tuple[Any, ...]:
    """Phase intervals A-D of ``run`` from :func:`deftrack_cli.phases.segment_phases`."""
    from deftrack_cli.config import section
    from deftrack_cli.phases import PhaseConfig, segment_phases

    pose = run.pose
    cmd = run.get(Role.CMD_POSE)
    segmentation = segment_phases(
        pose.t_ns, pose.position_m, pose.quaternion_xyzw, contacts, PhaseConfig.from_config(section(config, "phases")),
        cmd_t_ns=None if cmd is None else cmd.t_ns, cmd_quat_xyzw=None if cmd is None else cmd.quaternion_xyzw,
        origin_ns=run.start_ns)
    return tuple(segmentation.intervals)


def view_log(log: str | Path, options: ReadOptions | None = None, *, config_path: str | Path | None = None,
             preset: str | None = None, normal: str | None = None, deformation_m: float | None = None,
             rrd: str | Path | None = None, spawn: bool = False, connect_url: str | None = None,
             plot: str | Path | None = None, force: bool = False, progress: bool | None = None,
             warn: Callable[[str], None] | None = None) -> str:
    """Analyse ``log`` and send it to the sinks asked for; return what was written, for stdout.

    With no sink and no plot the viewer is spawned (that is what ``view`` means).  A log without
    contact is still shown (pose, command, wrench) with a warning instead of an analysis.

    Raises
    ------
    OutputError, ViewerError, ConfigError, LogError
        Bad output path, unreachable viewer without ``--rrd``, bad option, unreadable log.
    """
    from deftrack_cli.analysis import estimate_run
    from deftrack_cli.config import load_config
    from deftrack_cli.contact import parse_normal
    from deftrack_cli.io import read_run
    from deftrack_cli.progress import Progress
    from deftrack_cli.viz.plot import check_plot_path, plot_fig8
    from deftrack_cli.viz.rerun_view import close_recording, log_run, open_recording

    say = warn or (lambda _message: None)
    if rrd is None and connect_url is None and plot is None:
        spawn = True
    if plot is not None:
        check_plot_path(plot, force=force)
    config = load_config(config_path, preset)
    normal_vec = parse_normal(normal) if normal is not None else None
    recording = None
    if rrd is not None or spawn or connect_url is not None:
        recording = open_recording("deftrack", rrd, spawn=spawn, connect_url=connect_url, force=force)
        if recording.viewer_error is not None:
            say(f"{recording.viewer_error} (still writing {rrd})")
    stages = ["read", "contact", "observer", "control", "metrics", "phases", "rerun", "plot"]
    bar = Progress("view", len(stages), enabled=progress)
    lines: list[str] = []
    try:
        bar.update(0, "reading")
        run = read_run(log, options or ReadOptions())
        table = None
        phases: tuple[Any, ...] = ()
        rest = surface_normal = None
        try:
            result = estimate_run(run, config, normal=normal_vec, deformation_m=deformation_m,
                                  stage=lambda label: bar.update(stages.index(label), label))
        except DataError as err:
            say(f"{err}; showing the logged data without an analysis")
        else:
            for message in result.warnings:
                say(message)
            table = result.table
            rest, surface_normal = result.geometry.rest_position_m, result.geometry.normal
            bar.update(stages.index("phases"), "phases")
            try:
                phases = run_phases(run, result.contacts, config)
            except DataError as err:
                say(f"{err}; showing the run without phases")
        bar.update(stages.index("rerun"), "rerun")
        if recording is not None:
            log_run(recording, run, table, phases, rest_position_m=rest, normal=surface_normal)
            reached = recording.viewer_url is not None and recording.viewer_error is None
            written = close_recording(recording)
            if written is not None:
                lines.append(f"wrote {written}")
            if reached and recording.viewer_error is not None:  # the viewer went away while streaming
                say(str(recording.viewer_error))
            elif reached:
                lines.append(f"streamed to the Rerun viewer at {recording.viewer_url}")
        bar.update(stages.index("plot"), "plot")
        if plot is not None:
            lines.append(f"wrote {plot_fig8(run, table, phases, plot, force=force)}")
    except BaseException:
        if recording is not None:
            close_recording(recording, discard=True)
        raise
    finally:
        bar.close()
    return "\n".join(lines)
