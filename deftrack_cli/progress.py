"""Progress bars on stderr (results go to stdout); silent when stderr is not a terminal.

:class:`Progress` is one bar; :class:`StageBar` walks it through the weighted stages of a command
(read, contact, observer, ...).  While a log is read, the readers call :func:`bytes_read` as they
get through the file and :func:`decoding_topic` / :func:`decoding_within` as they decode its
messages, so the reading stage advances instead of sitting at 0 % for most of a long log.  A bar
closed by an error or Ctrl-C stays where it was (never 100 %).
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from types import TracebackType


class Progress:
    """A minimal text progress bar: ``label [#####.....] 52% 1.2 s``, redrawn at most 10×/s."""

    def __init__(self, label: str, total: float, enabled: bool | None = None, unit: str = "") -> None:
        self.label, self.total, self.unit = label, max(float(total), 1e-12), unit
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last_draw = 0.0
        self.done = 0.0
        self.suffix = ""
        self.closed = False

    def update(self, done: float, suffix: str = "") -> None:
        self.done, self.suffix = done, suffix
        now = time.perf_counter()
        if self.enabled and not self.closed and (now - self._last_draw > 0.1 or done >= self.total):
            self._draw(now)

    def _draw(self, now: float) -> None:
        self._last_draw = now
        frac = min(max(self.done / self.total, 0.0), 1.0)
        bar = "#" * int(frac * 30)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {frac * 100:5.1f}% {now - self.start:6.1f} s {self.suffix}"
                         "\x1b[K")  # clear what a longer suffix left
        sys.stderr.flush()

    def close(self, *, finished: bool = True) -> None:
        """End the bar's line: at 100 % when ``finished``, else where it stopped (an error, Ctrl-C)."""
        if self.closed:
            return
        if self.enabled:
            if finished:
                self.done = self.total
            else:
                self.suffix = f"{self.suffix} (stopped)".strip()
            self._draw(time.perf_counter())
            sys.stderr.write("\n")
            sys.stderr.flush()
        self.closed = True

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close(finished=kind is None)


@contextmanager
def progress(label: str, total: float, enabled: bool | None = None) -> Iterator[Progress]:
    with Progress(label, total, enabled) as bar:
        yield bar


# ------------------------------------------------------------ reading by bytes, then by messages

_lock = threading.Lock()
_byte_listener: Callable[[int, int], None] | None = None
_decode_listener: Callable[[int, int], None] | None = None
_topic = (0, 0, 1)  # messages decoded before the current topic, its messages, all messages


def bytes_read(done: int, total: int) -> None:
    """Readers call this as they get through a file: ``done`` of ``total`` bytes (cheap when nobody listens)."""
    listener = _byte_listener
    if listener is not None and total > 0:
        listener(done, total)


def decoding_topic(done: int, count: int, total: int) -> None:
    """A reader starts decoding a topic of ``count`` messages, ``done`` of ``total`` being decoded already."""
    global _topic
    _topic = (done, count, max(total, 1))
    listener = _decode_listener
    if listener is not None:
        listener(done, _topic[2])


def decoding_within(done: int, count: int) -> None:
    """``done`` of the ``count`` messages of the current topic are decoded (a slow, per-message decoder)."""
    listener = _decode_listener
    if listener is not None and count > 0:
        before, size, total = _topic
        listener(before + round(size * min(done / count, 1.0)), total)


@contextmanager
def listening_to_bytes(listener: Callable[[int, int], None],
                       decoded: Callable[[int, int], None] | None = None) -> Iterator[None]:
    """Send :func:`bytes_read` calls to ``listener`` (and the decoding's to ``decoded``) for the duration
    (one listener at a time)."""
    global _byte_listener, _decode_listener
    with _lock:
        previous = _byte_listener, _decode_listener
        _byte_listener, _decode_listener = listener, decoded
    try:
        yield
    finally:
        with _lock:
            _byte_listener, _decode_listener = previous


SCAN_SHARE = 0.4  # of a log's reading: going through the file; the rest is decoding its messages


class StageBar:
    """One bar through a command's stages, each weighted by its usual share of the time.

    ``stages``: stage -> weight, in order; :meth:`stage` moves to the start of one, :meth:`reading`
    spreads the first stage over the bytes of the log.  A context manager: leaving it with an
    exception leaves the bar where it stopped.
    """

    def __init__(self, label: str, stages: Mapping[str, float], enabled: bool | None = None) -> None:
        self.weights = dict(stages)
        self.starts: dict[str, float] = {}
        total = 0.0
        for name, weight in self.weights.items():
            self.starts[name] = total
            total += weight
        self.bar = Progress(label, total, enabled)

    def stage(self, name: str, suffix: str | None = None) -> None:
        self.bar.update(self.starts[name], name if suffix is None else suffix)

    @contextmanager
    def reading(self, name: str = "read") -> Iterator[None]:
        """The stage ``name`` advances with the fraction of the log's bytes read (its first
        :data:`SCAN_SHARE`), then with the messages decoded."""
        start, weight = self.starts[name], self.weights[name]
        self.stage(name, "reading")

        def scanned(done: int, total: int) -> None:
            self.bar.update(start + weight * SCAN_SHARE * min(done / total, 1.0), "reading")

        def decoded(done: int, total: int) -> None:
            share = SCAN_SHARE + (1.0 - SCAN_SHARE) * min(done / total, 1.0)
            self.bar.update(start + weight * share, "decoding")

        with listening_to_bytes(scanned, decoded) if self.bar.enabled else contextlib.nullcontext():
            yield

    def __enter__(self) -> StageBar:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.bar.close(finished=kind is None)
