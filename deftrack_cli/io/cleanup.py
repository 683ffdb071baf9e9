"""Clean-up every reader applies once: timestamps, non-finite samples, wrench frame.

Shared by all readers so that the same data gives the same run whatever the file format.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from deftrack_cli.errors import DataError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.model import POSE_COLUMNS, FloatArray, IntArray, Role, Run, Stream

# No robot measurement in SI units comes near this (a position of 10^9 km, a force of 10^12 N): such a
# value is a corrupted sample (a flipped exponent bit, a garbage float), dropped like a NaN.
NON_PHYSICAL = 1e12
_COMPILED_FROM = 100_000  # samples: longer streams are first checked in one compiled pass (numba)


def clean_samples(
    source: str,
    topic: str,
    t_ns: IntArray,
    values: FloatArray,
    options: ReadOptions,
    *,
    max_abs: float | None = None,
    keep_nan: bool = False,
) -> tuple[IntArray, FloatArray, list[str]]:
    """Sort (stable), drop duplicated stamps and non-finite rows; refuse large backward jumps.

    Parameters
    ----------
    t_ns : (N,) int64
        Stamps as recorded.
    values : (N, C) float64
        Samples in SI units.
    max_abs : float or None
        Rows with a value beyond this magnitude are dropped as corrupted (pass
        :data:`NON_PHYSICAL` for measured pose and wrench streams; not for free-form columns,
        which may hold epoch stamps or counters).
    keep_nan : bool
        Keep rows holding NaN (only infinities are dropped): for the simulator's truth, where NaN
        is a value ("not observable here"), not a corrupted sample.

    Returns
    -------
    t_ns, values, notes
        Strictly increasing stamps, matching rows, and one note per repair made.
    """
    notes: list[str] = []
    t_ns = np.asarray(t_ns, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64).reshape(len(t_ns), -1)
    if len(t_ns) >= _COMPILED_FROM and (max_abs is None or max_abs >= 0):
        from deftrack_cli.io.kernels import needs_cleaning

        # one pass instead of the (N,) and (N, C) temporaries below: most streams need no repair at all
        limit = np.uint64(2**64 - 1) if max_abs is None else np.array(float(max_abs)).view(np.uint64)
        bits = np.ascontiguousarray(values).reshape(-1).view(np.uint64)
        if not needs_cleaning(np.ascontiguousarray(t_ns), bits, limit):
            return t_ns, values, notes
    if len(t_ns) > 1:
        steps = np.diff(t_ns)
        backwards = steps < 0
        if backwards.any():
            worst_s = float(-steps.min()) * 1e-9
            if worst_s > options.clock_jump_threshold_s and not options.allow_clock_jumps:
                raise DataError(
                    f"{source}: the clock of {topic} jumps backwards by {worst_s:.3f} s "
                    f"({int(backwards.sum())} times); pass --allow-clock-jumps to sort the samples anyway"
                )
            order = np.argsort(t_ns, kind="stable")
            t_ns, values = t_ns[order], values[order]
            notes.append(f"{topic}: {int(backwards.sum())} out-of-order stamps sorted")
    if len(t_ns) > 1:
        keep = np.ones(len(t_ns), dtype=bool)
        keep[1:] = np.diff(t_ns) > 0
        dropped = int((~keep).sum())
        if dropped:
            t_ns, values = t_ns[keep], values[keep]
            notes.append(f"{topic}: {dropped} samples with a duplicated stamp dropped (first kept)")
    if values.size:
        finite = ~np.isinf(values).any(axis=1) if keep_nan else np.isfinite(values).all(axis=1)
    else:
        finite = np.ones(len(t_ns), dtype=bool)
    if not finite.all():
        bad = int((~finite).sum())
        t_ns, values = t_ns[finite], values[finite]
        notes.append(f"{topic}: {bad} samples with {'inf' if keep_nan else 'NaN/inf'} values dropped")
    if max_abs is not None and values.size:
        huge = (np.abs(values) > max_abs).any(axis=1)
        if huge.any():
            t_ns, values = t_ns[~huge], values[~huge]
            notes.append(f"{topic}: {int(huge.sum())} samples with non-physical values (beyond {max_abs:.0e} in SI "
                         "units: corrupted) dropped")
    return t_ns, values, notes


def normalise_quaternions(source: str, topic: str, quat_xyzw: FloatArray) -> FloatArray:
    """Return unit quaternions, shape (N, 4); refuse all-zero ones (no orientation recorded).

    Each row is first scaled by its largest component so that huge (corrupted but finite) values
    neither overflow the norm nor turn into zeros.
    """
    quat = np.asarray(quat_xyzw, dtype=np.float64).reshape(-1, 4)
    peak = np.abs(quat).max(axis=1) if len(quat) else np.zeros(0)
    with np.errstate(over="ignore", invalid="ignore"):
        norms = np.linalg.norm(quat, axis=1)
    zero = ~(np.where(np.isfinite(norms), norms, peak) >= 1e-9)
    if zero.any():
        raise DataError(f"{source}: {topic} has {int(zero.sum())} zero quaternions; "
                        "the orientation is not recorded or the column mapping is wrong (see --columns)")
    scaled = quat / peak[:, None]
    out: FloatArray = scaled / np.linalg.norm(scaled, axis=1)[:, None]
    return out


def quaternion_to_matrix(quat_xyzw: FloatArray) -> FloatArray:
    """Rotation matrices base-from-tool, shape (N, 3, 3), from unit quaternions (N, 4) xyzw."""
    x, y, z, w = (quat_xyzw[:, i] for i in range(4))
    out = np.empty((len(quat_xyzw), 3, 3))
    out[:, 0, 0] = 1 - 2 * (y * y + z * z)
    out[:, 0, 1] = 2 * (x * y - z * w)
    out[:, 0, 2] = 2 * (x * z + y * w)
    out[:, 1, 0] = 2 * (x * y + z * w)
    out[:, 1, 1] = 1 - 2 * (x * x + z * z)
    out[:, 1, 2] = 2 * (y * z - x * w)
    out[:, 2, 0] = 2 * (x * z - y * w)
    out[:, 2, 1] = 2 * (y * z + x * w)
    out[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def orientation_at(pose: Stream, t_ns: IntArray) -> FloatArray:
    """Measured orientation at arbitrary stamps by slerp, clamped at the ends; (M, 4) xyzw."""
    from scipy.spatial.transform import Rotation, Slerp

    quat = pose.quaternion_xyzw
    if len(pose) == 1:
        return np.repeat(quat, len(t_ns), axis=0)
    slerp = Slerp(pose.t_ns.astype(np.float64), Rotation.from_quat(quat))
    clamped = np.clip(t_ns, pose.t_ns[0], pose.t_ns[-1]).astype(np.float64)
    out: FloatArray = slerp(clamped).as_quat()
    return out


def express_wrench_in_base(run: Run, options: ReadOptions) -> Run:
    """Rotate a tool/sensor-frame wrench into the pose's base frame, once, and note what was done.

    The frame is decided by, in order: ``--wrench-frame``; the wrench message's ``frame_id``
    compared with the pose's base and tool frames; otherwise base frame is assumed (and said).
    """
    wrench, pose = run.get(Role.WRENCH), run.get(Role.POSE)
    if wrench is None or pose is None or len(wrench) == 0 or len(pose) == 0:
        return run
    frame = options.wrench_frame
    reason = "--wrench-frame"
    if frame is None:
        fid = wrench.frame_id.strip("/")
        if fid and run.base_frame and fid == run.base_frame.strip("/"):
            frame, reason = "base", f"its frame_id {wrench.frame_id!r} is the pose's base frame"
        elif fid and run.tool_frame and fid == run.tool_frame.strip("/"):
            frame, reason = "tool", f"its frame_id {wrench.frame_id!r} is the pose's tool frame"
        elif fid and fid != run.base_frame.strip("/") and run.base_frame:
            frame, reason = "tool", (f"its frame_id {wrench.frame_id!r} differs from the pose's base frame "
                                     f"{run.base_frame!r} (sensor frame assumed attached to the tool)")
        else:
            frame, reason = "base", "the log does not say (use --wrench-frame tool if it is in the sensor frame)"
    if frame == "base":
        return run.with_notes(f"wrench {wrench.topic}: base frame, because {reason}")
    rot = quaternion_to_matrix(orientation_at(pose, wrench.t_ns))
    values = wrench.values.copy()
    values[:, 0:3] = np.einsum("nij,nj->ni", rot, wrench.values[:, 0:3])
    values[:, 3:6] = np.einsum("nij,nj->ni", rot, wrench.values[:, 3:6])
    rotated = Stream(wrench.topic, wrench.msg_type, Role.WRENCH, wrench.t_ns, values, wrench.columns,
                     wrench.units, frame_id=run.base_frame or "base", time_source=wrench.time_source)
    streams = [rotated if s is wrench else s for s in run.streams]
    return run.with_streams(streams, [f"wrench {wrench.topic}: rotated from the tool frame into the base frame "
                                      f"with the measured orientation, because {reason}"])


def pose_stream(topic: str, msg_type: str, role: Role, t_ns: IntArray, position_m: FloatArray,
                quat_xyzw: FloatArray, frame_id: str = "", time_source: str = "header") -> Stream:
    """Build a pose stream from (N, 3) positions [m] and (N, 4) quaternions xyzw."""
    values = np.concatenate([position_m, quat_xyzw], axis=1)
    return Stream(topic, msg_type, role, t_ns, values, POSE_COLUMNS, ("m", "m", "m", "", "", "", ""),
                  frame_id=frame_id, time_source=time_source)


def unique_roles(streams: Sequence[Stream]) -> list[Stream]:
    """Keep the first stream of each role; later ones become ``Role.OTHER``."""
    seen: set[Role] = set()
    out = []
    for s in streams:
        if s.role is not Role.OTHER and s.role in seen:
            out.append(s.with_role(Role.OTHER))
        else:
            seen.add(s.role)
            out.append(s)
    return out
