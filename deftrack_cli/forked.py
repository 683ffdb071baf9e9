"""Work shared with a forked child process, so that passes numpy runs in many small steps use both cores.

Threads do not help there: each small array operation is quick and the Python between them holds the
GIL, so two threads take turns.  A child forked from this process already has the log and the
compiled code in its memory, and starts in a few milliseconds.  Its result comes back pickled through
a pipe; large outputs go into :func:`shared_zeros` arrays, which the child writes and this process reads.

Forking is used on Linux only (macOS and Windows run everything in this process).  The child only
saves time: when it fails, crashes or does not answer in time, its part is computed here, so a result
(or the error the part raises) is the same either way.
"""

from __future__ import annotations

import mmap
import os
import pickle
import select
import signal
import sys
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from deftrack_cli.model import FloatArray

T = TypeVar("T")
U = TypeVar("U")

MIN_PATIENCE_S = 10.0  # how long the child may take beyond this process's own part, at least ...
PATIENCE_FACTOR = 3.0  # ... or this many times as long as that part took


def can_fork() -> bool:
    """Whether :func:`beside` runs its second part in a child (Linux with more than one core)."""
    return sys.platform.startswith("linux") and (os.cpu_count() or 1) > 1


def shared_zeros(shape: tuple[int, ...]) -> FloatArray:
    """A float64 array of zeros in an anonymous shared mapping: what a forked child writes into it is seen
    by this process (an ordinary array's pages are copied on the child's first write).  Its memory is
    taken page by page as it is first written, by whichever process writes there."""
    count = int(np.prod(shape))
    buffer = mmap.mmap(-1, max(count, 1) * 8)  # anonymous mappings are MAP_SHARED and read as zeros
    out: FloatArray = np.frombuffer(buffer, dtype=np.float64, count=count).reshape(shape)
    return out


def beside(here: Callable[[], T], there: Callable[[], U]) -> tuple[T, U]:
    """``here()`` in this process while ``there()`` runs in a forked child; both results.

    ``there()``'s result must pickle; what it writes into :func:`shared_zeros` arrays is seen here, other
    side effects are lost.  If the child raises, crashes or has not answered ``PATIENCE_FACTOR`` times
    as long after ``here()`` as ``here()`` took (at least ``MIN_PATIENCE_S``), ``there()`` is run here
    (raising its error again, if it has one).
    """
    if not can_fork():
        return here(), there()
    read_fd, write_fd = os.pipe()
    # Python 3.12+ warns (DeprecationWarning, hidden by the default filters) of fork() beside threads: the
    # child may wait on a lock another thread held, and is then given up after the patience below.  The
    # warning is not silenced here: the filters are process-wide state that threads change under each other.
    pid = os.fork()
    if pid == 0:  # the child: compute, answer, and leave without the parent's exit handlers or buffers
        code = 1
        try:
            os.close(read_fd)
            data = pickle.dumps(there(), protocol=pickle.HIGHEST_PROTOCOL)
            with os.fdopen(write_fd, "wb") as pipe:
                pipe.write(data)
            code = 0
        finally:
            os._exit(code)
    os.close(write_fd)
    answer: bytes | None = None
    reaped = False
    try:
        start = time.monotonic()
        mine = here()
        answer, reaped = _read_answer(read_fd, pid,
                                      max(MIN_PATIENCE_S, PATIENCE_FACTOR * (time.monotonic() - start)))
    finally:
        os.close(read_fd)
        if not reaped:  # interrupted or too slow: not waited for any longer
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
    return mine, (pickle.loads(answer) if answer is not None else there())


def _read_answer(fd: int, pid: int, patience_s: float) -> tuple[bytes | None, bool]:
    """The child's whole answer (None when it failed) and whether it has ended and been reaped; (None, False)
    when it was not done within ``patience_s``."""
    deadline = time.monotonic() + patience_s
    chunks: list[bytes] = []
    while True:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            return None, False
        chunk = os.read(fd, 1 << 20)
        if not chunk:
            break
        chunks.append(chunk)
    _, status = os.waitpid(pid, 0)
    return (b"".join(chunks) if os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0 else None), True
