"""Clean-up every reader applies once: timestamps, non-finite samples, wrench frame.

Shared by all readers so that the same data gives the same run whatever the file format.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from deftrack_cli.errors import DataError
from deftrack_cli.io.base import ReadOptions
from deftrack_cli.io.tf_tree import Tree, looks_like_base
from deftrack_cli.model import POSE_COLUMNS, WARNING_PREFIX, FloatArray, IntArray, Role, Run, Stream, median_period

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
        from deftrack_cli.io.fast.kernels import needs_cleaning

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


def euler_to_quaternion(angles_rad: FloatArray) -> FloatArray:
    """(N, 3) roll, pitch, yaw [rad], extrinsic x-y-z (ROS RPY) -> (N, 4) quaternions xyzw."""
    from scipy.spatial.transform import Rotation

    out: FloatArray = Rotation.from_euler("xyz", angles_rad).as_quat()
    return out


def matrix_to_quaternion(rotation: FloatArray) -> FloatArray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions xyzw (scipy's, w >= 0 not enforced).

    Matrices that are not quite orthonormal (rounded log values) are taken to their nearest rotation.
    """
    from scipy.spatial.transform import Rotation

    out: FloatArray = Rotation.from_matrix(rotation).as_quat()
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


def express_wrench_in_base(run: Run, options: ReadOptions, tree: Tree | None = None) -> Run:
    """Rotate a tool/sensor-frame wrench into the pose's base frame, once, and note what was done.

    The frame is decided by, in order: ``--wrench-frame``; the wrench message's ``frame_id``
    compared with the pose's base and tool frames; a ``frame_id`` that is neither but that the TF
    ``tree`` links to them (the rotation taken from TF at each wrench stamp); otherwise, a frame_id
    that is neither is taken as a sensor frame on the tool (a warning names it), and a wrench with
    no frame_id as expressed in the base frame (said in a note).
    """
    wrench, pose = run.get(Role.WRENCH), run.get(Role.POSE)
    if wrench is None or pose is None or len(wrench) == 0 or len(pose) == 0:
        return run
    frame = options.wrench_frame
    reason = "--wrench-frame"
    fid = wrench.frame_id.strip("/")
    base, tool = run.base_frame.strip("/"), run.tool_frame.strip("/")
    if frame is None:
        if fid and base and fid == base:
            frame, reason = "base", f"its frame_id {wrench.frame_id!r} is the pose's base frame"
        elif fid and tool and fid == tool:
            frame, reason = "tool", f"its frame_id {wrench.frame_id!r} is the pose's tool frame"
        elif fid:
            resolved = _wrench_through_tf(run, wrench, pose, fid, tree) if tree is not None and tree.has(fid) else None
            if resolved is not None:
                return resolved
            if looks_like_base(fid):
                return run.with_notes(
                    f"{WARNING_PREFIX}wrench {wrench.topic}: its frame_id {wrench.frame_id!r} is not the pose's base "
                    f"frame {run.base_frame or '(not given)'!r} but is named like a base or world frame; taken as "
                    "the base frame (not rotated); pass --wrench-frame base or --wrench-frame tool to choose")
            links = "" if tree is None or not tree.links else " and /tf does not link it to them"
            return _rotate_wrench(run, wrench, pose, None, [
                f"{WARNING_PREFIX}wrench {wrench.topic}: its frame_id {wrench.frame_id!r} is neither the pose's base "
                f"frame {run.base_frame or '(not given)'!r} nor its tool frame {run.tool_frame or '(not given)'!r}"
                f"{links}; taken as a sensor frame on the tool (rotated into the base frame with the measured "
                "orientation); pass --wrench-frame base or --wrench-frame tool to choose"])
        else:
            frame, reason = "base", "the log does not say (use --wrench-frame tool if it is in the sensor frame)"
    if frame == "base":
        return run.with_notes(f"wrench {wrench.topic}: base frame, because {reason}")
    return _rotate_wrench(run, wrench, pose, None, [f"wrench {wrench.topic}: rotated from the tool frame into the "
                                                    f"base frame with the measured orientation, because {reason}"])


def _wrench_through_tf(run: Run, wrench: Stream, pose: Stream, fid: str, tree: Tree) -> Run | None:
    """The wrench rotated from frame ``fid`` by TF: into the base frame, or into the tool frame and then by the
    measured orientation; None when TF does not link ``fid`` to either."""
    base, tool = run.base_frame.strip("/"), run.tool_frame.strip("/")
    chain = " -> ".join(reversed(tree.chain(fid)))
    if base and tree.has(base):
        found = tree.lookup(base, fid, wrench.t_ns)
        if found is not None:
            return _rotate_wrench(run, wrench, pose, found[0], [
                f"wrench {wrench.topic}: its frame_id {fid!r} rotated into the pose's base frame {base!r} through /tf "
                f"({chain}) at each wrench stamp"], held=found[1])
    if tool and tree.has(tool):
        found = tree.lookup(tool, fid, wrench.t_ns)
        if found is not None:
            in_tool = _rotate_wrench(run, wrench, pose, found[0], [], held=found[1], frame_id=tool)
            turned = in_tool.get(Role.WRENCH)
            assert turned is not None
            return _rotate_wrench(in_tool, turned, pose, None, [
                f"wrench {wrench.topic}: its frame_id {fid!r} rotated into the pose's tool frame {tool!r} through /tf "
                "at each wrench stamp, then into the base frame with the measured orientation"])
    if not base:
        root = tree.root(fid)
        found = tree.lookup(root, fid, wrench.t_ns)
        if found is not None:
            return _rotate_wrench(run, wrench, pose, found[0], [
                f"{WARNING_PREFIX}wrench {wrench.topic}: its frame_id {fid!r} rotated through /tf ({chain}) into the "
                f"TF root {root!r}, because the pose {pose.topic} does not name its frame (taken as {root!r}); "
                "pass --wrench-frame base or --wrench-frame tool to choose otherwise"], held=found[1], frame_id=root)
    return None


def _rotate_wrench(run: Run, wrench: Stream, pose: Stream, rotation: FloatArray | None, notes: list[str], *,
                   held: int = 0, frame_id: str | None = None) -> Run:
    """``run`` with its wrench rotated by the poses ``rotation`` (N, 7) at the wrench stamps, or by the measured
    orientation when None."""
    if rotation is None:
        rot = quaternion_to_matrix(orientation_at(pose, wrench.t_ns))
    else:
        rot = quaternion_to_matrix(rotation[:, 3:7] / np.linalg.norm(rotation[:, 3:7], axis=1)[:, None])
    values = wrench.values.copy()
    values[:, 0:3] = np.einsum("nij,nj->ni", rot, wrench.values[:, 0:3])
    values[:, 3:6] = np.einsum("nij,nj->ni", rot, wrench.values[:, 3:6])
    frame = frame_id if frame_id is not None else (run.base_frame or "base")
    rotated = Stream(wrench.topic, wrench.msg_type, Role.WRENCH, wrench.t_ns, values, wrench.columns,
                     wrench.units, frame_id=frame, time_source=wrench.time_source)
    if held:
        notes = [*notes, f"wrench {wrench.topic}: {held} TF lookups fell outside a moving link's samples and were "
                         "held at its first / last sample"]
    streams = [rotated if s is wrench else s for s in run.streams]
    return run.with_streams(streams, notes)


def offset_warning(run: Run, samples: int = 5) -> Run:
    """Warn when the pose and the wrench cover times offset by more than ``samples`` sample periods (a clock or
    stamp offset between them: the filter would pair each pose with a wrench from another moment)."""
    pose, wrench = run.get(Role.POSE), run.get(Role.WRENCH)
    if pose is None or wrench is None or len(pose) < 2 or len(wrench) < 2:
        return run
    period_ns = max(median_period(pose.t_ns), median_period(wrench.t_ns))
    tolerance_ns = max(samples * period_ns, 20e6)
    start = float(pose.t_ns[0] - wrench.t_ns[0])
    end = float(pose.t_ns[-1] - wrench.t_ns[-1])
    if abs(start) <= tolerance_ns and abs(end) <= tolerance_ns:
        return run

    def said(delta_ns: float) -> str:
        return f"{abs(delta_ns) * 1e-9:.3f} s {'after' if delta_ns > 0 else 'before'}"

    if abs(start) > tolerance_ns and abs(end) > tolerance_ns and (start > 0) == (end > 0):
        what = (f"the pose {pose.topic} starts {said(start)} and ends {said(end)} the wrench {wrench.topic}: their "
                "stamps look offset (future-dated or another clock)")
    else:
        what = (f"the pose {pose.topic} starts {said(start)} and ends {said(end)} the wrench {wrench.topic}, more "
                "than they should for one recording")
    return run.with_notes(f"{WARNING_PREFIX}{what}; more than {samples} samples ({tolerance_ns * 1e-9:.3f} s); "
                          "check the time sources in `deftrack info`")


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
