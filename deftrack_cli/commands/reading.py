"""How a command reads the log it will analyse: beside the loading of the compiled analysis."""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

from deftrack_cli import forked
from deftrack_cli.io.fast.batches import COMPILED_FROM_BYTES

if TYPE_CHECKING:
    from deftrack_cli.io.base import LogPath, ReadOptions
    from deftrack_cli.model import Run

# Smaller logs are read in a forked child beside the warm-up: the readers walk them in Python (io.fast)
FORKED_READ_MAX_BYTES = COMPILED_FROM_BYTES


def read_warmed(log: LogPath, options: ReadOptions) -> Run:
    """The run of ``log`` (:func:`deftrack_cli.io.read_run`), read while
    :func:`deftrack_cli.analysis.warm_up` loads the compiled analysis: how a command reads before it estimates.

    A small log (files below :data:`FORKED_READ_MAX_BYTES`, 8 MiB) is read in a forked child
    (:func:`deftrack_cli.forked.beside`) and comes back pickled, a few MB: both its reading and numba's
    cache loading are Python between small calls, so as two threads they took turns on the GIL (the read
    of the 8 s sample is about a sixth of the command's time).  A larger log is decoded by compiled passes
    that release the GIL, and copying its run back would cost memory: the warm-up runs on a thread
    beside it.  A read that fails in the child is done again here, so its error is the same either way.
    """
    from deftrack_cli.analysis import warm_up
    from deftrack_cli.io import log_bytes, log_paths, read_run

    if forked.can_fork() and log_bytes(log_paths(log)) < FORKED_READ_MAX_BYTES:
        _, run = forked.beside(warm_up, lambda: read_run(log, options))
        return run
    threading.Thread(target=warm_up, name="deftrack-warm-up", daemon=True).start()
    return read_run(log, options)
