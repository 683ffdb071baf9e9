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
    plots/position/measured, plots/position/commanded, plots/wrench/force,
    plots/stiffness/truth, plots/damping/truth
                                       Scalars of the logged streams, three instances x, y, z
    plots/<panel>/analysis             Scalars of the analysis table, one entity per panel, three
                                       instances per signal (e.g. stiffness: −2σ, +2σ, estimate;
                                       force: desired, measured, in the analysis' sign convention)
    plots/force/measured               the logged force, only when there is no analysis
    plots/phase/<A..D>, plots/phase/truth        phase lanes (value = phase index)
    phases                             TextLog, one entry per phase boundary with its evidence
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
    RGB,
    PhaseLike,
    darken,
    lighten,
    phase_color,
)
from deftrack_cli.viz.series import (
    PANELS,
    Series,
    decimation_stride,
    logged_force_series,
    stream_series,
    table_series,
)

APP_ID = "deftrack"
TIMELINE_STAMP = "log_time"  # absolute stamps of the log (timestamp timeline)
TIMELINE_SINCE_START = "time"  # since the run's first sample (duration timeline)

# What a viewer can usefully show, written fast enough for `deftrack view` of 1 h at 1 kHz.
# The logged streams keep every sample up to STREAM_MAX_ROWS (an hour at 1 kHz, then every k-th):
# rerun encodes them while the analysis runs.  The analysis table can only be logged after it,
# so it keeps every row up to ANALYSIS_MAX_ROWS (4 min at 1 kHz; an hour at 69 Hz, plenty for
# estimates that settle in ~0.3 s), then every k-th: 250k rows cost ~1 s after the analysis on
# the team machine, 500k ~2 s.
STREAM_MAX_ROWS = 4_000_000
ANALYSIS_MAX_ROWS = 250_000
CHUNK_MAX_ROWS = 32_768  # rows per send_columns call of a time series: ~2 MB, the size rerun's batcher aims at
SCENE_MAX_RATE_HZ = 30.0  # transforms and force arrows of the 3D view
PATH_MAX_POINTS = 20_000
AXES_LENGTH_M = 0.05
ARROW_MAX_LENGTH_M = 0.15  # the 99th-percentile force is drawn this long
SURFACE_HALF_SIZE_M = 0.15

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


def fig8_blueprint() -> Any:
    """Default layout: 3D scene and phase log on the left, the Fig. 8 panels stacked on the right."""
    import rerun.blueprint as rrb

    linked = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)

    def series_view(panel: str, label: str) -> Any:
        return rrb.TimeSeriesView(origin=f"plots/{panel}", name=label, axis_x=linked,
                                  plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop))

    titles = {k: f"{title} [{unit}]" for k, (title, unit) in PANELS.items()}
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="TCP, command, force and environment"),
                rrb.TextLogView(origin="phases", name="Phase boundaries"),
                row_shares=[3.0, 1.0],
            ),
            rrb.Vertical(
                series_view("position", titles["position"]),
                series_view("deformation", titles["deformation"]),
                series_view("force", titles["force"]),
                series_view("stiffness", titles["stiffness"] + " (light: ±2σ, dark: truth)"),
                rrb.Tabs(series_view("damping", titles["damping"]), series_view("wrench", titles["wrench"])),
                series_view("phase", "Task phase A-D"),
                row_shares=[1.0, 1.0, 1.0, 1.0, 0.7, 0.5],
            ),
            column_shares=[2.0, 3.0],
        ),
        collapse_panels=False,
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

    def __init__(self, start_ns: int) -> None:
        self.start_ns = np.int64(start_ns)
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


def _series_style(series: Series) -> tuple[list[RGB], float]:
    colors = [AXIS_COLORS[a] for a in AXIS_NAMES]
    if series.kind == "target":
        return [lighten(c) for c in colors], 1.5
    if series.kind == "band":
        return [lighten(c, 0.75) for c in colors], 1.0
    if series.kind == "truth":
        return [darken(c) for c in colors], 2.0
    return colors, 1.5


def _series_label(series: Series) -> str:
    return series.name.replace("plus_2sigma", "+2σ").replace("minus_2sigma", "−2σ")


def _log_lines(stream: Any, entity: str, group: Sequence[Series], indexes: _Indexes,
               counts: dict[str, int]) -> None:
    """Series at the same stamps as one entity, three instances x, y, z each (one row per stamp)."""
    import rerun as rr

    names: list[str] = []
    colors: list[RGB] = []
    widths: list[float] = []
    for series in group:
        series_colors, width = _series_style(series)
        names += [f"{a} {_series_label(series)}" for a in AXIS_NAMES]
        colors += series_colors
        widths += [width] * 3
    stream.log(entity, rr.SeriesLines(names=names, colors=colors, widths=widths), static=True)
    values = group[0].values if len(group) == 1 else np.hstack([s.values for s in group])
    times = indexes(group[0].t_ns)
    # Chunks of at most CHUNK_MAX_ROWS: rerun starts encoding the first while the next are converted,
    # its buffers stay small (an hour in one chunk kept ~0.2 GB until close), the viewer loads piecewise.
    for start in range(0, len(values), CHUNK_MAX_ROWS):
        stop = min(len(values), start + CHUNK_MAX_ROWS)
        stream.send_columns(entity, indexes=times.columns(start, stop), columns=[_scalars(values[start:stop])])
    counts[entity] = len(group[0])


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
                                                     radii=[0.001], labels=["TCP path"]), static=True)
    if cmd is not None and len(cmd):
        stream.log("world/cmd", rr.TransformAxes3D(AXES_LENGTH_M * 0.6), static=True)
        _log_pose(stream, "world/cmd", cmd, indexes, counts)
        stream.log("world/cmd_path", rr.LineStrips3D([_path(cmd.position_m)], colors=[(150, 150, 220)],
                                                     radii=[0.0007], labels=["commanded path"]), static=True)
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
        m_per_n = ARROW_MAX_LENGTH_M / reference_n if reference_n > 0 else 0.0
        stream.log("world/force", rr.Arrows3D.from_fields(colors=[(240, 180, 0)], radii=[0.002]), static=True)
        stream.send_columns("world/force", indexes=indexes(t_ns).columns(),
                            columns=rr.Arrows3D.columns(origins=origins, vectors=force_n * m_per_n))
        counts["world/force"] = len(t_ns)


def _log_environment(stream: Any, rest_position_m: Any, normal: Any) -> None:
    import rerun as rr

    if rest_position_m is None:
        return
    rest = np.asarray(rest_position_m, dtype=np.float64).reshape(3)
    stream.log("world/environment/rest", rr.Points3D([rest], radii=[0.004], colors=[(255, 80, 80)],
                                                     labels=["rest position x_e,eq"]), static=True)
    if normal is not None and np.linalg.norm(np.asarray(normal, dtype=np.float64)) > 0:
        n = np.asarray(normal, dtype=np.float64).reshape(3)
        n = n / np.linalg.norm(n)
        half = SURFACE_HALF_SIZE_M
        stream.log("world/environment/surface",
                   rr.Boxes3D(half_sizes=[[half, half, 0.0005]], centers=[rest + n * 0.0005],
                              quaternions=[_rotation_z_to(n)], colors=[(160, 120, 90, 110)],
                              fill_mode="solid", labels=["environment surface"]), static=True)
        stream.log("world/environment/normal", rr.Arrows3D(origins=[rest], vectors=[n * 0.05],
                                                           colors=[(255, 80, 80)], labels=["normal"]),
                   static=True)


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
    stream.log("plots/phase/truth", rr.SeriesLines(names=["phase (truth)"], colors=[(60, 60, 60)],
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
    indexes = _Indexes(run.start_ns)
    _log_scene(stream, run, indexes, counts)
    for series in stream_series(run, max_rows=STREAM_MAX_ROWS):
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
    indexes = _Indexes(run.start_ns)
    has_cmd = "plots/position/commanded" in counts
    analysis = table_series(table, max_rows=ANALYSIS_MAX_ROWS, reference=not has_cmd,
                            law_deformation_m=law_deformation_m)
    for panel in PANELS:
        group = [s for s in analysis if s.panel == panel]
        if group:
            _log_lines(stream, f"plots/{panel}/analysis", group, indexes, counts)
    if not any(s.panel == "force" and s.name == "measured" for s in analysis):
        # no analysis: the logged force is the measured force of the force panel
        fallback = logged_force_series(run, max_rows=STREAM_MAX_ROWS)
        if fallback is not None:
            _log_lines(stream, "plots/force/measured", [fallback], indexes, counts)
    _log_environment(stream, rest_position_m, normal)
    _log_phases(stream, run, phases, indexes, counts)
    recording.counts.update(counts)
    return counts
