"""``deftrack view`` as a library call: read a log, analyse it (:func:`deftrack_cli.analysis.estimate_run`) and
show it in the sinks asked for (:mod:`deftrack_cli.viz.sinks`: Rerun recording, viewer, Fig. 8 plot)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from deftrack_cli.control import ControlOverrides
from deftrack_cli.errors import DataError
from deftrack_cli.io.base import LogPath, ReadOptions
from deftrack_cli.viz import FigureOptions
from deftrack_cli.viz.sinks import ResultSinks, sink_session


def view_log(log: LogPath, options: ReadOptions | None = None, *, config_path: str | Path | None = None,
             preset: str | None = None, normal: str | None = None, control: ControlOverrides | None = None,
             rrd: str | Path | None = None, spawn: bool = False, connect_url: str | None = None,
             plot: str | Path | None = None, figure: FigureOptions | None = None, force: bool = False,
             progress: bool | None = None, warn: Callable[[str], None] | None = None) -> str:
    """Analyse ``log`` and send it to the sinks asked for; return what was written, for stdout.

    With no sink and no plot the viewer is spawned (that is what ``view`` means).  A log without
    contact is still shown (pose, command, wrench) with a warning instead of an analysis.  ``control``:
    the control law's values from the command line; ``figure``: the --plot figure's size and window.

    Raises
    ------
    OutputError, ViewerError, ConfigError, LogError
        Bad output path, unreachable viewer without ``--rrd``, bad option, unreadable log.
    """
    from deftrack_cli.analysis import ANALYSIS_STAGES, estimate_run
    from deftrack_cli.commands.reading import read_warmed
    from deftrack_cli.config import load_config
    from deftrack_cli.contact import parse_normal
    from deftrack_cli.io.reading_notes import notes_that_matter
    from deftrack_cli.progress import StageBar

    say = warn or (lambda _message: None)
    if rrd is None and connect_url is None and plot is None:
        spawn = True
    sinks = ResultSinks(None if rrd is None else Path(rrd), spawn, connect_url, None if plot is None else Path(plot),
                        figure or FigureOptions())
    config = load_config(config_path, preset)
    normal_vec = parse_normal(normal) if normal is not None else None
    with StageBar("view", {**ANALYSIS_STAGES, "show": 2.0}, enabled=progress) as bar, \
            sink_session(sinks, force=force, warn=say) as session:
        assert session is not None
        with bar.reading():
            run = read_warmed(log, options or ReadOptions())
        told = notes_that_matter(run.notes)  # now: they may explain an error of the analysis
        for message in told:
            say(message)
        session.show_streams(run)  # logged and encoded beside the analysis
        result = None
        try:
            result = estimate_run(run, config, normal=normal_vec, control=control, stage=bar.stage)
        except DataError as err:
            say(f"{err}; showing the logged data without an analysis")
        else:
            for message in result.warnings:
                if message not in told:  # the reader's warnings lead result.warnings too
                    say(message)
        bar.stage("show")
        session.send(run, result)
    return "\n".join(session.lines)
