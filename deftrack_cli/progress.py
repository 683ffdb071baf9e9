"""Progress bars on stderr (results go to stdout); silent when stderr is not a terminal."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager


class Progress:
    """A minimal text progress bar: ``label [#####.....] 52% 1.2 s``, redrawn at most 10×/s."""

    def __init__(self, label: str, total: float, enabled: bool | None = None, unit: str = "") -> None:
        self.label, self.total, self.unit = label, max(float(total), 1e-12), unit
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self._last_draw = 0.0
        self.done = 0.0
        self.suffix = ""

    def update(self, done: float, suffix: str = "") -> None:
        self.done, self.suffix = done, suffix
        now = time.perf_counter()
        if self.enabled and (now - self._last_draw > 0.1 or done >= self.total):
            self._last_draw = now
            frac = min(max(done / self.total, 0.0), 1.0)
            bar = "#" * int(frac * 30)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {frac * 100:5.1f}% {now - self.start:6.1f} s {suffix}")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            self.update(self.total, self.suffix)
            sys.stderr.write("\n")
            sys.stderr.flush()


@contextmanager
def progress(label: str, total: float, enabled: bool | None = None) -> Iterator[Progress]:
    bar = Progress(label, total, enabled)
    try:
        yield bar
    finally:
        bar.close()
