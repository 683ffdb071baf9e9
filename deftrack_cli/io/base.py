"""The reader protocol and the options every reader understands."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

from deftrack_cli.model import Run

WrenchFrame = Literal["base", "tool"]
LogPath = str | Path | Sequence[str | Path]  # one log, or the parts of one recording (read as one run)


@dataclass(frozen=True)
class ReadOptions:
    """User choices that steer reading; ``None`` means auto-detect.

    Parameters
    ----------
    pose_topic, wrench_topic, cmd_topic : str or None
        Topic overrides for bags and MCAP.
    tool_frame : str or None
        Child frame to take from ``tf2_msgs/TFMessage`` / ``TransformStamped``.
    wrench_frame : "base", "tool" or None
        Frame the wrench is expressed in when the log does not say.
    columns : mapping role-column -> CSV column name, or column position -> role-column
        CSV overrides, e.g. ``{"x": "PosX", "fz": "Force_Z", "time": "stamp"}`` or ``{"0": "time", "7": "x"}``
        (positions from 0, for tables without a header).
    units : mapping str -> str
        CSV unit overrides, e.g. ``{"position": "mm", "time": "ms", "force": "N"}``.
    rate_hz : float or None
        Sample rate for CSVs without a time column.
    allow_clock_jumps : bool
        Accept a clock that jumps backwards by more than the threshold.
    invert_pose : bool
        The pose topic gives the base in the tool frame: invert it (found by itself for
        TransformStamped / Odometry poses whose child frame is the base).
    urdf, tip_link : str or None
        Take the pose from the joint states by forward kinematics of this URDF (a file, or
        ``kuka_iiwa`` / ``franka_panda`` from pybullet_data) up to ``tip_link``.
    """

    pose_topic: str | None = None
    wrench_topic: str | None = None
    cmd_topic: str | None = None
    tool_frame: str | None = None
    wrench_frame: WrenchFrame | None = None
    columns: Mapping[str, str] = field(default_factory=dict)
    units: Mapping[str, str] = field(default_factory=dict)
    rate_hz: float | None = None
    allow_clock_jumps: bool = False
    clock_jump_threshold_s: float = 0.1
    invert_pose: bool = False
    urdf: str | None = None
    tip_link: str | None = None


class Reader(Protocol):
    """One module per format implements ``read(path, options) -> Run``."""

    def __call__(self, path: Path, options: ReadOptions) -> Run: ...
