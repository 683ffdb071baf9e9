"""Canonical run model: what every reader produces and every other part consumes.

A :class:`Run` is an immutable set of :class:`Stream` objects plus provenance.  Each stream keeps
its own timestamps (int64 nanoseconds, strictly increasing after the reader's clean-up) and a
float64 value array of shape ``(N, C)`` whose columns carry names and SI units.  Streams are never
resampled at read time: the observer runs at the rates the data was recorded.

Conventions (converted once, at the I/O boundary):

* positions in m, forces in N, torques in N·m, stiffness N/m, damping N·s/m, time int64 ns;
* quaternions are x, y, z, w (ROS and scipy order);
* the measured wrench is expressed in the base frame (the frame of the measured pose) once the
  reader is done; what was assumed to get there is recorded in ``Run.notes``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from deftrack_cli.errors import MissingStreamError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

PHASE_LABELS: tuple[str, ...] = ("A", "B", "C", "D")
WARNING_PREFIX = "warning: "  # a note that every command also prints as a warning (a likely wrong reading)


class Role(enum.StrEnum):
    """What a stream means to deftrack; the rest of the program asks for streams by role."""

    POSE = "pose"  # measured tool pose: x, y, z [m], qx, qy, qz, qw
    WRENCH = "wrench"  # measured wrench: fx, fy, fz [N], tx, ty, tz [N·m] (base frame)
    CMD_POSE = "cmd_pose"  # commanded / reference pose x⁰, same columns as POSE
    JOINT_STATES = "joint_states"  # <joint>/position [rad], <joint>/velocity, <joint>/effort
    TRUTH_STIFFNESS = "truth_stiffness"  # x, y, z [N/m]
    TRUTH_DAMPING = "truth_damping"  # x, y, z [N·s/m]
    TRUTH_PHASE = "truth_phase"  # one column "phase": index into labels ("A".."D")
    OTHER = "other"  # anything else the log carries (kept for `info`)


POSE_COLUMNS: tuple[str, ...] = ("x", "y", "z", "qx", "qy", "qz", "qw")
POSE_UNITS: tuple[str, ...] = ("m", "m", "m", "", "", "", "")
WRENCH_COLUMNS: tuple[str, ...] = ("fx", "fy", "fz", "tx", "ty", "tz")
WRENCH_UNITS: tuple[str, ...] = ("N", "N", "N", "N·m", "N·m", "N·m")
VECTOR_COLUMNS: tuple[str, ...] = ("x", "y", "z")


_PERIOD_STRETCHES, _PERIOD_STRETCH = 100, 2001  # samples


def median_period(t: Any) -> float:
    """Median spacing of the sorted stamps ``t`` (N,) in their own unit (ns or s); NaN for fewer than two.

    A longer stream than 100 stretches of 2001 samples is judged by such stretches spread over it: its
    typical period, without partitioning every spacing of an hour at 1 kHz (the same value on a regular
    stream; only where a tolerance or a window width comes from the period).
    """
    t = np.asarray(t)
    n = len(t)
    if n < 2:
        return math.nan
    if n <= _PERIOD_STRETCHES * _PERIOD_STRETCH:
        return float(np.median(np.diff(t)))
    starts = np.linspace(0, n - _PERIOD_STRETCH, _PERIOD_STRETCHES).astype(np.int64)
    return float(np.median(np.diff(t[starts[:, None] + np.arange(_PERIOD_STRETCH)], axis=1)))


def _frozen(array: npt.ArrayLike, dtype: type) -> Any:
    """A read-only copy of ``array``; an array already read-only and of ``dtype`` is kept as it is
    (:func:`handed_over`: a reader's columns of an hour of samples are not copied again)."""
    if isinstance(array, np.ndarray) and array.dtype == dtype and not array.flags.writeable:
        return array
    out: Any = np.array(array, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


def handed_over(array: Any) -> Any:
    """A read-only view of ``array``, for a :class:`Stream` to keep without a copy.

    For arrays their maker has just computed and will not write again (a reader's decoded columns);
    anything else is copied by the Stream, so that nobody's later writes reach it.
    """
    view = np.asarray(array).view()
    view.setflags(write=False)
    return view


@dataclass(frozen=True, eq=False)
class Stream:
    """One time series of a run.

    Parameters
    ----------
    topic : str
        Topic name, or a CSV-derived name such as ``csv:pose``.
    msg_type : str
        Message type as the source names it (``geometry_msgs/msg/PoseStamped``), or ``csv``.
    role : Role
        What the stream is used for.
    t_ns : (N,) int64
        Timestamps, ns since the Unix epoch (or since an arbitrary origin for CSVs without one).
    values : (N, C) float64
        Samples, SI units.
    columns, units : tuple of C str
        Column names and their units.
    frame_id : str
        Frame the values are expressed in, ``""`` when unknown.
    labels : tuple of str
        For string-valued streams (phase), ``values[:, 0]`` indexes into ``labels``.
    time_source : str
        ``"header"`` (message header stamps), ``"log"`` (recording time) or ``"column"`` (CSV).
    fields : tuple of str
        For topics deftrack does not convert: the numeric fields of their message definition
        (``x``, ``O_T_EE[16]``, ``poses[].position.x``), what ``--pose-topic TOPIC:FIELDS`` can name.
    """

    topic: str
    msg_type: str
    role: Role
    t_ns: IntArray
    values: FloatArray
    columns: tuple[str, ...]
    units: tuple[str, ...]
    frame_id: str = ""
    labels: tuple[str, ...] = ()
    time_source: str = "header"
    fields: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        t_ns = _frozen(self.t_ns, np.int64).reshape(-1)
        values = _frozen(self.values, np.float64)
        if values.ndim == 1:
            values = values.reshape(-1, 1)
            values.setflags(write=False)
        if values.shape[0] != t_ns.shape[0]:
            raise ValueError(f"stream {self.topic}: {t_ns.shape[0]} stamps but {values.shape[0]} rows")
        if values.shape[1] != len(self.columns) or len(self.columns) != len(self.units):
            raise ValueError(f"stream {self.topic}: {values.shape[1]} value columns, {self.columns}, {self.units}")
        object.__setattr__(self, "t_ns", t_ns)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "role", Role(self.role))

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def column(self, name: str) -> FloatArray:
        """Return one column by name, shape (N,)."""
        try:
            index = self.columns.index(name)
        except ValueError:
            raise KeyError(f"stream {self.topic} has no column {name!r} (has {', '.join(self.columns)})") from None
        col: FloatArray = self.values[:, index]
        return col

    def columns_of(self, names: Iterable[str]) -> FloatArray:
        """Return several columns by name, shape (N, len(names))."""
        indices = [self.columns.index(n) for n in names]
        if indices == list(range(indices[0], indices[0] + len(indices))):
            # consecutive columns (x y z, qx..qw, fx fy fz): a read-only view, no copy of an hour of data
            view: FloatArray = self.values[:, indices[0]:indices[0] + len(indices)]
            return view
        out: FloatArray = self.values[:, indices]
        return out

    @property
    def position_m(self) -> FloatArray:
        """(N, 3) positions of a pose stream, m."""
        return self.columns_of(POSE_COLUMNS[:3])

    @property
    def quaternion_xyzw(self) -> FloatArray:
        """(N, 4) unit quaternions x, y, z, w of a pose stream."""
        return self.columns_of(POSE_COLUMNS[3:])

    @property
    def force_n(self) -> FloatArray:
        """(N, 3) forces of a wrench stream, N."""
        return self.columns_of(WRENCH_COLUMNS[:3])

    @property
    def torque_nm(self) -> FloatArray:
        """(N, 3) torques of a wrench stream, N·m."""
        return self.columns_of(WRENCH_COLUMNS[3:])

    @property
    def duration_s(self) -> float:
        return float(self.t_ns[-1] - self.t_ns[0]) * 1e-9 if len(self) > 1 else 0.0

    def label_at(self, index: int) -> str:
        return self.labels[int(self.values[index, 0])]

    def with_role(self, role: Role) -> Stream:
        return replace(self, role=role)


@dataclass(frozen=True, eq=False)
class Run:
    """A whole recording in canonical form.

    Parameters
    ----------
    source : str
        Path of the file or folder it was read from.
    format : str
        ``mcap``, ``ros1bag``, ``ros2bag``, ``csv``.
    streams : tuple of Stream
        Every stream, at most one per role except ``Role.OTHER``.
    base_frame, tool_frame : str
        Frame names of the pose (``""`` when the log does not say).
    metadata : mapping str -> str
        Free metadata (simulation parameters, robot gains, recorder info).
    notes : tuple of str
        Every assumption the reader made (units, time source, frame of the wrench, dropped samples),
        printed by ``deftrack info``.
    """

    source: str
    format: str
    streams: tuple[Stream, ...]
    base_frame: str = ""
    tool_frame: str = ""
    metadata: Mapping[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "streams", tuple(self.streams))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))
        object.__setattr__(self, "notes", tuple(self.notes))
        roles = [s.role for s in self.streams if s.role is not Role.OTHER]
        dup = {r for r in roles if roles.count(r) > 1}
        if dup:
            raise ValueError(f"run {self.source}: more than one stream for role(s) {sorted(dup)}")

    def __reduce__(self) -> tuple[type[Run], tuple[object, ...]]:
        """Pickled through the constructor, every field in order, the metadata as a plain dict (a mapping
        proxy does not pickle): a run read in a forked child comes back whole."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values["metadata"] = dict(self.metadata)
        return Run, tuple(values.values())

    def get(self, role: Role) -> Stream | None:
        """The stream with this role, or None."""
        for stream in self.streams:
            if stream.role is role:
                return stream
        return None

    def require(self, role: Role, hint: str = "") -> Stream:
        """The stream with this role, or a :class:`MissingStreamError` naming the file."""
        stream = self.get(role)
        if stream is None or len(stream) == 0:
            what = {Role.POSE: "measured pose", Role.WRENCH: "wrench (force)"}.get(role, role.value)
            extra = f"; {hint}" if hint else ""
            raise MissingStreamError(f"{self.source}: no {what} stream found{extra}")
        return stream

    @property
    def pose(self) -> Stream:
        return self.require(Role.POSE, "name it with --pose-topic (bags/MCAP) or --columns (CSV)")

    @property
    def wrench(self) -> Stream:
        return self.require(Role.WRENCH, "name it with --wrench-topic (bags/MCAP) or --columns (CSV)")

    @property
    def start_ns(self) -> int:
        """Earliest timestamp of any non-empty stream (time origin of ``time_s`` columns)."""
        starts = [int(s.t_ns[0]) for s in self.streams if len(s)]
        return min(starts) if starts else 0

    @property
    def end_ns(self) -> int:
        ends = [int(s.t_ns[-1]) for s in self.streams if len(s)]
        return max(ends) if ends else 0

    @property
    def has_truth(self) -> bool:
        return self.get(Role.TRUTH_STIFFNESS) is not None

    @property
    def read_warnings(self) -> tuple[str, ...]:
        """The notes that are warnings (what was read is likely wrong unless an option says otherwise)."""
        return tuple(n.removeprefix(WARNING_PREFIX) for n in self.notes if n.startswith(WARNING_PREFIX))

    def with_streams(self, streams: Iterable[Stream], notes: Iterable[str] = ()) -> Run:
        return replace(self, streams=tuple(streams), notes=(*self.notes, *notes))

    def with_notes(self, *notes: str) -> Run:
        return replace(self, notes=(*self.notes, *notes))
