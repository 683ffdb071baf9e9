"""Where results are shown: the Rerun recording (file, spawned viewer, remote viewer) and the Fig. 8 plot.

:class:`ResultSinks` is what ``--rrd``, ``--viewer``, ``--connect`` and ``--plot`` ask for; every
command that produces results (``estimate``, ``segment``, ``simulate``, ``view``) opens a
:func:`sink_session` *before* its analysis, so a bad path or an unreachable viewer is reported in
seconds, not after minutes, and sends its run and estimate to it afterwards (``deftrack view`` is
:func:`deftrack_cli.commands.view.view_log`).  The sinks render a result; they never compute one.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deftrack_cli.model import Run
from deftrack_cli.viz import FigureOptions


@dataclass(frozen=True)
class ResultSinks:
    """The outputs a command was asked for; all None / False means none."""

    rrd: Path | None = None
    spawn: bool = False
    connect_url: str | None = None
    plot: Path | None = None
    figure: FigureOptions = field(default_factory=FigureOptions)  # --plot-size, --time-window

    @property
    def wanted(self) -> bool:
        return self.rrd is not None or self.spawn or self.connect_url is not None or self.plot is not None


class SinkSession:
    """An open set of sinks; :meth:`send` logs a run (and its estimate) and writes the plot."""

    def __init__(self, sinks: ResultSinks, recording: Any | None, force: bool, say: Callable[[str], None]) -> None:
        self.sinks, self.recording, self.force, self.say = sinks, recording, force, say
        self.lines: list[str] = []
        self._worker: threading.Thread | None = None
        self._worker_error: BaseException | None = None
        self._preparing: threading.Thread | None = None
        if recording is not None:
            # importing rerun and making its stream (~1.3 s of CPU) happen now, beside the caller's
            # reading of the log (which leaves the other core mostly idle), not during the analysis
            self._preparing = threading.Thread(target=self._prepare, name="deftrack-rerun-import", daemon=True)
            self._preparing.start()

    def _prepare(self) -> None:
        recording = self.recording
        with contextlib.suppress(Exception):  # the first real use makes the stream again and reports the problem
            if recording is not None:
                _ = recording.stream

    def _prepared(self) -> None:
        """Wait for :meth:`_prepare` (before the recording is used or discarded)."""
        if self._preparing is not None:
            self._preparing.join()
            self._preparing = None

    def show_streams(self, run: Run) -> None:
        """Start logging what ``run`` itself carries, in a thread, and return at once.

        Meant to be called right after reading: the conversion runs beside the caller's analysis
        (numpy and numba leave the GIL to it) and Rerun encodes in its own threads, so that
        :meth:`send`, which waits for it, only adds the analysis.
        """
        if self.recording is None or self._worker is not None:
            return
        self._prepared()
        from deftrack_cli.viz.rerun_view import log_streams

        recording = self.recording

        def work() -> None:
            try:
                log_streams(recording, run)
            except BaseException as err:  # handed to the main thread by _wait
                self._worker_error = err

        self._worker = threading.Thread(target=work, name="deftrack-rerun-streams", daemon=True)
        self._worker.start()

    def _wait(self) -> None:
        """Join the :meth:`show_streams` thread; re-raise what it raised."""
        if self._worker is not None:
            self._worker.join()
            self._worker = None
        error, self._worker_error = self._worker_error, None
        if error is not None:
            raise error

    def send(self, run: Run, estimate: Any | None = None) -> None:
        """Show ``run`` with the table, contact geometry and phases of ``estimate`` (when there is one)."""
        table = phases = rest = normal = desired = None
        if estimate is not None:
            table = estimate.table
            desired = estimate.summary["control"]["desired_deformation_m"]  # the replayed law's x_d
            phases = tuple(estimate.segments.segmentation.intervals)
            rest, normal = estimate.geometry.rest_position_m, estimate.geometry.normal
        self._wait()
        self._prepared()
        if self.recording is not None:
            from deftrack_cli.viz.rerun_view import close_recording, log_run

            log_run(self.recording, run, table, phases or (), rest_position_m=rest, normal=normal,
                    law_deformation_m=desired)
            reached = self.recording.viewer_url is not None and self.recording.viewer_error is None
            written = close_recording(self.recording)
            if written is not None:
                self.lines.append(f"wrote {written}")
            if reached and self.recording.viewer_error is not None:  # the viewer went away while streaming
                self.say(str(self.recording.viewer_error))
            elif reached:
                self.lines.append(f"streamed to the Rerun viewer at {self.recording.viewer_url}")
        if self.sinks.plot is not None:
            from deftrack_cli.viz.plot import plot_fig8

            written = plot_fig8(run, table, phases or (), self.sinks.plot, force=self.force,
                                size_in=self.sinks.figure.size_in, time_window_s=self.sinks.figure.time_window_s,
                                law_deformation_m=desired)
            self.lines.append(f"wrote {written}")

    def discard(self) -> None:
        with contextlib.suppress(BaseException):  # the command failed already; that error is the one to report
            self._wait()
        self._prepared()
        if self.recording is not None:
            from deftrack_cli.viz.rerun_view import close_recording

            close_recording(self.recording, discard=True)


@contextlib.contextmanager
def sink_session(sinks: ResultSinks | None, *, force: bool = False,
                 warn: Callable[[str], None] | None = None) -> Iterator[SinkSession | None]:
    """Check the plot path and open the recording now; on an exception discard the partial .rrd.

    An unreachable viewer is one sentence: an error (ViewerError) without ``--rrd``, a warning with it
    (the file is still written).
    """
    say = warn or (lambda _message: None)
    if sinks is None or not sinks.wanted:
        yield None
        return
    recording = None
    if sinks.plot is not None:
        from deftrack_cli.viz.plot import check_plot_path

        check_plot_path(sinks.plot, force=force)
    if sinks.rrd is not None or sinks.spawn or sinks.connect_url is not None:
        from deftrack_cli.viz.rerun_view import open_recording

        recording = open_recording("deftrack", sinks.rrd, spawn=sinks.spawn, connect_url=sinks.connect_url,
                                   force=force)
        if recording.viewer_error is not None:
            say(f"{recording.viewer_error} (still writing {sinks.rrd})")
    session = SinkSession(sinks, recording, force, say)
    try:
        yield session
    except BaseException:
        session.discard()
        raise


