"""Atomic output: write to a temporary sibling, then rename; never overwrite without force."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from deftrack_cli.errors import OutputError


@contextlib.contextmanager
def atomic_output(path: Path, *, force: bool = False, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success move it into place.

    On any exception (Ctrl-C included) the temporary file or folder is removed and ``path`` is
    left as it was.  For ``directory=True`` the yielded path does not exist yet (writers such as
    rosbags' create the folder themselves).
    """
    path = Path(path)
    if path.exists() and not force:
        raise OutputError(f"{path}: already exists; pass --force to overwrite it")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"{path}: the folder {parent} does not exist")
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    tmp = tmp_dir / path.name
    try:
        yield tmp
        if not tmp.exists():
            raise OutputError(f"{path}: the writer produced nothing")
        if path.exists():
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
