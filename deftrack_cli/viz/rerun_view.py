"""Rerun output: the only module that imports rerun (lazily, inside functions).

Three sinks, any combination: an ``.rrd`` file (written atomically, works headless), a viewer
spawned from the ``rerun`` executable that rerun-sdk ships, and a viewer already running
elsewhere (``rerun+http://host:9876/proxy``).  Rerun's own spawn/connect block for 5-11 s and
only fail in ``flush``, so reachability is checked here first, with short timeouts: no display
or no listener is reported in one sentence (:class:`ViewerError`) within a few seconds.

Everything is logged on two timelines: ``log_time`` (the log's absolute stamps) and ``time``
(duration since the run's first sample), built once per stamp array and shared by the entities
logged at those stamps.  Data goes in with one ``send_columns`` call per entity; stamps are passed
as ``datetime64[ns]`` / ``timedelta64[ns]`` (int64 numbers would be taken as seconds and come back
as nulls), scalars as arrow arrays over the numpy buffers (no per-sample Python).

Two steps, so that ``deftrack view`` overlaps the Rerun encoding with the analysis:
:func:`log_streams` right after reading (what the log carries, complete up to STREAM_MAX_ROWS),
:func:`log_run` once the analysis is done (its table, every k-th row past ANALYSIS_MAX_ROWS).

Entity layout (the default blueprint of :func:`fig8_blueprint` opens on it)::

    world/tcp, world/cmd               Transform3D (measured / commanded tool pose) + axes (decimated)
    world/tcp_path, world/cmd_path     LineStrips3D (static, decimated)
    world/force                        Arrows3D at the TCP (decimated)
    world/environment/rest, /surface, /normal   rest position x_e,eq, contact plane, normal
    plots/position/measured, plots/position/commanded, plots/wrench/force
                                       Scalars of the logged streams, one instance per axis that has
                                       data (positions: per axis that travels), positions in mm from
                                       the measured start
    plots/stiffness/truth, plots/damping/truth   the logged truth on the estimated axes (log_run)
    plots/<panel>/analysis             Scalars of the analysis table, one entity per panel, one
                                       instance per signal and axis with data (e.g. stiffness: +2σ,
                                       −2σ, estimate; force: desired, measured, in the analysis' sign
                                       convention); lengths in mm
    plots/force/measured               the logged force, only when there is no analysis
    plots/<panel>/phase_boundaries     vertical lines at the phase boundaries, on every panel
    plots/phase/<A..D>, plots/phase/truth        phase lanes (value = phase index)
    phases                             TextLog, one entry per phase boundary with its evidence

Rerun draws no dashed lines: commanded, desired and truth lines get regular NaN gaps
(:func:`_dashed`), measured and estimated ones are solid; the colour is the axis everywhere.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deftrack_cli.errors import ConfigError, ViewerError
from deftrack_cli.model import PHASE_LABELS, POSE_COLUMNS, WRENCH_COLUMNS, FloatArray, IntArray, Role, Run, Stream
from deftrack_cli.viz import (
    AXIS_COLORS,
    AXIS_NAMES,
    PhaseLike,
    darken,
    lighten,
    phase_color,
)
from deftrack_cli.viz.series import (
    PANELS,
    Series,
    decimation_stride,
    first_values,
    for_display,
    logged_force_series,
    moving_axes,
    only_axes,
    stream_series,
    table_series,
)

RGBA = tuple[int, int, int, int]
BOUNDARY_COLOR: RGBA = (200, 200, 200, 150)

APP_ID = "deftrack"
TIMELINE_STAMP = "log_time"  # absolute stamps of the log (timestamp timeline)
TIMELINE_SINCE_START = "time"  # since the run's first sample (duration timeline)

# What a viewer can usefully show, written fast enough for `deftrack view` of 1 h at 1 kHz.
# The logged streams keep every sample up to STREAM_MAX_ROWS (an hour at 1 kHz, then every k-th):
# rerun encodes them while the analysis runs.  The analysis table can only be logged after it,
# so it keeps every row up to ANALYSIS_MAX_ROWS (4 min at 1 kHz; an hour at 69 Hz, plenty for
# estimates that settle in ~0.3 s), then every k-th: those rows are encoded after the analysis,
# while the user waits for the viewer.
STREAM_MAX_ROWS = 4_000_000
ANALYSIS_MAX_ROWS = 250_000
CHUNK_MAX_ROWS = 32_768  # rows per send_columns call of a time series: ~2 MB, the size rerun's batcher aims at
SCENE_MAX_RATE_HZ = 30.0  # transforms and force arrows of the 3D view
PATH_MAX_POINTS = 20_000
AXES_LENGTH_M = 0.05
ARROW_MAX_LENGTH_M = 0.15  # the 99th-percentile force is drawn this long at the most
ARROW_MIN_LENGTH_M = 0.02
SURFACE_HALF_SIZE_M = 0.15
SURFACE_MIN_HALF_SIZE_M = 0.03

DEFAULT_VIEWER_PORT = 9876
PROBE_TIMEOUT_S = 1.5
SPAWN_TIMEOUT_S = 4.0
FLUSH_TIMEOUT_S = 30.0

_SCHEME_PORTS = {"rerun": 443, "rerun+http": 80, "rerun+https": 443}
_SPAWNED: list[subprocess.Popen[bytes]] = []


@dataclass
class Recording:
    """An open recording and where it goes; make it with :func:`open_recording`.

    ``viewer_error`` is set when a viewer was asked for but cannot be reached while an ``.rrd``
    still is written; the caller reports it.  The rerun stream itself is made on first use of
    :attr:`stream` (importing rerun takes ~0.5 s; ``deftrack view`` pays it beside the analysis).
    """

    rrd_path: Path | None
    viewer_url: str | None
    viewer_error: ViewerError | None = None
    counts: dict[str, int] = field(default_factory=dict)  # entity path -> temporal rows logged
    _make_stream: Callable[[], Any] | None = field(default=None, repr=False)
    _stream: Any = field(default=None, repr=False)  # rerun.RecordingStream once made
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _streams_run: Run | None = field(default=None, repr=False)  # the run log_streams logged
    _stack: contextlib.ExitStack = field(default_factory=contextlib.ExitStack, repr=False)
    _closed: bool = False

    @property
    def stream(self) -> Any:
        """The rerun.RecordingStream with its sinks and the Fig. 8 blueprint (made on first use)."""
        with self._lock:
            if self._stream is None:
                assert self._make_stream is not None, "a Recording comes from open_recording"
                self._stream = self._make_stream()
            return self._stream


# --------------------------------------------------------------------------------------- sinks


def parse_viewer_url(url: str) -> tuple[str, int]:
    """Host and port of a ``rerun+http://host:port/proxy`` URL.

    Raises
    ------
    ConfigError
        Not a Rerun gRPC URL.
    """
    parsed = urllib.parse.urlsplit(url)
    if parsed.scheme not in _SCHEME_PORTS or not parsed.hostname or parsed.path.rstrip("/") != "/proxy":
        raise ConfigError(f"--connect {url!r} is not a Rerun viewer URL; use one like "
                          "rerun+http://HOST:9876/proxy")
    try:
        port = parsed.port or _SCHEME_PORTS[parsed.scheme]
    except ValueError:
        raise ConfigError(f"--connect {url!r} has a bad port; use one like rerun+http://HOST:9876/proxy") from None
    return parsed.hostname, port


def _listening(host: str, port: int, timeout_s: float) -> str | None:
    """None if something accepts TCP connections at host:port, else the reason it does not."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except TimeoutError:
        return f"no answer within {timeout_s:g} s"
    except OSError as err:
        return err.strerror or str(err)


def has_display() -> bool:
    """Whether a native window can open (X11 / Wayland on Linux; assumed elsewhere)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_executable() -> str | None:
    """The ``rerun`` executable installed with rerun-sdk (next to Python first, then PATH)."""
    name = "rerun.exe" if sys.platform == "win32" else "rerun"
    beside = Path(sys.executable).parent / name
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    return shutil.which("rerun")


def connect_viewer(url: str) -> str:
    """Check that a viewer listens at ``url``; return the URL.

    Raises
    ------
    ConfigError
        Malformed URL.
    ViewerError
        Nothing listens there (checked with a TCP connect of at most PROBE_TIMEOUT_S).
    """
    host, port = parse_viewer_url(url)
    reason = _listening(host, port, PROBE_TIMEOUT_S)
    if reason is not None:
        raise ViewerError(f"no Rerun viewer is reachable at {url} ({reason}); start one there with `rerun` "
                          "or save a file with --rrd instead")
    return url


def spawn_viewer(port: int | None = None) -> str:
    """Start the Rerun viewer (or reuse one already listening on ``port``); return its URL.

    ``port`` defaults to DEFAULT_VIEWER_PORT (9876, the port rerun's own spawn uses).

    Raises
    ------
    ViewerError
        No display, no ``rerun`` executable, or the viewer did not come up within SPAWN_TIMEOUT_S.
    """
    port = DEFAULT_VIEWER_PORT if port is None else port
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if _listening("127.0.0.1", port, 0.2) is None:
        return url  # a viewer is already running there: use it, as rerun's own spawn does
    if not has_display():
        raise ViewerError("cannot open the Rerun viewer: there is no display (DISPLAY and WAYLAND_DISPLAY are "
                          "unset); save a file with --rrd and open it with `rerun FILE`, or stream to a viewer "
                          "elsewhere with --connect URL")
    exe = viewer_executable()
    if exe is None:
        raise ViewerError("cannot open the Rerun viewer: the `rerun` executable of rerun-sdk is not installed "
                          "or not on PATH; reinstall rerun-sdk or use --rrd")
    process = subprocess.Popen(
        [exe, "--port", str(port), "--memory-limit", "75%", "--expect-data-soon"],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True, env={**os.environ, "RERUN_APP_ONLY": "true"},
    )
    deadline = time.monotonic() + SPAWN_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise ViewerError(f"the Rerun viewer ({exe}) exited at start with code {process.returncode}; "
                              "run `rerun` by hand to see why, or use --rrd")
        if _listening("127.0.0.1", port, 0.2) is None:
            _SPAWNED.append(process)  # it outlives us (own session); keep the handle so it is not reaped early
            return url
        time.sleep(0.1)
    process.kill()  # started but never listened: do not leave it behind
    process.wait(timeout=5)
    raise ViewerError(f"the Rerun viewer ({exe}) did not listen on port {port} within {SPAWN_TIMEOUT_S:g} s; "
                      "run `rerun` by hand to see why, or use --rrd")


def open_recording(
    app_id: str = APP_ID,
    rrd_path: str | Path | None = None,
    spawn: bool = False,
    connect_url: str | None = None,
    *,
    force: bool = False,
    spawn_port: int | None = None,
    recording_id: str | None = None,
) -> Recording:
    """Open a recording that goes to an ``.rrd`` file and/or a viewer, with the Fig. 8 blueprint.

    Paths and viewers are checked now; rerun itself is imported and its stream made when the
    recording is first used (:attr:`Recording.stream`).

    Parameters
    ----------
    app_id : str
        Rerun application id (recordings of one id share the viewer's blueprint).
    rrd_path : path or None
        Save here; written to a temporary sibling and renamed by :func:`close_recording`.
    spawn : bool
        Start the viewer (``--viewer``).
    connect_url : str or None
        Stream to a running viewer (``--connect``).
    force : bool
        Overwrite an existing ``rrd_path``.
    spawn_port : int or None
        Port of the spawned viewer, DEFAULT_VIEWER_PORT when None.
    recording_id : str or None
        Rerun recording id, random when None.

    Raises
    ------
    OutputError
        ``rrd_path`` exists (without ``force``) or its folder does not.
    ViewerError
        A viewer was asked for, cannot be reached, and no ``rrd_path`` was given.  With an
        ``rrd_path`` the error is kept in ``Recording.viewer_error`` instead.
    """
    from deftrack_cli.io.atomic import atomic_output

    if rrd_path is None and not spawn and connect_url is None:
        raise ValueError("open_recording needs at least one sink (rrd_path, spawn or connect_url)")
    if spawn and connect_url is not None:
        raise ConfigError("--viewer and --connect both ask for a viewer; pass only one of them")
    stack = contextlib.ExitStack()
    tmp: Path | None = None
    if rrd_path is not None:
        tmp = stack.enter_context(atomic_output(Path(rrd_path), force=force))  # refuses before any work
    url: str | None = None
    viewer_error: ViewerError | None = None
    try:
        if connect_url is not None:
            url = connect_viewer(connect_url)
        elif spawn:
            url = spawn_viewer(spawn_port)
    except ViewerError as err:
        if tmp is None:
            stack.close()
            raise
        viewer_error = err
    except BaseException:
        _discard(stack)
        raise

    def make_stream() -> Any:
        import rerun as rr

        stream = rr.RecordingStream(app_id, recording_id=recording_id)
        # Only our timelines: rerun's automatic wall-clock `log_time` / `log_tick` would clash with ours.
        stream.set_log_time_enabled(False)
        stream.set_log_tick_enabled(False)
        sinks: list[Any] = []
        if tmp is not None:
            sinks.append(rr.FileSink(tmp))
        if url is not None:
            sinks.append(rr.GrpcSink(url))
        stream.set_sinks(*sinks, default_blueprint=fig8_blueprint())
        return stream

    return Recording(rrd_path=None if rrd_path is None else Path(rrd_path), viewer_url=url,
                     viewer_error=viewer_error, _make_stream=make_stream, _stack=stack)


def _discard(stack: contextlib.ExitStack) -> None:
    # Leaving atomic_output with an exception deletes the temporary file and keeps the target as it was.
    err = RuntimeError("recording discarded")
    stack.__exit__(type(err), err, None)


def close_recording(recording: Recording, *, discard: bool = False) -> Path | None:
    """Flush every sink, move the ``.rrd`` into place and return its path (None when not saving).

    With ``discard`` (the command failed) the temporary file is removed and an existing target is
    left untouched.  A viewer that went away during streaming sets ``recording.viewer_error``.
    """
    if recording._closed:
        return recording.rrd_path
    recording._closed = True
    if discard and recording._stream is None:  # nothing was logged: no need to make the stream
        _discard(recording._stack)
        return None
    try:
        stream = recording.stream
        try:
            stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except Exception as err:  # rerun raises a plain RuntimeError when a gRPC sink is gone
            if recording.viewer_url is None:
                raise
            recording.viewer_error = ViewerError(f"the Rerun viewer at {recording.viewer_url} stopped receiving "
                                                 f"({err}); use --rrd to keep a file")
        stream.disconnect()
    except BaseException:
        _discard(recording._stack)
        raise
    if discard:
        _discard(recording._stack)
        return None
    recording._stack.close()
    return recording.rrd_path


# ------------------------------------------------------------------------------------ blueprint


BLUEPRINT_LEGENDS = {  # what each panel's line styles mean, in its title (the legend only names the lines)
    "position": "dashed: commanded", "deformation": "dashed: desired", "force": "dashed: desired",
    "stiffness": "dashed: truth, thin: ±2σ", "damping": "dashed: truth",
}


def fig8_blueprint() -> Any:
    """Default layout, meant to read at a glance: the Fig. 8 panels in two columns (position,
    deformation, force with the raw logged wrench in a tab behind it; stiffness, damping, phase),
    the 3D scene and the phases with their evidence on the left, the blueprint and selection panels
    and the stream tree collapsed (they took 40 % of the window), the time panel on the time since
    the start."""
    import rerun.blueprint as rrb

    linked = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)

    def series_view(panel: str) -> Any:
        title, unit = PANELS[panel]
        styles = BLUEPRINT_LEGENDS.get(panel)
        name = f"{title} [{unit}]" + (f" ({styles})" if styles else "")
        return rrb.TimeSeriesView(origin=f"plots/{panel}", name=name, axis_x=linked,
                                  plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop))

    # two columns of three panels: each is tall enough for its legend (6-8 lines with three axes) and
    # for more than one tick label on its y axis
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="TCP path (white), command (blue), force (yellow), surface"),
                rrb.TextLogView(origin="phases", name="Phases and their evidence"),
                row_shares=[3.0, 2.0],
            ),
            rrb.Vertical(
                series_view("position"),
                series_view("deformation"),
                rrb.Tabs(series_view("force"), series_view("wrench")),
            ),
            rrb.Vertical(
                series_view("stiffness"),
                series_view("damping"),
                rrb.TimeSeriesView(origin="plots/phase", name="Task phase A-D (thin: the logged truth)", axis_x=linked,
                                   axis_y=rrb.ScalarAxis(range=(-0.5, 3.5)),
                                   plot_legend=rrb.PlotLegend(visible=False)),
                row_shares=[1.5, 0.9, 0.5],  # the stiffness legend has 10-12 lines with three axes
            ),
            column_shares=[1.0, 1.5, 1.5],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE_SINCE_START),
    )


# -------------------------------------------------------------------------------------- logging


class _Times:
    """The two timeline columns of one stamp array, as datetime64 / timedelta64 views.

    Those dtypes matter: int64 numbers would be read as seconds (and come back as nulls).
    """

    def __init__(self, t_ns: IntArray, start_ns: np.int64) -> None:
        self.t_ns = t_ns
        self.stamp = t_ns.view("datetime64[ns]")
        self.since_start = (t_ns - start_ns).view("timedelta64[ns]")

    def columns(self, start: int = 0, stop: int | None = None) -> list[Any]:
        """rr.TimeColumn of both timelines for rows ``start:stop``."""
        import rerun as rr

        return [rr.TimeColumn(TIMELINE_STAMP, timestamp=self.stamp[start:stop]),
                rr.TimeColumn(TIMELINE_SINCE_START, duration=self.since_start[start:stop])]


class _Indexes:
    """:class:`_Times` of each stamp array, built once and shared by every entity at those stamps."""

    def __init__(self, start_ns: int, end_ns: int) -> None:
        self.start_ns, self.end_ns = np.int64(start_ns), np.int64(end_ns)
        self._built: list[_Times] = []

    def __call__(self, t_ns: IntArray) -> _Times:
        for known in self._built:
            if known.t_ns is t_ns or (len(known.t_ns) == len(t_ns) and np.array_equal(known.t_ns, t_ns)):
                return known
        times = _Times(np.asarray(t_ns, dtype=np.int64), self.start_ns)
        self._built.append(times)
        return times


def _scalars(values: FloatArray) -> Any:
    """(N, K) values -> a Scalars column of N rows of K instances; contiguous float64 is not copied."""
    import pyarrow as pa
    import rerun as rr

    block = np.ascontiguousarray(values, dtype=np.float64)
    n, k = block.shape
    batch = rr.components.ScalarBatch(pa.array(block.reshape(-1)))  # an arrow array is taken as it is
    return rr.ComponentColumn(rr.Scalars.descriptor_scalars(), batch,
                              offsets=np.arange(0, n * k + 1, k, dtype=np.int32))


def _series_style(series: Series) -> tuple[list[RGBA], float]:
    """Colour per axis, width: the axis colour for every role (the dashes say desired or truth); the
    truth a little brighter so that it stands out on the viewer's dark background, the ±2σ band faint."""
    colors = [AXIS_COLORS[a] for a in AXIS_NAMES]
    if series.kind == "band":
        return [(*lighten(c, 0.3), 120) for c in colors], 1.0
    if series.kind == "truth":
        return [(*lighten(c, 0.35), 255) for c in colors], 2.0
    if series.kind == "method":  # another estimator beside the EKF: thinner, darker (named in the legend)
        return [(*darken(c, 0.3), 255) for c in colors], 1.0
    return [(*c, 255) for c in colors], 2.0 if series.kind == "actual" else 1.75


def _series_label(series: Series) -> str:
    return series.name.replace("plus_2sigma", "+2σ").replace("minus_2sigma", "−2σ")


DASH_PERIODS = 150  # dashes across a whole run: Rerun draws no dashed lines, so desired and truth get gaps
DASH_OFF = 0.35  # the fraction of each dash period left out


def _dashed(values: FloatArray, t_ns: IntArray, span_ns: int) -> FloatArray:
    """``values`` with NaN gaps at regular times, so that the line is drawn dashed (NaN breaks a line)."""
    if len(t_ns) < 2 or span_ns <= 0:
        return values
    period = max(span_ns // DASH_PERIODS, 1)
    phase = ((t_ns - t_ns[0]) % period) / period
    out = values.copy()
    out[phase >= 1.0 - DASH_OFF] = np.nan
    return out


_LEGEND_ORDER = {"actual": 0, "method": 1, "truth": 2, "target": 3, "band": 4}


def _log_lines(stream: Any, entity: str, group: Sequence[Series], indexes: _Indexes,
               counts: dict[str, int]) -> None:
    """Series at the same stamps as one entity: one instance per axis that has data (an axis with no
    sample would still take a legend entry), one row per stamp; desired, commanded and truth dashed."""
    import rerun as rr

    names: list[str] = []
    colors: list[RGBA] = []
    widths: list[float] = []
    blocks: list[FloatArray] = []
    span_ns = int(indexes.end_ns - indexes.start_ns)
    # the legend lists the instances in this order and cuts what does not fit: the estimate first, the band last
    for series in sorted(group, key=lambda s: _LEGEND_ORDER[s.kind]):
        series_colors, width = _series_style(series)
        for i, axis in enumerate(AXIS_NAMES):
            column = series.values[:, i]
            if not np.isfinite(column).any():
                continue
            names.append(f"{axis} {_series_label(series)}")
            colors.append(series_colors[i])
            widths.append(width)
            blocks.append(_dashed(column, series.t_ns, span_ns) if series.kind in ("target", "truth") else column)
    if not blocks:
        return
    stream.log(entity, rr.SeriesLines(names=names, colors=colors, widths=widths), static=True)
    values = np.column_stack(blocks)
    times = indexes(group[0].t_ns)
    # Chunks of at most CHUNK_MAX_ROWS: rerun starts encoding the first while the next are converted,
    # its buffers stay small (an hour in one chunk kept ~0.2 GB until close), the viewer loads piecewise.
    for start in range(0, len(values), CHUNK_MAX_ROWS):
        stop = min(len(values), start + CHUNK_MAX_ROWS)
        stream.send_columns(entity, indexes=times.columns(start, stop), columns=[_scalars(values[start:stop])])
    counts[entity] = len(group[0])


def _estimated_axes(analysis: Sequence[Series]) -> tuple[bool, bool, bool]:
    """The axes with a stiffness estimate (all three without an analysis: nothing to narrow the truth to)."""
    estimate = next((s for s in analysis if s.panel == "stiffness" and s.name == "estimate"), None)
    if estimate is None:
        return True, True, True
    x, y, z = (bool(np.isfinite(estimate.values[:, i]).any()) for i in range(3))
    return x, y, z


def _bands_within_lines(group: Sequence[Series], lines: Sequence[Series]) -> list[Series]:
    """The ±2σ band clipped to a margin around the estimate and the truth: the filter's initial
    uncertainty (10⁴ N/m and more) would otherwise set the panel's scale and flatten the lines."""
    from dataclasses import replace

    values = np.concatenate([s.values.ravel() for s in lines if s.kind != "band"] or [np.zeros(0)])
    values = values[np.isfinite(values)]
    if len(values) < 2:
        return list(group)
    lo, hi = np.percentile(values, [0.5, 99.5])
    margin = 0.5 * max(float(hi - lo), abs(float(hi)) * 0.1)
    return [replace(s, values=np.clip(s.values, lo - margin, hi + margin)) if s.kind == "band" else s for s in group]


def _log_boundaries(stream: Any, run: Run, phases: Sequence[PhaseLike], shown: Sequence[Series],
                    indexes: _Indexes, counts: dict[str, int]) -> None:
    """The phase boundaries as vertical lines on every time-series panel: two rows at each boundary's
    stamp (the bottom and the top of what the panel draws), then a NaN that breaks the line."""
    import rerun as rr

    starts = sorted({int(p.start_ns) for p in phases} - {int(run.start_ns)})
    if not starts:
        return
    for panel in PANELS:
        lines = [s for s in shown if s.panel == panel and s.kind != "band"]
        values = np.concatenate([s.values.ravel() for s in lines]) if lines else np.zeros(0)
        values = values[np.isfinite(values)]
        if len(values) < 2:
            continue
        lo, hi = (float(v) for v in np.percentile(values, [0.5, 99.5]))
        if hi - lo < 1e-9 * max(abs(hi), 1.0):  # a flat panel (a constant damping): a line of its own height
            lo, hi = lo - max(0.1 * abs(lo), 1.0), hi + max(0.1 * abs(hi), 1.0)
        # 1 ns apart: the viewer keeps the order; no aggregation, which would merge the two ends into one point
        t_rows = np.repeat(np.array(starts, dtype=np.int64), 3) + np.tile(np.array([0, 1, 2], dtype=np.int64),
                                                                         len(starts))
        heights = np.tile([lo, hi, np.nan], len(starts))
        entity = f"plots/{panel}/phase_boundaries"
        stream.log(entity, rr.SeriesLines(names=["phase boundary"], colors=[BOUNDARY_COLOR], widths=[1.0],
                                          aggregation_policy="Off"), static=True)
        stream.send_columns(entity, indexes=indexes(t_rows).columns(), columns=[_scalars(heights[:, None])])
        counts[entity] = len(t_rows)


def _log_pose(stream: Any, entity: str, pose: Stream, indexes: _Indexes, counts: dict[str, int]) -> None:
    import rerun as rr

    stride = decimation_stride(pose.t_ns, SCENE_MAX_RATE_HZ, STREAM_MAX_ROWS)
    values = pose.values[::stride]
    translation = values[:, [pose.columns.index(c) for c in POSE_COLUMNS[:3]]]
    quaternion = values[:, [pose.columns.index(c) for c in POSE_COLUMNS[3:]]]
    t_ns = pose.t_ns[::stride]
    stream.send_columns(entity, indexes=indexes(t_ns).columns(),
                        columns=rr.Transform3D.columns(translation=translation, quaternion=quaternion))
    counts[entity] = len(t_ns)


def _path(position_m: FloatArray) -> FloatArray:
    stride = max(1, -(-len(position_m) // PATH_MAX_POINTS))
    path: FloatArray = position_m[::stride]
    if len(position_m) and stride > 1:
        path = np.vstack([path, position_m[-1:]])  # end where the TCP ended
    return path


def _rotation_z_to(normal: FloatArray) -> FloatArray:
    """Unit quaternion x, y, z, w turning +z onto ``normal`` (3,)."""
    n = normal / np.linalg.norm(normal)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, n)
    w = 1.0 + float(z @ n)
    if w < 1e-9:  # opposite: half turn about x
        return np.array([1.0, 0.0, 0.0, 0.0])
    q = np.array([axis[0], axis[1], axis[2], w])
    out: FloatArray = q / np.linalg.norm(q)
    return out


def _log_scene(stream: Any, run: Run, indexes: _Indexes, counts: dict[str, int]) -> None:
    """The 3D view of the logged data: tool and commanded poses, their paths, the force arrow."""
    import rerun as rr

    stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    pose, cmd, wrench = run.get(Role.POSE), run.get(Role.CMD_POSE), run.get(Role.WRENCH)
    if pose is not None and len(pose):
        stream.log("world/tcp", rr.TransformAxes3D(AXES_LENGTH_M), static=True)
        _log_pose(stream, "world/tcp", pose, indexes, counts)
        stream.log("world/tcp_path", rr.LineStrips3D([_path(pose.position_m)], colors=[(230, 230, 230)],
                                                     radii=[0.001]), static=True)
    if cmd is not None and len(cmd):
        stream.log("world/cmd", rr.TransformAxes3D(AXES_LENGTH_M * 0.6), static=True)
        _log_pose(stream, "world/cmd", cmd, indexes, counts)
        stream.log("world/cmd_path", rr.LineStrips3D([_path(cmd.position_m)], colors=[(120, 150, 255)],
                                                     radii=[0.0007]), static=True)
    if wrench is not None and len(wrench) and pose is not None and len(pose):
        stride = decimation_stride(wrench.t_ns, SCENE_MAX_RATE_HZ, STREAM_MAX_ROWS)
        t_ns = wrench.t_ns[::stride]
        force_n = wrench.values[::stride][:, [wrench.columns.index(c) for c in WRENCH_COLUMNS[:3]]]
        # The arrow starts at the TCP: its position at the wrench stamps, linearly interpolated.
        t_rel = (t_ns - pose.t_ns[0]).astype(np.float64)
        pose_rel = (pose.t_ns - pose.t_ns[0]).astype(np.float64)
        origins = np.column_stack([np.interp(t_rel, pose_rel, pose.position_m[:, i]) for i in range(3)])
        magnitude = np.linalg.norm(force_n, axis=1)
        reference_n = float(np.percentile(magnitude, 99)) if len(magnitude) else 0.0
        # as long as the TCP's travel at most: a 15 cm arrow over a 2 cm press hid the press
        travel_m = float(np.nanmax(np.ptp(pose.position_m, axis=0)))
        length_m = float(np.clip(travel_m, ARROW_MIN_LENGTH_M, ARROW_MAX_LENGTH_M))
        m_per_n = length_m / reference_n if reference_n > 0 else 0.0
        stream.log("world/force", rr.Arrows3D.from_fields(colors=[(240, 180, 0)], radii=[0.002]), static=True)
        stream.send_columns("world/force", indexes=indexes(t_ns).columns(),
                            columns=rr.Arrows3D.columns(origins=origins, vectors=force_n * m_per_n))
        counts["world/force"] = len(t_ns)


def _log_environment(stream: Any, rest_position_m: Any, normal: Any, run: Run) -> None:
    """Rest position, contact plane and normal; the plane a little larger than the TCP's travel (a
    30 cm plate under a 2 cm press made the 3D view frame the plate, not the motion)."""
    import rerun as rr

    if rest_position_m is None:
        return
    pose = run.get(Role.POSE)
    travel = float(np.nanmax(np.ptp(pose.position_m, axis=0))) if pose is not None and len(pose) else 0.0
    surface_half_m = float(np.clip(1.5 * travel, SURFACE_MIN_HALF_SIZE_M, SURFACE_HALF_SIZE_M))
    rest = np.asarray(rest_position_m, dtype=np.float64).reshape(3)
    stream.log("world/environment/rest", rr.Points3D([rest], radii=[0.004], colors=[(255, 80, 80)],
                                                     labels=["x_e,eq"]), static=True)
    if normal is not None and np.linalg.norm(np.asarray(normal, dtype=np.float64)) > 0:
        n = np.asarray(normal, dtype=np.float64).reshape(3)
        n = n / np.linalg.norm(n)
        half = surface_half_m
        stream.log("world/environment/surface",
                   rr.Boxes3D(half_sizes=[[half, half, 0.0005]], centers=[rest + n * 0.0005],
                              quaternions=[_rotation_z_to(n)], colors=[(160, 120, 90, 110)],
                              fill_mode="solid"), static=True)
        stream.log("world/environment/normal", rr.Arrows3D(origins=[rest], vectors=[n * 0.05],
                                                           colors=[(255, 80, 80)]), static=True)


def _log_truth_phase(stream: Any, run: Run, indexes: _Indexes, counts: dict[str, int]) -> None:
    import rerun as rr

    truth = run.get(Role.TRUTH_PHASE)
    if truth is None or not len(truth):
        return
    lookup = np.array([float(PHASE_LABELS.index(x)) if x in PHASE_LABELS else -1.0 for x in truth.labels])
    heights = lookup[truth.values[:, 0].astype(np.int64)]
    keep = np.ones(len(heights), dtype=bool)
    keep[1:] = heights[1:] != heights[:-1]  # changes only; drawn as steps
    keep[-1] = True
    stream.log("plots/phase/truth", rr.SeriesLines(names=["phase (truth)"], colors=[(220, 220, 220)],
                                                   widths=[1.5], interpolation_mode="StepAfter"), static=True)
    stream.send_columns("plots/phase/truth", indexes=indexes(truth.t_ns[keep]).columns(),
                        columns=[_scalars(heights[keep][:, None])])
    counts["plots/phase/truth"] = int(keep.sum())


def _log_phases(stream: Any, run: Run, phases: Sequence[PhaseLike], indexes: _Indexes,
                counts: dict[str, int]) -> None:
    import rerun as rr

    # (label, start, end, evidence); an open interval (end None) runs to the end of the log
    intervals = sorted(((str(p.phase), int(p.start_ns), int(run.end_ns if p.end_ns is None else p.end_ns),
                         str(p.evidence)) for p in phases), key=lambda p: p[1])
    if not intervals:
        return
    # One lane per phase at height = its index; a NaN row after each interval breaks the line.
    for label in sorted({p[0] for p in intervals}):
        height = float(PHASE_LABELS.index(label)) if label in PHASE_LABELS else -1.0
        t_rows: list[int] = []
        values: list[float] = []
        for _label, start, end, _evidence in (p for p in intervals if p[0] == label):
            t_rows += [start, end, end + 1]
            values += [height, height, float("nan")]
        entity = f"plots/phase/{label}"
        stream.log(entity, rr.SeriesLines(names=[f"phase {label}"], colors=[phase_color(label)],
                                          widths=[6.0]), static=True)
        stream.send_columns(entity, indexes=indexes(np.array(t_rows, dtype=np.int64)).columns(),
                            columns=[_scalars(np.array(values)[:, None])])
        counts[entity] = len(t_rows)
    start_ns = int(indexes.start_ns)
    texts = [f"phase {label} from {(start - start_ns) * 1e-9:.3f} s to {(end - start_ns) * 1e-9:.3f} s: "
             f"{evidence}" for label, start, end, evidence in intervals]
    stream.send_columns("phases", indexes=indexes(np.array([p[1] for p in intervals], dtype=np.int64)).columns(),
                        columns=rr.TextLog.columns(text=texts, level=["INFO"] * len(texts),
                                                   color=[phase_color(p[0]) for p in intervals]))
    counts["phases"] = len(texts)


BOUNDARY_SAMPLE_ROWS = 20_000


def _start_position_m(run: Run) -> FloatArray | None:
    """(3,) the first finite measured position [m]: the origin positions are drawn from (in mm)."""
    pose = run.get(Role.POSE)
    if pose is None or not len(pose):
        return None
    return first_values(pose.position_m)


def log_streams(recording: Recording, run: Run) -> Mapping[str, int]:
    """Log what the log itself carries, before (and while) it is analysed.

    The 3D scene (tool and commanded poses as transforms, their paths, the force arrow; decimated
    to SCENE_MAX_RATE_HZ), the measured and commanded position, the logged force and the ground
    truth (stiffness, damping, phase) when present.  Time series keep every sample up to
    STREAM_MAX_ROWS (an hour at 1 kHz).  Rerun encodes and writes them in its own threads, so
    calling this right after reading overlaps that work with the analysis.  Calling it again for
    the same run does nothing; :func:`log_run` calls it when it has not been called.

    Returns
    -------
    mapping entity path -> number of temporal rows logged (so far, for this recording)
    """
    if recording._streams_run is run:
        return recording.counts
    recording._streams_run = run
    stream, counts = recording.stream, recording.counts
    stream.send_recording_name(Path(run.source).name or run.source)
    stream.send_recording_start_time_nanos(int(run.start_ns))
    indexes = _Indexes(run.start_ns, run.end_ns)
    _log_scene(stream, run, indexes, counts)
    # the truth waits for the analysis (log_run): it is drawn on the axes that are estimated only
    logged = for_display(stream_series(run, max_rows=STREAM_MAX_ROWS, truth=False), origin_m=_start_position_m(run))
    moving = moving_axes([s for s in logged if s.panel == "position"])
    for series in logged:
        if series.panel == "position":
            series = only_axes(series, moving)
        _log_lines(stream, f"plots/{series.panel}/{series.name}", [series], indexes, counts)
    _log_truth_phase(stream, run, indexes, counts)
    return counts


def log_run(
    recording: Recording,
    run: Run,
    table: Any | None = None,
    phases: Sequence[PhaseLike] = (),
    rest_position_m: Any | None = None,
    normal: Any | None = None,
    law_deformation_m: Any | None = None,
) -> Mapping[str, int]:
    """Log a run, its analysis table and its phases to an open recording.

    Parameters
    ----------
    recording : Recording
        From :func:`open_recording`.
    run : Run
        POSE, CMD_POSE, WRENCH, TRUTH_* streams are drawn when present (by :func:`log_streams`,
        unless it was called already).
    table : pandas.DataFrame or None
        Per-pose-sample analysis table (``stamp_ns`` and the ``*_{x,y,z}_*`` columns).  Its
        signals go to one entity per panel, ``plots/<panel>/analysis``, every row up to
        ANALYSIS_MAX_ROWS (then every k-th).
    phases : sequence of PhaseLike
        Intervals with ``phase`` ("A".."D"), ``start_ns``, ``end_ns``, ``evidence``.
    rest_position_m : (3,) array or None
        Detected rest position x_e,eq of the environment, m.
    normal : (3,) array or None
        Unit contact normal pointing into the environment.
    law_deformation_m : (3,) array or None
        x_d of the replayed control law: the desired deformation, where the law runs.

    Returns
    -------
    mapping entity path -> number of temporal rows logged
        The logged streams keep every sample up to STREAM_MAX_ROWS; the 3D scene is decimated
        to SCENE_MAX_RATE_HZ.
    """
    counts = dict(log_streams(recording, run))
    stream = recording.stream
    indexes = _Indexes(run.start_ns, run.end_ns)
    has_cmd = "plots/position/commanded" in counts
    origin = _start_position_m(run)
    analysis = for_display(table_series(table, max_rows=ANALYSIS_MAX_ROWS, reference=not has_cmd,
                                        law_deformation_m=law_deformation_m), origin_m=origin)
    estimated = _estimated_axes(analysis)
    truths = [only_axes(s, estimated) for s in stream_series(run, max_rows=STREAM_MAX_ROWS) if s.kind == "truth"]
    for series in truths:
        _log_lines(stream, f"plots/{series.panel}/{series.name}", [series], indexes, counts)
    for panel in PANELS:
        group = [s for s in analysis if s.panel == panel]
        if panel == "stiffness":
            group = _bands_within_lines(group, [*group, *truths])
        if group:
            _log_lines(stream, f"plots/{panel}/analysis", group, indexes, counts)
    if not any(s.panel == "force" and s.name == "measured" for s in analysis):
        # no analysis: the logged force is the measured force of the force panel
        fallback = logged_force_series(run, max_rows=STREAM_MAX_ROWS)
        if fallback is not None:
            _log_lines(stream, "plots/force/measured", [fallback], indexes, counts)
    _log_environment(stream, rest_position_m, normal, run)
    _log_phases(stream, run, phases, indexes, counts)
    # the boundaries span what each panel shows (a decimated look at the streams is enough for that)
    shown = for_display(stream_series(run, max_rows=BOUNDARY_SAMPLE_ROWS), origin_m=origin) + analysis
    _log_boundaries(stream, run, phases, shown, indexes, counts)
    recording.counts.update(counts)
    return counts
