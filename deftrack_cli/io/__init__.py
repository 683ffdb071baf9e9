"""Reading and writing logs.  The only package that imports mcap, rosbags or pandas' CSV parser.

``read_run(path)`` sniffs the format from the file's first bytes (not only its extension) and
dispatches to one reader module per format; every reader returns the same canonical
:class:`~deftrack_cli.model.Run`.  ``write_run(run, path)`` writes any run to MCAP, ROS 1 bag,
ROS 2 bag or CSV.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from deftrack_cli.errors import ConfigError, LogError, OutputError
from deftrack_cli.io.base import LogPath, ReadOptions
from deftrack_cli.io.sniff import sniff_format
from deftrack_cli.model import Run

FORMATS = ("mcap", "ros1bag", "ros2bag", "csv")
_SUFFIX_FORMATS = {".mcap": "mcap", ".bag": "ros1bag", ".csv": "csv", ".tsv": "csv", ".txt": "csv"}


def log_paths(log: LogPath) -> list[Path]:
    """The paths ``log`` names (one path, or several parts), as :class:`Path` objects."""
    paths = [Path(log)] if isinstance(log, str | Path) else [Path(p) for p in log]
    if not paths:
        raise LogError("no log given; pass a log file, a ROS 2 bag folder or the parts of one recording")
    return paths


def log_bytes(paths: Sequence[Path]) -> int:
    """Size of the files ``paths`` name: files, or folders (a ROS 2 bag's) with everything in them."""
    return sum(f.stat().st_size for p in paths for f in ([*p.rglob("*")] if p.is_dir() else [p]) if f.is_file())


def read_run(path: LogPath, options: ReadOptions | None = None) -> Run:
    """Read any supported log into the canonical run model.

    ``path``: a log file or ROS 2 bag folder, a folder of split bags, or several paths that are the parts of
    one recording (read as one run; :mod:`deftrack_cli.io.parts`).
    """
    paths = log_paths(path)
    options = options or ReadOptions()
    if options.tip_link is not None and options.urdf is None:
        raise ConfigError("--tip-link names a link of the URDF given with --urdf; pass --urdf too")
    formats = [sniff_format(p) for p in paths]
    if "csv" in formats and len(paths) > 1:
        raise LogError(f"{paths[formats.index('csv')]}: a CSV file cannot be one part of a recording read from "
                       "several paths; pass it alone (deftrack batch reads many logs, each as its own run)")
    if formats == ["csv"]:
        from deftrack_cli.io.csv_reader import read_csv

        run = read_csv(paths[0], options)
    else:
        from deftrack_cli.io.parts import read_log

        run = read_log(paths, options)
    trim_heap()  # the readers' decode buffers are freed by now; give their pages back
    if not any(len(stream) for stream in run.streams):
        size = log_bytes(paths)
        if size <= 64 and len(paths) == 1:
            raise LogError(f"{paths[0]}: the {formats[0]} file ends after its {size}-byte header; no message was "
                           "recorded")
        raise LogError(f"{run.source}: the log holds no messages on any topic; check that the recording ran")
    if options.urdf is not None:
        run = _pose_from_joints(run, options)
    if len(paths) == 1 and not paths[0].is_dir():
        suffix_fmt = _SUFFIX_FORMATS.get(paths[0].suffix.lower())
        if suffix_fmt is not None and suffix_fmt != formats[0] and not (suffix_fmt == "mcap" and formats[0] ==
                                                                        "ros2bag"):
            run = run.with_notes(f"the file extension {paths[0].suffix} says {suffix_fmt} but the content is "
                                 f"{formats[0]}; read as {formats[0]}")
    return run


def _pose_from_joints(run: Run, options: ReadOptions) -> Run:
    """The pose by forward kinematics of ``--urdf`` from the joint states, then the wrench frame and offsets."""
    from deftrack_cli.io.cleanup import express_wrench_in_base, offset_warning
    from deftrack_cli.io.kinematics import pose_from_joint_states
    from deftrack_cli.model import Role

    assert options.urdf is not None
    had_pose = run.get(Role.POSE) is not None
    run = pose_from_joint_states(run, options.urdf, options.tip_link)
    if not had_pose:  # the readers could not place the wrench without a pose
        run = express_wrench_in_base(run, options)
    return offset_warning(run)


def trim_heap() -> None:
    """Return freed heap memory to the operating system (glibc ``malloc_trim``; a no-op elsewhere).

    Decoding a long log frees hundreds of MB of temporaries that glibc keeps in its heap: on a
    1-hour 1 kHz MCAP the resident size after reading drops from 1.17 GB to 0.47 GB (the run itself
    holds 0.43 GB).  Cheap (a few ms); call it after any stage that frees large temporaries.
    """
    import contextlib
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):  # not glibc (musl, ...): nothing to do
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def format_for_output(path: Path, fmt: str | None) -> str:
    """Output format from ``--format`` or the extension (``.mcap``, ``.bag``, ``.csv``, folder -> ros2bag)."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise OutputError(f"unknown output format {fmt!r}; choose one of {', '.join(FORMATS)}")
        return fmt
    suffix = path.suffix.lower()
    if suffix in (".mcap", ".bag", ".csv"):
        return _SUFFIX_FORMATS[suffix]
    if suffix == "":
        return "ros2bag"
    raise OutputError(f"{path}: cannot tell the output format from the extension {suffix!r}; use .mcap, "
                      ".bag, .csv, a folder name (ROS 2 bag) or --format")


def write_run(run: Run, path: str | Path, fmt: str | None = None, *, force: bool = False) -> Path:
    """Write ``run`` to ``path`` atomically; refuses to overwrite unless ``force``."""
    from deftrack_cli.io.atomic import atomic_output

    path = Path(path)
    fmt = format_for_output(path, fmt)
    with atomic_output(path, force=force, directory=(fmt == "ros2bag")) as tmp:
        if fmt == "mcap":
            from deftrack_cli.io.mcap_writer import write_mcap

            write_mcap(run, tmp)
        elif fmt == "ros1bag":
            from deftrack_cli.io.rosbag1_writer import write_rosbag1

            write_rosbag1(run, tmp)
        elif fmt == "ros2bag":
            from deftrack_cli.io.rosbag2_writer import write_rosbag2

            write_rosbag2(run, tmp)
        else:
            from deftrack_cli.io.csv_writer import write_csv

            write_csv(run, tmp)
    return path
