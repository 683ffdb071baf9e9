"""Task-phase segmentation A-D (paper section IV), from pose and force data alone.

* A: approach in free space, until the environment is found (no contact);
* B: exploration in contact, rotations held;
* C: insertion, rotations active, until they reach a steady state;
* D: holding position and a desired deformation (after C, or once tracking is steady).

Contact comes from :func:`deftrack_cli.contact.detect_contacts` (the detector the observer
uses); rotation activity from the angular speed of the measured (and, when logged, commanded)
orientation; steady state from a settling window on the translational / angular speed.  All
thresholds default to multiples of the run's own noise floor, so the same defaults work on a
simulated iiwa, a palpation robot in mm and a person's demonstration.  Runs that do not contain
all four phases are normal: the result says what was found and why.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from deftrack_cli.config import known_fields
from deftrack_cli.contact import ContactInterval
from deftrack_cli.errors import ConfigError
from deftrack_cli.model import PHASE_LABELS, FloatArray, IntArray, median_period
from deftrack_cli.timeline import first_quiet, is_sorted, linear_speed, moving_sums_mean, off_band, sorted_range
from deftrack_cli.timeline import window_bounds as stamp_windows

BoolArray = npt.NDArray[np.bool_]
StrArray = npt.NDArray[np.str_]

_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class PhaseConfig:
    """Section ``[phases]`` of the configuration.

    Parameters
    ----------
    smoothing_s : float
        Length of the moving-average window applied to the speeds (and to the deformation tested
        against its band) [s].
    settle_window_s : float
        A speed must stay below its threshold this long to count as steady [s].
    rotation_threshold_rad_s : float
        Angular speed above which rotations are active; 0 derives it from the noise floor.
    rotation_factor : float
        Auto rotation threshold = factor × the angular speed that orientation noise alone shows.
    rotation_floor_rad_s : float
        Lower bound of the auto rotation threshold [rad/s].
    min_rotation_rad : float
        Rotation stretches that turn less than this are ignored (noise bursts) [rad].
    translation_threshold_m_s : float
        Speed below which the tool is steady; 0 derives it from the noise floor.
    translation_factor : float
        Auto translation threshold = factor × the speed that position noise alone shows.
    translation_floor_m_s : float
        Lower bound of the auto translation threshold [m/s].
    min_phase_s : float
        Intervals shorter than this are merged into their neighbour [s].
    snap_drop_fraction, snap_window_s : float
        A snap (the part seating, e.g. a snap-fit) is a fall of the contact force by at least this
        fraction of its peak within this window [s]; it ends the insertion (C) like settled rotations.
    snap_min_force_factor : float
        The peak before a snap must exceed this multiple of the contact threshold.
    hold_speed_factor : float
        With a known desired deformation, holding also needs the tool speed below this × the
        translation threshold (exploration slides at the desired deformation).
    rotation_release_ratio : float
        Rotations count as settled below this fraction of the onset threshold (hysteresis).
    deformation_band : float
        With a known desired deformation, holding (D) needs the deformation within this fraction of it.
    insertion_speed_fraction : float
        Phase C ends when the tool speed also stays below this fraction of its peak during the insertion.
    retract_distance_m : float
        During an insertion, a loss of contact while the tool moves less than this [m] is not a new
        approach (the part is in its seat, the force just fell below the release threshold).
    """

    smoothing_s: float = 0.05
    settle_window_s: float = 0.3
    rotation_threshold_rad_s: float = 0.0
    rotation_factor: float = 8.0
    rotation_floor_rad_s: float = 0.05
    min_rotation_rad: float = 0.05
    translation_threshold_m_s: float = 0.0
    translation_factor: float = 8.0
    translation_floor_m_s: float = 5e-4
    min_phase_s: float = 0.05
    snap_drop_fraction: float = 0.5
    snap_window_s: float = 0.1
    snap_min_force_factor: float = 5.0
    retract_distance_m: float = 0.005
    insertion_speed_fraction: float = 0.25
    deformation_band: float = 0.1
    rotation_release_ratio: float = 0.4
    hold_speed_factor: float = 3.0

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> PhaseConfig:
        config = cls(**known_fields(cls, section))
        if config.smoothing_s <= 0 or config.settle_window_s <= 0:
            raise ConfigError("[phases] smoothing_s and settle_window_s must be positive")
        return config


@dataclass(frozen=True)
class PhaseInterval:
    """One phase interval ``[start_ns, end_ns)`` with the evidence for where it starts."""

    phase: str
    start_ns: int
    end_ns: int
    evidence: str


@dataclass(frozen=True)
class Segmentation:
    """Result of :func:`segment_phases`: intervals in time order plus run-level notes."""

    intervals: tuple[PhaseInterval, ...]
    notes: tuple[str, ...]
    rotation_threshold_rad_s: float
    translation_threshold_m_s: float

    def phases_found(self) -> str:
        return "".join(dict.fromkeys(i.phase for i in self.intervals))


def moving_average(t_ns: IntArray, values: FloatArray, window_s: float, *,
                   bounds: tuple[IntArray, IntArray] | None = None) -> FloatArray:
    """Centred moving average over a time window, for irregular sampling; (N,) -> (N,).

    ``bounds``: the ``(lo, hi)`` of :func:`window_bounds` for this window, when several signals
    share the stamps (computed here otherwise).
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    lo, hi = bounds if bounds is not None else window_bounds(t_ns, window_s)
    # (csum[hi] - csum[lo]) / max(hi - lo, 1) in one compiled pass (an hour at 1 kHz: no 29 MB temporaries)
    return moving_sums_mean(values, lo, hi)


def window_bounds(t_ns: IntArray, window_s: float) -> tuple[IntArray, IntArray]:
    """First index at or after ``t - window_s / 2`` and first index after ``t + window_s / 2``, per stamp (N,)."""
    return stamp_windows(t_ns, int(window_s * 0.5e9))


def _window_ends(t_ns: IntArray, window_s: float) -> tuple[IntArray, IntArray, FloatArray]:
    """Indices of the samples ``window_s / 2`` before and after each stamp, and their time apart [s]."""
    lo, hi = window_bounds(t_ns, window_s)
    np.clip(lo, 0, len(t_ns) - 1, out=lo)
    hi -= 1
    np.clip(hi, 0, len(t_ns) - 1, out=hi)
    span_s = (t_ns[hi] - t_ns[lo]).astype(np.float64) * 1e-9
    return lo, hi, np.maximum(span_s, 1e-9)


def linear_speed_m_s(t_ns: IntArray, position_m: FloatArray, window_s: float) -> FloatArray:
    """Tool speed [m/s], (N,): displacement of the window-averaged position across ``window_s``.

    The position is averaged over ``window_s / 2`` (:func:`moving_average`), its change taken between
    the samples ``window_s / 2`` before and after each stamp and divided by their time apart.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    p = np.asarray(position_m, dtype=np.float64)
    if len(p) < 2:
        return np.zeros(len(p))
    # one compiled pass per axis, the same arithmetic as the moving averages and window ends above
    return linear_speed(t_ns, p, int(window_s / 2 * 0.5e9), int(window_s * 0.5e9))


def angular_speed_rad_s(t_ns: IntArray, quat_xyzw: FloatArray, window_s: float) -> FloatArray:
    """Angular speed [rad/s], (N,): rotation angle between the orientations ``window_s`` apart.

    The angle of ``q_a⁻¹ q_b`` is ``2 acos(|q_a · q_b|)`` (invariant to the sign of q).
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if len(q) < 2:
        return np.zeros(len(q))
    lo, hi, span_s = _window_ends(t_ns, window_s)
    dot = np.zeros(len(q))
    for k in range(4):
        column = q[:, k]
        term = column[lo]
        term *= column[hi]
        dot += term
        del term
    del lo, hi
    np.abs(dot, out=dot)
    np.clip(dot, 0.0, 1.0, out=dot)
    out: FloatArray = np.arccos(dot, out=dot)
    out *= 2.0
    out /= span_s
    return out


def noise_speed(t_ns: IntArray, increments: FloatArray, window_s: float) -> float:
    """Speed that measurement noise alone shows through the windowed estimators above.

    ``increments`` are the (N-1, 3) sample-to-sample changes (position differences, or small
    rotation vectors).  Their differences are noise-dominated (like second differences), so
    ``σ = 1.4826 MAD(Δ increments) / √6`` per axis estimates the per-sample noise robustly even
    while the tool moves; the window estimators average ``n = window/2 / dt`` samples at each end.
    """
    if len(increments) < 3:
        return 0.0
    second = np.diff(increments, axis=0)
    sigma = _MAD_TO_SIGMA * np.median(np.abs(second - np.median(second, axis=0)), axis=0) / np.sqrt(6.0)
    dt_s = median_period(t_ns) * 1e-9
    n = max(window_s / 2 / max(dt_s, 1e-9), 1.0)
    return float(np.sqrt(2.0 * np.sum(sigma**2) / n) / window_s)


def _noise_blocks(n: int, block: int = 20_000, count: int = 5) -> list[slice]:
    """Stretches of consecutive samples spread over a run, enough for a robust noise floor.

    Short runs are taken whole; an hour at 1 kHz is sampled in ``count`` blocks instead of forming
    (N, 3) increment arrays of every sample (memory).
    """
    if n <= block * count:
        return [slice(0, n)]
    starts = np.linspace(0, n - block, count).astype(int)
    return [slice(int(s0), int(s0) + block) for s0 in starts]


def rotation_increments(quat_xyzw: FloatArray) -> FloatArray:
    """(N-1, 3) small rotation vectors of ``q_i⁻¹ q_{i+1}`` [rad] (2 × vector part, sign-fixed)."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    a, b = q[:-1], q[1:]
    aw, av = a[:, 3:4], -a[:, :3]
    bw, bv = b[:, 3:4], b[:, :3]
    vec = aw * bv + bw * av + np.cross(av, bv)
    w = aw[:, 0] * bw[:, 0] - np.sum(av * bv, axis=1)
    out: FloatArray = 2.0 * vec * np.where(w < 0, -1.0, 1.0)[:, None]
    return out


def _first_steady(t_ns: IntArray, active: BoolArray, start: int, stop: int, window_ns: int) -> int | None:
    """Index of the first sample in ``[start, stop)`` from which ``active`` stays False for ``window_ns``.

    A run of inactive samples qualifies when the time from its first sample to the next active
    sample (or to the last sample before ``stop``) is at least ``window_ns``; one compiled pass.
    Returns None when no run qualifies.
    """
    return first_quiet(t_ns, active, start, stop, window_ns)


@dataclass(frozen=True, eq=False)
class MotionSignals:
    """Windowed tool speeds on the pose stamps and the thresholds derived from their noise floors.

    ``speed_m_s`` (N,) translational speed, ``angular_speed_rad_s`` (N,) angular speed (zeros
    without orientation; the commanded one's counts too), thresholds in m/s and rad/s.
    """

    speed_m_s: FloatArray
    angular_speed_rad_s: FloatArray
    speed_threshold_m_s: float
    rotation_threshold_rad_s: float


def motion_signals(pose_t_ns: IntArray, position_m: FloatArray, quat_xyzw: FloatArray | None, config: PhaseConfig,
                   *, cmd_t_ns: IntArray | None = None, cmd_quat_xyzw: FloatArray | None = None) -> MotionSignals:
    """The speeds and thresholds :func:`segment_phases` judges motion by (same parameters as it)."""
    t = np.asarray(pose_t_ns, dtype=np.int64)
    position_m = np.asarray(position_m, dtype=np.float64)
    # the speed windows span at least 4 samples, so that 20-70 Hz logs get meaningful speeds
    smoothing_s = max(config.smoothing_s, 4e-9 * median_period(t)) if len(t) > 1 else config.smoothing_s
    speed = linear_speed_m_s(t, position_m, smoothing_s)
    blocks = _noise_blocks(len(t))
    v_noise = noise_speed(t, np.concatenate([np.diff(position_m[b], axis=0) for b in blocks]), smoothing_s)
    v_thr = config.translation_threshold_m_s or max(config.translation_floor_m_s, config.translation_factor * v_noise)
    omega = np.zeros(len(t))
    w_noise = 0.0
    if quat_xyzw is not None:
        omega = angular_speed_rad_s(t, quat_xyzw, smoothing_s)
        w_noise = noise_speed(t, np.concatenate([rotation_increments(quat_xyzw[b]) for b in blocks]), smoothing_s)
        if cmd_t_ns is not None and cmd_quat_xyzw is not None and len(cmd_t_ns) > 1:
            cmd_omega = angular_speed_rad_s(cmd_t_ns, cmd_quat_xyzw, smoothing_s)
            omega = np.maximum(omega, np.interp(t.astype(np.float64), np.asarray(cmd_t_ns, np.float64), cmd_omega))
    w_thr = config.rotation_threshold_rad_s or max(config.rotation_floor_rad_s, config.rotation_factor * w_noise)
    return MotionSignals(speed, omega, float(v_thr), float(w_thr))


def segment_phases(
    pose_t_ns: IntArray,
    position_m: FloatArray,
    quat_xyzw: FloatArray | None,
    contacts: Sequence[ContactInterval],
    config: PhaseConfig,
    *,
    cmd_t_ns: IntArray | None = None,
    cmd_quat_xyzw: FloatArray | None = None,
    origin_ns: int | None = None,
    wrench_t_ns: IntArray | None = None,
    force_n: FloatArray | None = None,
    deformation_m: FloatArray | None = None,
    desired_deformation_m: float | None = None,
    motion: MotionSignals | None = None,
) -> Segmentation:
    """Split a run into phase intervals A-D.

    Parameters
    ----------
    pose_t_ns : (N,) int64
        Measured pose stamps.
    position_m : (N, 3) m
        Measured tool position.
    quat_xyzw : (N, 4) or None
        Measured orientation; None when the log has none (phase C cannot be detected).
    contacts : sequence of ContactInterval
        From :func:`deftrack_cli.contact.detect_contacts` on the wrench stream.
    cmd_t_ns, cmd_quat_xyzw : (M,), (M, 4), optional
        Commanded orientation; its angular speed also counts as rotation activity.
    origin_ns : int, optional
        Time origin of the evidence strings (default: first pose stamp).
    wrench_t_ns, force_n : (M,), (M, 3), optional
        Logged force; when given, a snap (sudden fall of the contact force) also ends phase C.
    deformation_m : (N,), optional
        Estimated deformation along the normal [m] on the pose stamps (NaN where not estimated).
    desired_deformation_m : float, optional
        The control law's desired deformation [m], when the log or the configuration says it: then
        a press only counts as holding (D) once the deformation is near it, not while it rests at the
        small force of the estimation transient (section III).
    motion : MotionSignals, optional
        :func:`motion_signals` of these pose (and commanded orientation) samples, when computed
        beforehand (``estimate`` does it while the observer runs); computed here otherwise.

    Returns
    -------
    Segmentation
        Intervals covering ``[pose_t_ns[0], pose_t_ns[-1]]`` without gaps.
    """
    t = np.asarray(pose_t_ns, dtype=np.int64)
    if len(t) == 0:
        return Segmentation((), ("no pose samples",), 0.0, 0.0)
    origin = int(t[0] if origin_ns is None else origin_ns)
    end_ns = int(t[-1])
    notes: list[str] = []

    def at(ns: int) -> str:
        return f"{(ns - origin) * 1e-9:.3f} s"

    position_m = np.asarray(position_m, dtype=np.float64)
    if motion is None:
        motion = motion_signals(t, position_m, quat_xyzw, config, cmd_t_ns=cmd_t_ns, cmd_quat_xyzw=cmd_quat_xyzw)
    speed, omega, v_thr, w_thr = motion.speed_m_s, motion.angular_speed_rad_s, motion.speed_threshold_m_s, \
        motion.rotation_threshold_rad_s
    has_rotation = quat_xyzw is not None
    if not has_rotation:
        notes.append("the log has no orientation, so phase C (insertion with rotations) cannot be detected; "
                     "only A, B and D are reported")

    off_target = None
    if deformation_m is not None and desired_deformation_m is not None and desired_deformation_m > 0:
        # averaged over the speed window: at the edge of the band the position noise alone would
        # keep restarting the settle window
        # (the mean of the finite samples in the window: moving averages of the zero-filled values and of
        # the finite mask, divided; NaN samples are off target), in one compiled pass
        off_target = off_band(t, np.asarray(deformation_m, dtype=np.float64), int(config.smoothing_s * 0.5e9),
                              desired_deformation_m, config.deformation_band * desired_deformation_m)
    window_ns = int(config.settle_window_s * 1e9)
    if has_rotation:
        contacts = _merge_engagements(contacts, t, position_m, omega, w_thr, window_ns, config, notes, at)
    in_contact = np.zeros(len(t), dtype=bool)
    for c in contacts:  # the stamps are sorted: each contact is a slice
        stop = end_ns + 1 if c.end_ns is None else c.end_ns
        in_contact[sorted_range(t, c.start_ns, stop)] = True
    # what holding (D) must be free of, the same for every contact: computed once, not per contact
    moving = speed > v_thr
    target_text = ""
    if off_target is not None:  # the deformation target says when tracking has settled ...
        moving = off_target | (speed > config.hold_speed_factor * v_thr)  # ... unless the tool slides on
        target_text = (f" within ±{config.deformation_band * 100:.0f} % of the desired "
                       f"{desired_deformation_m * 1e3:.3g} mm")  # type: ignore[operator]
    intervals: list[PhaseInterval] = []

    def add(phase: str, start: int, stop: int, evidence: str) -> None:
        if stop > start:
            intervals.append(PhaseInterval(phase, start, stop, evidence))

    # free-space stretches (A) and contact stretches (B/C/D), in time order
    edges = np.flatnonzero(np.diff(in_contact.astype(np.int8))) + 1
    bounds = np.concatenate([[0], edges, [len(t)]])
    contact_iter = iter(c for c in contacts if (c.end_ns is None or c.end_ns > t[0]) and c.start_ns <= end_ns)
    for k in range(len(bounds) - 1):
        i0, i1 = int(bounds[k]), int(bounds[k + 1])
        s_ns = int(t[i0])
        e_ns = int(t[i1]) if i1 < len(t) else end_ns
        if not in_contact[i0]:
            evidence = ("no contact force above the contact threshold" if k == 0
                        else f"contact lost at {at(s_ns)}: |f| fell below the release threshold")
            add("A", s_ns, e_ns, evidence)
            continue
        contact = next(contact_iter, None)
        contact_evidence = contact.evidence if contact is not None else f"contact from {at(s_ns)}"
        # rotation activity inside this contact
        rot_active = omega[i0:i1] > w_thr if has_rotation else np.zeros(i1 - i0, dtype=bool)
        c_start = _first_rotation(t[i0:i1], omega[i0:i1], rot_active, window_ns, config.min_rotation_rad)
        c_start = None if c_start is None else i0 + c_start
        if c_start is not None:
            c_start_ns = int(t[c_start])
            # the part is constrained once it stops turning and stops sliding in: the translational
            # threshold is relative to the insertion's own speed, since holding (D) may still creep
            w_settle = config.rotation_release_ratio * w_thr  # hysteresis: settling is judged below the onset
            # (on this contact's samples from the rotation on: the rest of the log does not enter)
            t_c, omega_c, speed_c = t[c_start:i1], omega[c_start:i1], speed[c_start:i1]
            turning = omega_c > w_settle
            turn_settled = _first_steady(t_c, turning, 0, len(t_c), window_ns)
            insertion_speed = float(speed_c[:turn_settled if turn_settled is not None else len(t_c)].max())
            v_insert = max(v_thr, config.insertion_speed_fraction * insertion_speed)
            settle = _first_steady(t_c, turning | (speed_c > v_insert), 0, len(t_c), window_ns)
            settle = None if settle is None else c_start + settle
            c_end_ns = int(t[settle]) if settle is not None else e_ns
            d_evidence = (f"angular speed stayed below {w_settle:.3g} rad/s and tool speed below "
                          f"{v_insert * 1e3:.3g} mm/s for {config.settle_window_s:g} s from {at(c_end_ns)} "
                          "(rotations and insertion reached a steady state)")
            snap = None
            if wrench_t_ns is not None and force_n is not None and contact is not None:
                snap = find_snap(wrench_t_ns, force_n, contact, c_start_ns, c_end_ns, config)
            if snap is not None:
                c_end_ns, d_evidence = snap[0], snap[1] + " (the part seated)"
            if settle is None and snap is None:
                # rotating until the contact ends without settling or seating: exploration, not insertion
                notes.append(f"rotations were active from {at(c_start_ns)} until the contact ended at {at(e_ns)} "
                             "without settling or a snap, so that stretch is taken as exploration (B), not insertion")
                add("B", s_ns, e_ns, contact_evidence)
                continue
            add("B", s_ns, c_start_ns, contact_evidence)
            c_evidence = f"angular speed rose above {w_thr:.3g} rad/s at {at(c_start_ns)}"
            if c_start_ns <= s_ns:
                c_evidence = contact_evidence + "; " + c_evidence
            add("C", c_start_ns, c_end_ns, c_evidence)
            add("D", c_end_ns, e_ns, d_evidence)
            continue
        steady = _first_steady(t, moving, i0, i1, window_ns)
        if steady is not None and int(t[steady]) > s_ns:
            add("B", s_ns, int(t[steady]), contact_evidence)
            add("D", int(t[steady]), e_ns,
                (f"the deformation stayed{target_text}" if target_text else
                 f"tool speed stayed below {v_thr * 1e3:.3g} mm/s") + f" for {config.settle_window_s:g} s "
                f"from {at(int(t[steady]))} (tracking steady), no rotation above {w_thr:.3g} rad/s")
        elif steady is not None:
            add("D", s_ns, e_ns, contact_evidence + "; steady from the start")
        else:
            add("B", s_ns, e_ns, contact_evidence)
    merged = _merge_short(intervals, int(config.min_phase_s * 1e9))
    return Segmentation(tuple(merged), tuple(notes), float(w_thr), float(v_thr))


def _merge_engagements(contacts: Sequence[ContactInterval], t_ns: IntArray, position_m: FloatArray, omega: FloatArray,
                       w_thr: float, window_ns: int, config: PhaseConfig, notes: list[str],
                       at: Callable[[int], str]) -> list[ContactInterval]:
    """Join a contact with the next one when the insertion had begun and the tool did not retract.

    Once a part is going into its seat, the force can fall below the release threshold (the peg drops
    into the hole, it is centred in its clearance) while the tool stays where it is: that is still the
    same engagement, not a new approach.  Outside an insertion, losses of contact are kept (palpation).
    """
    out: list[ContactInterval] = []
    for contact in contacts:
        prev = out[-1] if out else None
        if prev is not None and prev.end_ns is not None:
            # the stamps are sorted: the contact and the gap after it are slices (not masks of the whole log)
            engaged = sorted_range(t_ns, prev.start_ns, prev.end_ns)
            gap = sorted_range(t_ns, prev.end_ns, contact.start_ns)
            inserting = engaged.stop - engaged.start > 1 and _first_rotation(
                t_ns[engaged], omega[engaged], omega[engaged] > w_thr, window_ns, config.min_rotation_rad) is not None
            if inserting and gap.stop > gap.start:
                moved_m = float(np.linalg.norm(position_m[gap] - position_m[gap.start], axis=1).max())
                if moved_m < config.retract_distance_m:
                    text = (f"the force fell below the release threshold from {at(prev.end_ns)} to "
                            f"{at(contact.start_ns)} during the insertion while the tool stayed within "
                            f"{moved_m * 1e3:.1f} mm, so the contact is taken as one engagement")
                    notes.append(text)
                    out[-1] = replace(prev, end_ns=contact.end_ns, evidence=prev.evidence)
                    continue
        out.append(contact)
    return out


def _first_rotation(t_ns: IntArray, omega: FloatArray, active: BoolArray, gap_ns: int,
                    min_rotation_rad: float) -> int | None:
    """Start index of the first burst of rotation activity that turns at least ``min_rotation_rad``.

    Active stretches closer than ``gap_ns`` belong to one burst (a turn that briefly slows down);
    a burst's travel is the integral of the angular speed over its active samples.
    """
    if len(t_ns) < 2 or not active.any():
        return None
    change = np.diff(np.concatenate([[0], active.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(change == 1), np.flatnonzero(change == -1)
    dt_s = np.diff(t_ns, append=t_ns[-1]).astype(np.float64) * 1e-9
    cumulative = np.concatenate([[0.0], np.cumsum(np.where(active, omega * dt_s, 0.0))])
    burst_start = 0
    for k in range(len(starts)):
        last = k == len(starts) - 1
        if not last and t_ns[starts[k + 1]] - t_ns[stops[k] - 1] < gap_ns:
            continue  # the next stretch continues this burst
        if cumulative[stops[k]] - cumulative[starts[burst_start]] >= min_rotation_rad:
            return int(starts[burst_start])
        burst_start = k + 1
    return None


def find_snap(wrench_t_ns: IntArray, force_n: FloatArray, contact: ContactInterval, start_ns: int, stop_ns: int,
              config: PhaseConfig) -> tuple[int, str] | None:
    """First snap in ``[start_ns, stop_ns)``: the contact force falls by ``snap_drop_fraction`` of
    its recent peak within ``snap_window_s``, at least 3× faster than it rose from half the peak.
    Returns (time of the peak [ns], evidence) or None.
    """
    from scipy.ndimage import maximum_filter1d

    t = np.asarray(wrench_t_ns, dtype=np.int64)
    sel = (t >= start_ns) & (t < stop_ns)
    if sel.sum() < 5:
        return None
    t = t[sel]
    magnitude = np.linalg.norm(np.asarray(force_n)[sel] - np.asarray(contact.bias_n), axis=1)
    dt_s = median_period(t) * 1e-9
    width = max(round(config.snap_window_s / max(dt_s, 1e-9)), 2)
    # maximum over the previous `width` samples (the filter window ends at each sample)
    recent_max = maximum_filter1d(magnitude, size=width, origin=(width - 1) // 2, mode="nearest")
    drop = recent_max - magnitude
    floor = config.snap_min_force_factor * contact.threshold_n
    hits = np.flatnonzero((recent_max >= floor) & (drop >= config.snap_drop_fraction * recent_max))
    checked_peak = -1
    for k in hits[:10_000]:
        lo = max(0, int(k) - width + 1)
        peak = lo + int(np.argmax(magnitude[lo:k + 1]))
        if peak == checked_peak:
            continue
        checked_peak = peak
        after = magnitude[k:min(len(t), k + width)]
        low_index = int(k) + int(np.argmin(after))
        fall_ns = int(t[low_index] - t[peak])
        # a snap falls much faster than the force built up (an oscillating force falls as it rose)
        below_half = np.flatnonzero(magnitude[:peak] < 0.5 * magnitude[peak])
        rise_ns = int(t[peak] - t[below_half[-1]]) if len(below_half) else int(t[peak] - t[0])
        if rise_ns < 3 * max(fall_ns, 1):
            continue
        # ... and the force stays down for a settling window (an oscillation comes straight back)
        hold = (t > t[low_index]) & (t <= t[low_index] + int(config.settle_window_s * 1e9))
        if hold.any() and magnitude[hold].max() > (1.0 - 0.5 * config.snap_drop_fraction) * magnitude[peak]:
            continue
        return int(t[peak]), (f"the contact force fell from {magnitude[peak]:.3g} N to {magnitude[low_index]:.3g} N "
                              f"within {fall_ns * 1e-6:.0f} ms after building up over {rise_ns * 1e-9:.2f} s (snap)")
    return None


def _merge_short(intervals: list[PhaseInterval], min_ns: int) -> list[PhaseInterval]:
    """Merge intervals shorter than ``min_ns`` into the previous one, then fuse equal neighbours."""
    out: list[PhaseInterval] = []
    for iv in intervals:
        if out and (iv.end_ns - iv.start_ns < min_ns or out[-1].phase == iv.phase):
            prev = out[-1]
            out[-1] = PhaseInterval(prev.phase, prev.start_ns, iv.end_ns, prev.evidence)
        else:
            out.append(iv)
    return out


def label_samples(intervals: Sequence[PhaseInterval], t_ns: IntArray) -> StrArray:
    """Phase label of each stamp, (N,) array of str ("" outside every interval)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    labels = np.full(len(t_ns), "", dtype="<U1")
    for iv, rows in zip(intervals, _interval_rows(t_ns, intervals), strict=True):
        labels[rows] = iv.phase
    return labels


def label_codes(intervals: Sequence[PhaseInterval], t_ns: IntArray) -> Any:
    """:func:`label_samples` as (N,) int8 indices into :data:`PHASE_LABELS` (its length outside every
    interval): the codes of a categorical column, without an array of strings."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    codes = np.full(len(t_ns), len(PHASE_LABELS), dtype=np.int8)
    for iv, rows in zip(intervals, _interval_rows(t_ns, intervals), strict=True):
        codes[rows] = PHASE_LABELS.index(iv.phase)
    return codes


def _interval_rows(t_ns: IntArray, intervals: Sequence[PhaseInterval]) -> Iterator[Any]:
    """The stamps in ``[start_ns, end_ns)`` of each interval (``end_ns`` included for the last one): slices
    of sorted stamps (the usual pose stream), masks otherwise.  Sortedness is checked once: an hour of
    many contacts has hundreds of intervals."""
    ordered = is_sorted(t_ns)
    for k, interval in enumerate(intervals):
        last = k == len(intervals) - 1
        if ordered:
            yield sorted_range(t_ns, interval.start_ns, interval.end_ns, inclusive=last)
        else:
            yield (t_ns >= interval.start_ns) & ((t_ns <= interval.end_ns) if last else (t_ns < interval.end_ns))


def phase_index(labels: StrArray) -> IntArray:
    """Labels "A".."D" -> 0..3 (and -1 for unlabelled)."""
    lookup = {p: i for i, p in enumerate(PHASE_LABELS)}
    out: IntArray = np.array([lookup.get(str(v), -1) for v in labels], dtype=np.int64)
    return out


@dataclass(frozen=True)
class PhaseAgreement:
    """How a segmentation compares with a logged true phase."""

    framewise_agreement: float
    boundary_errors_s: tuple[float, ...]
    matched_boundaries: int
    true_boundaries: int

    @property
    def median_boundary_error_s(self) -> float:
        return float(np.median(self.boundary_errors_s)) if self.boundary_errors_s else float("nan")


def compare_with_truth(predicted: StrArray, truth: StrArray, t_ns: IntArray) -> PhaseAgreement:
    """Frame-wise agreement and boundary errors of predicted vs true labels on the same stamps.

    Each true boundary (label change) is matched to the nearest predicted boundary with the same
    (from, to) pair; an unmatched true boundary counts as an error of the whole run duration.
    """
    predicted = np.asarray(predicted)
    truth = np.asarray(truth)
    t = np.asarray(t_ns, dtype=np.int64)
    agreement = float(np.mean(predicted == truth)) if len(t) else float("nan")

    def boundaries(labels: StrArray) -> list[tuple[str, str, int]]:
        idx = np.flatnonzero(labels[1:] != labels[:-1]) + 1
        return [(str(labels[i - 1]), str(labels[i]), int(t[i])) for i in idx]

    true_b, pred_b = boundaries(truth), boundaries(predicted)
    errors = []
    matched = 0
    duration_s = float(t[-1] - t[0]) * 1e-9 if len(t) else 0.0
    for a, b, ns in true_b:
        candidates = [p for (pa, pb, p) in pred_b if pa == a and pb == b]
        if candidates:
            matched += 1
            errors.append(min(abs(p - ns) for p in candidates) * 1e-9)
        else:
            errors.append(duration_s)
    return PhaseAgreement(agreement, tuple(errors), matched, len(true_b))


STAT_COLUMNS = ("mean_normal_force_n", "peak_normal_force_n", "mean_deformation_m", "mean_stiffness_n_per_m",
                "median_stiffness_n_per_m", "angular_travel_rad")


def phase_statistics(intervals: Sequence[PhaseInterval], t_ns: IntArray, normal_force_n: FloatArray,
                     deformation_m: FloatArray, stiffness_n_per_m: FloatArray,
                     quat_xyzw: FloatArray | None) -> list[dict[str, float]]:
    """Per-interval statistics on the pose timeline.

    Parameters
    ----------
    intervals : the segmentation
    t_ns : (N,) int64 pose stamps
    normal_force_n : (N,) force on the environment along the contact normal [N] (NaN allowed)
    deformation_m : (N,) deformation along the normal [m] (NaN where not estimated)
    stiffness_n_per_m : (N,) estimated stiffness along the normal [N/m] (NaN where not estimated)
    quat_xyzw : (N, 4) measured orientation, or None

    Returns
    -------
    One dict per interval with the keys of :data:`STAT_COLUMNS` (NaN when there is nothing to average).
    Angular travel integrates the windowed angular speed (50 ms window), which keeps the sample
    noise from accumulating the way summed sample-to-sample angles would.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    step_angle = np.zeros(len(t_ns) if quat_xyzw is not None else 0)  # (only read with an orientation)
    if quat_xyzw is not None and len(t_ns) > 1:
        step_angle[1:] = angular_speed_rad_s(t_ns, quat_xyzw, 0.05)[1:] * np.diff(t_ns) * 1e-9

    def mean(values: FloatArray, mask: BoolArray) -> float:
        chosen = values[mask]
        chosen = chosen[np.isfinite(chosen)]
        return float(np.mean(chosen)) if len(chosen) else float("nan")

    def median(values: FloatArray, mask: BoolArray) -> float:
        chosen = values[mask]
        chosen = chosen[np.isfinite(chosen)]
        return float(np.median(chosen)) if len(chosen) else float("nan")

    out = []
    for mask in _interval_rows(t_ns, intervals):
        force = normal_force_n[mask]
        force = force[np.isfinite(force)]
        out.append({
            "mean_normal_force_n": mean(normal_force_n, mask),
            "peak_normal_force_n": float(np.max(force)) if len(force) else float("nan"),
            "mean_deformation_m": mean(deformation_m, mask),
            "mean_stiffness_n_per_m": mean(stiffness_n_per_m, mask),
            # the headline of a phase: a median is not dragged by the filter's (re)start or a step
            "median_stiffness_n_per_m": median(stiffness_n_per_m, mask),
            "angular_travel_rad": float(np.sum(step_angle[mask])) if quat_xyzw is not None else float("nan"),
        })
    return out
