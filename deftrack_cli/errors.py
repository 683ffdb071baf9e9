"""User-facing errors.

Every problem the user can fix (a bad file, a missing stream, a bad option value, a bad
configuration) raises a :class:`DeftrackError` carrying one sentence that names the file, the
stream and what to do.  The CLI prints ``error: <sentence>`` and exits 1.  Anything else is a
bug and keeps its traceback.
"""

from __future__ import annotations


class DeftrackError(Exception):
    """Base class of every user-facing problem; ``str(err)`` is the one sentence shown."""

    exit_code = 1


class LogError(DeftrackError):
    """The log cannot be read: empty, truncated, unknown format, corrupted."""


class MissingStreamError(LogError):
    """A stream the command needs (pose, wrench, ...) is not in the log."""


class DataError(DeftrackError):
    """The data is readable but unusable: NaN, no contact, clock jumps, too short."""


class ConfigError(DeftrackError):
    """Bad configuration file, bad option value or bad profile string."""


class OutputError(DeftrackError):
    """An output file cannot be written (exists without --force, bad extension, ...)."""


class SimError(DeftrackError):
    """The simulation cannot run as asked (no display for --gui, unstable parameters, ...)."""


class ViewerError(DeftrackError):
    """The Rerun viewer cannot be spawned or reached."""
