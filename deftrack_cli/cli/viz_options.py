"""Options shared by the commands that show results (estimate, segment, simulate, view).

``--rrd PATH``, ``--viewer``, ``--connect URL`` choose where the Rerun recording goes; ``--plot
PATH`` writes the static Fig. 8 figure.  Only typer and the standard library at module level:
deftrack_cli.viz.rerun_view (the only rerun importer) is imported when a sink is opened.

Use in a command::

    check_outputs(rrd, plot, force=force)           # fail on a bad path before any work
    with rerun_sink(rrd, viewer, connect, force=force) as recording:
        result = ...                                # the analysis
        if recording is not None:
            log_run(recording, run, table, phases, rest_position_m=..., normal=...)
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from deftrack_cli.cli.common import warn

Rrd = Annotated[Path | None, typer.Option(
    "--rrd", metavar="FILE.rrd", dir_okay=False, help="Save a Rerun recording here; works without a display.")]
Viewer = Annotated[bool, typer.Option(
    "--viewer", help="Spawn the Rerun viewer (shipped with rerun-sdk) and stream the results to it.")]
Connect = Annotated[str | None, typer.Option(
    "--connect", metavar="URL",
    help="Stream to a Rerun viewer already running, e.g. rerun+http://laptop:9876/proxy.")]
Plot = Annotated[Path | None, typer.Option(
    "--plot", metavar="FILE.png", dir_okay=False,
    help="Write a figure like the paper's Fig. 8 (.png, .svg or .pdf).")]


class _Parsed:
    """A figure option's parsed value (a class of its own: typer reads a tuple as several arguments)."""

    def __init__(self, value: Any) -> None:
        self.value = value


def _figure_parser(parse: Any) -> Any:
    def parser(text: Any) -> _Parsed | None:
        if text is None or isinstance(text, _Parsed):
            return text
        try:
            return _Parsed(parse(str(text)))
        except ValueError as err:
            raise typer.BadParameter(str(err)) from None

    return parser


def _size(text: str) -> Any:
    from deftrack_cli.viz import parse_plot_size

    return parse_plot_size(text)


def _window(text: str) -> Any:
    from deftrack_cli.viz import parse_time_window

    return parse_time_window(text)


PlotSize = Annotated[_Parsed | None, typer.Option(
    "--plot-size", metavar="WxH", parser=_figure_parser(_size),
    help="Size of the --plot figure [in], or with a unit: 7x5, 88mmx110mm (a paper column).  [default: 9x10 in]")]
TimeWindow = Annotated[_Parsed | None, typer.Option(
    "--time-window", metavar="START:END", parser=_figure_parser(_window),
    help="Draw only this stretch in the --plot figure [s since the start], e.g. 2:6, 3:, :10, 1500ms:4s.  "
         "[default: the whole run]")]


def result_sinks(rrd: Path | None, viewer: bool, connect: str | None, plot: Path | None,
                 plot_size: _Parsed | None = None, time_window: _Parsed | None = None) -> Any:
    """The :class:`deftrack_cli.viz.sinks.ResultSinks` the options ask for."""
    from deftrack_cli.viz import FigureOptions
    from deftrack_cli.viz.sinks import ResultSinks

    figure = FigureOptions(size_in=None if plot_size is None else plot_size.value,
                           time_window_s=None if time_window is None else time_window.value)
    if plot is None and (plot_size is not None or time_window is not None):
        warn("--plot-size and --time-window shape the --plot figure; without --plot they are ignored")
    return ResultSinks(rrd, viewer, connect, plot, figure)


def check_outputs(rrd: Path | None, plot: Path | None, *, force: bool = False) -> None:
    """Refuse bad ``--rrd`` / ``--plot`` paths up front (exists without --force, bad suffix, no folder)."""
    if plot is not None:
        from deftrack_cli.viz.plot import check_plot_path

        check_plot_path(plot, force=force)
    if rrd is not None:
        from deftrack_cli.errors import OutputError

        if rrd.suffix.lower() != ".rrd":
            raise OutputError(f"{rrd}: a Rerun recording must end in .rrd")
        if rrd.exists() and not force:
            raise OutputError(f"{rrd}: already exists; pass --force to overwrite it")
        parent = rrd.parent if str(rrd.parent) else Path(".")
        if not parent.is_dir():
            raise OutputError(f"{rrd}: the folder {parent} does not exist")


def open_sink(rrd: Path | None, viewer: bool, connect: str | None, *, force: bool = False,
              app_id: str = "deftrack") -> Any | None:
    """Open the Rerun recording the options ask for, or return None when none is asked for.

    An unreachable viewer is one sentence: an error (ViewerError, exit 1) without ``--rrd``, a
    warning with it (the file is still written).
    """
    if rrd is None and not viewer and connect is None:
        return None
    from deftrack_cli.viz.rerun_view import open_recording

    recording = open_recording(app_id, rrd, spawn=viewer, connect_url=connect, force=force)
    if recording.viewer_error is not None:
        warn(f"{recording.viewer_error} (still writing {rrd})")
    return recording


def close_sink(recording: Any | None, *, discard: bool = False) -> Path | None:
    """Finish the recording: flush, move the .rrd into place (or delete it with ``discard``)."""
    if recording is None:
        return None
    from deftrack_cli.viz.rerun_view import close_recording

    had_error = recording.viewer_error is not None
    path = close_recording(recording, discard=discard)
    if not had_error and recording.viewer_error is not None:
        warn(str(recording.viewer_error))
    return path


@contextlib.contextmanager
def rerun_sink(rrd: Path | None, viewer: bool, connect: str | None, *, force: bool = False,
               app_id: str = "deftrack") -> Iterator[Any | None]:
    """:func:`open_sink` ... :func:`close_sink`; on an exception the partial .rrd is discarded."""
    recording = open_sink(rrd, viewer, connect, force=force, app_id=app_id)
    try:
        yield recording
    except BaseException:
        close_sink(recording, discard=True)
        raise
    close_sink(recording)
