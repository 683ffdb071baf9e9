"""Atomic output: write to a temporary sibling, then rename; never overwrite without force.

A command that writes several files (``estimate --out t.csv --summary s.json``, ``view --rrd
--plot``) runs inside :func:`all_or_nothing` (the CLI's ``user_errors`` does it for every
command): its outputs are moved into place together when the command succeeds, and an error or a
Ctrl-C anywhere removes them all, so no run leaves a partial set of results behind.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from deftrack_cli.errors import OutputError


@dataclass(frozen=True)
class _Pending:
    tmp_dir: Path
    tmp: Path
    path: Path
    force: bool


_GROUP: contextvars.ContextVar[list[_Pending] | None] = contextvars.ContextVar("deftrack_atomic_group",
                                                                               default=None)


def _check_target(item: _Pending) -> None:
    if (item.path.exists() or item.path.is_symlink()) and not item.force:
        # appeared while we were working (another process): do not clobber it
        raise OutputError(f"{item.path}: was created by someone else while deftrack ran; pass --force to "
                          "overwrite it")


def _move_into_place(item: _Pending) -> None:
    _check_target(item)
    path = item.path
    if path.exists() or path.is_symlink():
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    os.replace(item.tmp, path)


@contextlib.contextmanager
def atomic_output(path: Path, *, force: bool = False, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success move it into place.

    On any exception (Ctrl-C included) the temporary file or folder is removed and ``path`` is
    left as it was.  For ``directory=True`` the yielded path does not exist yet (writers such as
    rosbags' create the folder themselves).  Inside :func:`all_or_nothing` the move waits for the
    end of the group.
    """
    path = Path(path)
    if path.exists() and not force:
        raise OutputError(f"{path}: already exists; pass --force to overwrite it")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{path}: the folder {parent} does not exist")
    try:
        tmp_dir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    except OSError as err:
        raise OutputError(f"{path}: cannot write in {parent} ({err.strerror}); choose another output folder") from None
    tmp = tmp_dir / path.name
    deferred = False
    try:
        yield tmp
        if not tmp.exists():
            raise OutputError(f"{path}: the writer produced nothing")
        item = _Pending(tmp_dir, tmp, path, force)
        group = _GROUP.get()
        if group is None:
            _move_into_place(item)
        else:
            group.append(item)
            deferred = True
    finally:
        if not deferred:
            shutil.rmtree(tmp_dir, ignore_errors=True)


@contextlib.contextmanager
def all_or_nothing() -> Iterator[None]:
    """Outputs written by :func:`atomic_output` inside the block appear together when it ends cleanly.

    Any exception (``KeyboardInterrupt`` included) removes every temporary output of the block and
    leaves the targets as they were.  Nested blocks join the outermost one.
    """
    if _GROUP.get() is not None:
        yield
        return
    group: list[_Pending] = []
    token = _GROUP.set(group)
    try:
        yield
    except BaseException:
        _GROUP.reset(token)
        for item in group:
            shutil.rmtree(item.tmp_dir, ignore_errors=True)
        raise
    _GROUP.reset(token)
    try:
        for item in group:  # every conflict before the first move: all or nothing
            _check_target(item)
        for item in group:
            _move_into_place(item)
    finally:
        for item in group:
            shutil.rmtree(item.tmp_dir, ignore_errors=True)
