"""Contact detection and environment location (rest position x_e,eq and contact normal).

Used by the observer (where the filter starts, where deformation is measured from) and by the
phase segmentation (phase A ends at contact).  Thresholds come from the run's own free-space
noise floor unless configured, so the same defaults work on logs in any unit once converted.

Sign conventions: the normal points INTO the environment; the deformation along an estimated
axis ``a`` is ``s_a (x_a - x_eq,a)`` with ``s_a = axis_signs[a]``, positive into the environment;
the force acting on the environment is ``force_sign * (F - bias)`` whatever the F/T convention.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numba import njit

from deftrack_cli.config import known_fields
from deftrack_cli.errors import ConfigError, DataError
from deftrack_cli.model import FloatArray, IntArray
from deftrack_cli.timeline import interp_at, sorted_range, window_sums

AXIS_NAMES = ("x", "y", "z")
_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class ContactConfig:
    """Section ``[contact]`` of the configuration.

    Parameters
    ----------
    threshold_n : float
        Contact force threshold [N]; 0 derives it from the free-space noise floor.
    threshold_factor : float
        Auto threshold = factor × noise floor (robust RMS of the force-noise vector).
    min_threshold_n : float
        Lower bound of the auto threshold [N].
    release_ratio : float
        Release (off) threshold as a fraction of the contact (on) threshold: hysteresis.
    debounce_s : float
        A contact must last, and a release must last, this long [s].
    noise_window_s : float
        Length of the first stretch of the log used for the noise floor and force bias [s].
    subtract_bias : bool or "auto"
        Remove the median free-space force (sensor bias) before everything else; ``"auto"`` removes
        only the components that differ from zero by more than 3 standard errors (a tared sensor's
        bias estimate is noise: at 1 N of contact force, 0.01 N of it is 1 % of K̂_e).
    fit_window_s : float
        Stretch of contact after onset used to refine the rest position [s].
    approach_window_s : float
        Motion before onset used to tell the approach direction [s].
    axes : str
        ``"auto"`` (axes where |normal| >= axis_fraction) or letters such as ``"z"``, ``"xyz"``.
    axis_fraction : float
        Minimum |normal component| of an automatically estimated axis.
    static_contact_n : float
        A constant force at the start of the log larger than this [N] is a contact, not a bias.
    refine_passes : int
        Passes of the whole-contact rest-position refinement in ``estimate`` (0 = onset fit only).
    """

    threshold_n: float = 0.0
    threshold_factor: float = 3.0
    min_threshold_n: float = 0.2
    release_ratio: float = 0.5
    debounce_s: float = 0.02
    noise_window_s: float = 0.5
    subtract_bias: bool | str = "auto"
    fit_window_s: float = 1.0
    approach_window_s: float = 0.2
    axes: str = "auto"
    axis_fraction: float = 0.5
    static_contact_n: float = 2.0
    refine_passes: int = 1

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> ContactConfig:
        config = cls(**known_fields(cls, section))
        if config.threshold_n < 0 or config.debounce_s < 0 or not 0 < config.release_ratio <= 1:
            raise ConfigError("[contact] threshold_n and debounce_s must be >= 0 and release_ratio in (0, 1]")
        if config.axes != "auto" and (not config.axes or set(config.axes) - set("xyz")):
            raise ConfigError(f"[contact] axes must be 'auto' or letters among x, y, z, got {config.axes!r}")
        if config.subtract_bias not in (True, False, "auto"):
            raise ConfigError(f"[contact] subtract_bias must be true, false or \"auto\", got {config.subtract_bias!r}")
        return config


@dataclass(frozen=True)
class NoiseFloor:
    """Free-space force statistics of the first stretch of a log."""

    bias_n: tuple[float, float, float]
    noise_floor_n: float
    starts_in_contact: bool
    bias_note: str = ""


@dataclass(frozen=True)
class ContactInterval:
    """One sustained contact; ``end_ns`` is None when it lasts until the end of the data."""

    start_ns: int
    end_ns: int | None
    threshold_n: float
    evidence: str
    release_threshold_n: float = 0.0
    noise_floor_n: float = 0.0
    bias_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bias_note: str = ""


@dataclass(frozen=True, eq=False)
class ContactGeometry:
    """Where the environment is and which axes are estimated.

    Parameters
    ----------
    rest_position_m : (3,) x_e,eq in the base frame [m], refined from the data on estimated axes
    normal : (3,) unit vector pointing into the environment
    axes : estimated base-frame axes (0, 1, 2)
    axis_signs : (3,) +1/-1: deformation along axis a is ``axis_signs[a] * (x_a - x_eq,a)``
    force_sign : +1 if the logged force is the force on the environment, -1 if on the tool
    bias_n : (3,) force bias removed before use [N]
    onset_ns : contact onset (threshold crossing)
    fitted_stiffness_n_per_m : (3,) stiffness of the rest-position fit (NaN where not fitted)
    notes : what was assumed or refined, in words
    fitted_damping_ns_per_m : (3,) damping of the onset / whole-contact fits (NaN where not fitted)
    onset_profiles : per axis, (rest positions [m] (G,) ascending, residual sum of squares [N²] (G,)) of the
        onset fit (:func:`onset_fit`), which the whole-contact refinement adds to its own residual
    """

    rest_position_m: FloatArray
    normal: FloatArray
    axes: tuple[int, ...]
    axis_signs: FloatArray = field(default_factory=lambda: np.ones(3))
    force_sign: float = 1.0
    bias_n: FloatArray = field(default_factory=lambda: np.zeros(3))
    onset_ns: int = 0
    fitted_stiffness_n_per_m: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    notes: tuple[str, ...] = ()
    fitted_damping_ns_per_m: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    onset_profiles: Mapping[int, tuple[FloatArray, FloatArray]] = field(default_factory=dict)

    def deformation_m(self, position_m: FloatArray) -> FloatArray:
        """(N, 3) deformation along each axis, positive into the environment, from (N, 3) positions."""
        out: FloatArray = (np.asarray(position_m) - self.rest_position_m) * self.axis_signs
        return out

    def environment_force_n(self, force_n: FloatArray) -> FloatArray:
        """(N, 3) force on the environment per axis, positive into it, from logged (N, 3) forces."""
        out: FloatArray = (np.asarray(force_n) - self.bias_n) * (self.force_sign * self.axis_signs)
        return out


def noise_floor(t_ns: IntArray, force_n: FloatArray, config: ContactConfig) -> NoiseFloor:
    """Bias and noise floor of the force over the first ``noise_window_s`` of the log.

    Parameters
    ----------
    t_ns : (N,) int64
    force_n : (N, 3) N

    The noise floor is the RMS magnitude of the noise vector, from per-component median absolute
    deviations of sample-to-sample differences (÷√2): robust to a contact starting inside the window
    and to slow force changes (a log that starts in contact, a palpation sinusoid).  When the force
    magnitude in the window is above the resulting threshold the log is taken to start in contact:
    no bias is removed.
    """
    force_n = np.asarray(force_n, dtype=np.float64)
    if len(t_ns) == 0:
        raise DataError("the wrench stream is empty")
    first = sorted_range(t_ns, None, int(t_ns[0]) + int(config.noise_window_s * 1e9), inclusive=True)
    window = np.ascontiguousarray(force_n[first])  # the layout of the mask-gathered copy it replaces (same sums)
    median = np.median(window, axis=0)
    if len(window) >= 3:
        steps = np.diff(window, axis=0)
        sigma = _MAD_TO_SIGMA * np.median(np.abs(steps - np.median(steps, axis=0)), axis=0) / np.sqrt(2.0)
        # a quantised sensor repeats its value most of the time (MAD of the steps 0): use the RMS step
        quantised = sigma <= 0
        sigma[quantised] = np.sqrt(np.mean(steps[:, quantised] ** 2, axis=0) / 2.0)
        spread = float(np.sqrt(np.sum((_MAD_TO_SIGMA * np.median(np.abs(window - median), axis=0)) ** 2)))
    else:
        sigma = np.zeros(3)
        spread = 0.0
    floor = float(np.sqrt(np.sum(sigma**2)))
    magnitude = float(np.linalg.norm(median))
    on = config.threshold_n or max(config.min_threshold_n, config.threshold_factor * floor)
    # A constant offset in free space is sensor bias (or the weight of the tool); the log starts in
    # contact only when that force also varies well beyond the noise (a palpation, a hand pressing)
    # or is too large to be a bias.
    starts_in_contact = magnitude > on and (spread > config.threshold_factor * max(floor, 1e-3)
                                            or magnitude > config.static_contact_n)
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    note = ""
    if starts_in_contact or not config.subtract_bias:
        note = "no force bias removed (" + ("the log starts in contact" if starts_in_contact
                                            else "subtract_bias = false") + ")"
    else:
        keep = np.ones(3, dtype=np.bool_)
        # standard error of a median of n samples: 1.2533 sigma / sqrt(n)
        std_err = 1.2533 * sigma / np.sqrt(max(len(window), 1))
        if config.subtract_bias == "auto":
            keep = np.abs(median) > 3.0 * std_err
        bias = (float(median[0]) if keep[0] else 0.0, float(median[1]) if keep[1] else 0.0,
                float(median[2]) if keep[2] else 0.0)
        parts = ", ".join(f"{axis} {m:+.3f} ± {e:.3f} N" + ("" if k else " (not significant, kept 0)")
                          for axis, m, e, k in zip("xyz", median, std_err, keep, strict=True))
        note = f"free-space force bias over the first {config.noise_window_s:g} s: {parts}"
    return NoiseFloor(bias, max(floor, 1e-6), bool(starts_in_contact), note)


def detect_contacts(t_ns: IntArray, force_n: FloatArray, config: ContactConfig, *,
                    threshold_n: float | None = None, origin_ns: int | None = None) -> tuple[ContactInterval, ...]:
    """All sustained contacts, with hysteresis and debounce.

    Parameters
    ----------
    t_ns : (N,) int64, strictly increasing
    force_n : (N, 3) logged force [N] (either sign convention)
    config : ContactConfig
    threshold_n : contact threshold [N] overriding the configured / automatic one
    origin_ns : time origin of the evidence strings (default: first stamp)

    Returns
    -------
    tuple of ContactInterval, in time order (empty when the force never rises above threshold).
    A contact starts where |f - bias| rises above the on threshold and stays above the off
    threshold for ``debounce_s``; it ends where |f| falls below the off threshold and does not
    rise above the on threshold again within ``debounce_s``, its mean over that time also below
    the off threshold.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    force_n = np.asarray(force_n, dtype=np.float64).reshape(len(t_ns), 3)
    if len(t_ns) == 0:
        return ()
    origin = int(t_ns[0] if origin_ns is None else origin_ns)
    floor = noise_floor(t_ns, force_n, config)
    explicit = threshold_n if threshold_n is not None else (config.threshold_n or None)
    if explicit is not None:
        on = float(explicit)
        how = "configured"
    else:
        on = max(config.min_threshold_n, config.threshold_factor * floor.noise_floor_n)
        how = f"noise floor {floor.noise_floor_n:.3g} N × {config.threshold_factor:g}"
        if on == config.min_threshold_n:
            how += f", raised to the {config.min_threshold_n:g} N minimum"
    off = config.release_ratio * on
    # |f - bias| against both thresholds (2 above on, 0 below off, 1 between) and its running sum, in
    # one compiled pass: the numpy form made ~8 temporaries of an hour's samples
    level = np.empty(len(t_ns), dtype=np.int8)
    cumulative = np.empty(len(t_ns) + 1)
    _contact_levels(force_n, np.asarray(floor.bias_n, dtype=np.float64), float(on), float(off), level, cumulative)
    change = np.flatnonzero(np.diff(level)) + 1
    seg_start = np.concatenate([[0], change])
    seg_level = level[seg_start]
    del level
    debounce = int(config.debounce_s * 1e9)
    end_t = int(t_ns[-1])

    def next_seg(i: int, want: int) -> int:
        for j in range(i, len(seg_start)):
            if seg_level[j] == want:
                return j
        return -1

    intervals: list[ContactInterval] = []
    seg = 0
    bias = floor.bias_n
    while seg < len(seg_start):
        up = next_seg(seg, 2)
        if up < 0:
            break
        t_up = int(t_ns[seg_start[up]])
        drop = next_seg(up + 1, 0)
        t_drop = int(t_ns[seg_start[drop]]) if drop >= 0 else end_t
        if t_drop - t_up < debounce and drop >= 0:
            seg = drop
            continue
        if drop < 0 and t_drop - t_up < debounce:
            break  # too short at the very end of the log
        # in contact from t_up; find the release
        search = drop
        end_ns: int | None = None
        release_text = ""
        while search >= 0:
            first = int(seg_start[search])
            t_d = int(t_ns[first])
            back = next_seg(search + 1, 2)
            t_back = int(t_ns[seg_start[back]]) if back >= 0 else end_t
            if back >= 0 and t_back - t_d < debounce:
                search = next_seg(back + 1, 0)
                continue
            if t_d + debounce > end_t:
                break  # the log ends before the release is confirmed: still in contact
            # a light contact hovering near the release threshold dips below it with every noise
            # sample: the release needs |f| below it on average over the debounce window as well
            last = int(np.searchsorted(t_ns, t_d + debounce, side="right"))
            mean_after = (cumulative[last] - cumulative[first]) / max(last - first, 1)
            if mean_after >= off:
                search = next_seg(search + 1, 0)
                continue
            end_ns = t_d
            release_text = (f"; |f| fell below {off:.3g} N at {(t_d - origin) * 1e-9:.3f} s, averaged "
                            f"{mean_after:.3g} N over the next {debounce * 1e-6:.0f} ms and stayed below "
                            f"{on:.3g} N for {(t_back - t_d) * 1e-6:.0f} ms")
            break
        stay_ns = (t_drop if drop >= 0 else end_t) - t_up
        lead = "the log starts in contact: " if (floor.starts_in_contact and not intervals
                                                  and seg_start[up] == 0) else ""
        evidence = (f"{lead}|f| rose above {on:.3g} N ({how}) at {(t_up - origin) * 1e-9:.3f} s and stayed "
                    f"{stay_ns * 1e-6:.0f} ms above {off:.3g} N{release_text}")
        intervals.append(ContactInterval(t_up, end_ns, on, evidence, off, floor.noise_floor_n, bias, floor.bias_note))
        if end_ns is None or search < 0:
            break
        seg = search
    return tuple(intervals)


@njit(cache=True, nogil=True)
def _contact_levels(force: Any, bias: Any, on: float, off: float, level: Any,
                    cumulative: Any) -> None:  # pragma: no cover - compiled
    """level[i] = 2 / 1 / 0 for |f_i - bias| above ``on`` / between / below ``off``; cumulative: [0, cumsum |f - bias|].

    |f - bias| as np.linalg.norm(axis=1) computes it: sqrt((dx² + dy²) + dz²).
    """
    acc = 0.0
    cumulative[0] = 0.0
    for i in range(force.shape[0]):
        dx = force[i, 0] - bias[0]
        dy = force[i, 1] - bias[1]
        dz = force[i, 2] - bias[2]
        magnitude = np.sqrt(dx * dx + dy * dy + dz * dz)
        if magnitude > on:
            level[i] = 2
        elif magnitude < off:
            level[i] = 0
        else:
            level[i] = 1
        acc += magnitude
        cumulative[i + 1] = acc


def warm_up_contact() -> None:
    """Load :func:`_contact_levels` from numba's cache (analysis.warm_up), on a view like a wrench stream's."""
    wrench = np.zeros((4, 6))
    wrench.setflags(write=False)  # as a Stream's values
    _contact_levels(wrench[:, :3], np.zeros(3), 1.0, 0.5, np.empty(4, dtype=np.int8), np.empty(5))


def parse_normal(text: str) -> FloatArray:
    """``x``, ``-z``, ``+y`` or ``0,0,-1`` -> unit (3,) vector; one sentence on bad input."""
    text = text.strip().lower()
    sign = -1.0 if text.startswith("-") else 1.0
    letter = text.lstrip("+-")
    if letter in AXIS_NAMES:
        axis_vec: FloatArray = np.zeros(3)
        axis_vec[AXIS_NAMES.index(letter)] = sign
        return axis_vec
    try:
        vec = np.array([float(v) for v in text.split(",")])
    except ValueError:
        vec = np.zeros(0)
    if vec.shape != (3,) or not np.isfinite(vec).all() or np.linalg.norm(vec) < 1e-9:
        raise ConfigError(f"--normal must be x, y, z, -x, -y, -z or three numbers like 0,0,-1; got {text!r}")
    out: FloatArray = vec / np.linalg.norm(vec)
    return out


def locate_environment(pose_t_ns: IntArray, position_m: FloatArray, wrench_t_ns: IntArray, force_n: FloatArray,
                       interval: ContactInterval, config: ContactConfig, *,
                       normal: FloatArray | None = None) -> ContactGeometry:
    """Contact normal, estimated axes and refined rest position at the start of ``interval``.

    Parameters
    ----------
    pose_t_ns, position_m : (N,) int64, (N, 3) m — measured tool position
    wrench_t_ns, force_n : (M,) int64, (M, 3) N — logged force (either sign convention)
    interval : the contact to locate
    normal : (3,) override of the normal direction (into the environment)

    The normal is the direction of the mean contact force, its sign taken from the approach
    motion (the tool moves into the environment).  The rest position along each estimated axis
    is refined by least squares on the integrated Kelvin-Voigt relation (6),
    ``∫f dt = K ∫(x - x_eq) dt + D (x - x_0)``, over ``fit_window_s`` after onset: integrating
    avoids differentiating a noisy position while keeping the damping force of the approach.
    """
    notes: list[str] = [interval.bias_note] if interval.bias_note else []
    pose_t_ns = np.asarray(pose_t_ns, dtype=np.int64)
    position_m = np.asarray(position_m, dtype=np.float64)
    bias = np.asarray(interval.bias_n, dtype=np.float64)
    force_n = np.asarray(force_n, dtype=np.float64)
    start = interval.start_ns
    stop = start + int(config.fit_window_s * 1e9)
    if interval.end_ns is not None:
        stop = min(stop, interval.end_ns)
    # the stamps are sorted: the fit window is a slice, and the bias is removed from its rows only
    # (the whole (M, 3) difference of an hour at 1 kHz is 86 MB, of which the fits read ~1 s)
    in_fit = sorted_range(wrench_t_ns, start, stop, inclusive=True)
    if in_fit.stop - in_fit.start < 3:
        in_fit = sorted_range(wrench_t_ns, start, None)
    force = force_n[in_fit] - bias  # (fit rows, 3), contiguous as the masked copy was
    mean_force = force.mean(axis=0) if len(force) else force_n[-1] - bias
    if np.linalg.norm(mean_force) < 1e-12:
        raise DataError("the contact force has no direction (all zero); pass --normal")
    direction = mean_force / np.linalg.norm(mean_force)

    def position_at(t: int) -> FloatArray:
        return np.array([interp_at(float(t), pose_t_ns, position_m[:, a]) for a in range(3)])

    p_on = position_at(start)
    motion = p_on - position_at(start - int(config.approach_window_s * 1e9))
    if normal is not None:
        n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
        notes.append("normal from --normal")
    elif np.linalg.norm(motion) > 2e-4:
        n = direction if float(direction @ motion) > 0 else -direction
        notes.append("normal from the contact force direction, signed by the approach motion")
    else:
        n = -direction
        notes.append("no approach motion before contact: normal assumed opposite to the logged force "
                     "(force measured on the tool, ROS convention); pass --normal if wrong")
    force_sign = 1.0 if float(direction @ n) > 0 else -1.0
    notes.append("logged force is the force on the " + ("environment" if force_sign > 0 else "tool")
                 + " (sign convention detected)")
    if config.axes == "auto":
        axes = tuple(a for a in range(3) if abs(n[a]) >= config.axis_fraction)
        if not axes:
            axes = (int(np.argmax(np.abs(n))),)
    else:
        axes = tuple(sorted({AXIS_NAMES.index(c) for c in config.axes}))
    signs = np.ones(3)
    env_force = force_sign * mean_force
    for a in range(3):
        if abs(n[a]) >= 0.05:
            signs[a] = np.sign(n[a])
        elif abs(env_force[a]) > 0:
            signs[a] = np.sign(env_force[a])
    rest = p_on.copy()
    fitted = np.full(3, np.nan)
    fitted_damping = np.full(3, np.nan)
    profiles: dict[int, tuple[FloatArray, FloatArray]] = {}
    ft = wrench_t_ns[in_fit]
    # the onset fit reads the force from _ONSET_BEFORE_S before to _ONSET_AFTER_S after the onset only
    around = sorted_range(wrench_t_ns, start - int(_ONSET_BEFORE_S * 1e9), start + int(_ONSET_AFTER_S * 1e9),
                          inclusive=True)
    for a in axes:
        result = _fit_rest(pose_t_ns, position_m[:, a], ft, force[:, a], signs[a], force_sign, p_on[a])
        hinge = onset_fit(pose_t_ns, position_m[:, a], wrench_t_ns[around],
                          force_sign * signs[a] * (force_n[around, a] - bias[a]), signs[a],
                          start, p_on[a] if result is None else result[0])
        if hinge is not None:
            rest[a], fitted[a], fitted_damping[a] = hinge.rest_m, hinge.stiffness_n_per_m, hinge.damping_ns_per_m
            profiles[a] = (hinge.rest_grid_m, hinge.rss_n2)
            notes.append(f"axis {AXIS_NAMES[a]}: rest position {(rest[a] - p_on[a]) * 1e3:+.3f} mm from the onset "
                         f"position, where the force of eq. (6) starts (fit K = {fitted[a]:.0f} N/m, "
                         f"D = {fitted_damping[a]:.1f} N·s/m)")
            continue
        if result is None:
            notes.append(f"axis {AXIS_NAMES[a]}: rest position could not be fitted (too little motion in the "
                         f"first {config.fit_window_s:g} s of contact); the position at onset is used")
            continue
        rest[a], fitted[a] = result
        notes.append(f"axis {AXIS_NAMES[a]}: rest position refined by {(rest[a] - p_on[a]) * 1e3:+.3f} mm from "
                     f"the onset position (fit K = {fitted[a]:.0f} N/m)")
    return ContactGeometry(rest, n, axes, signs, force_sign, bias, start, fitted, tuple(notes), fitted_damping,
                           profiles)


def _savgol2(y: FloatArray, window: int, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Savitzky-Golay (quadratic, odd ``window``) value and first derivative of uniformly sampled ``y``.

    The closed-form coefficients of a centred quadratic least-squares fit (Savitzky & Golay 1964),
    applied by convolution; the ``window // 2`` samples at each end are NaN.  Written out rather
    than taken from scipy.signal, whose import alone costs 1-3 s of every ``estimate``.
    """
    m = window // 2
    i = np.arange(-m, m + 1, dtype=np.float64)
    smooth = (3.0 * (3 * m * m + 3 * m - 1) - 15.0 * i * i) / ((2 * m + 1) * (4 * m * m + 4 * m - 3))
    slope = 3.0 * i / (m * (m + 1) * (2 * m + 1) * dt_s)
    value = np.convolve(y, smooth[::-1], mode="same")
    rate = np.convolve(y, slope[::-1], mode="same")
    value[:m] = value[len(y) - m:] = np.nan
    rate[:m] = rate[len(y) - m:] = np.nan
    return value, rate


@dataclass(frozen=True, eq=False)
class OnsetFit:
    """Result of :func:`onset_fit` along one axis: x_eq [m], K [N/m], D [N·s/m], and the residual sum of
    squares ``rss_n2`` [N²] (G,) at each trial rest position ``rest_grid_m`` [m] (G,, ascending)."""

    rest_m: float
    stiffness_n_per_m: float
    damping_ns_per_m: float
    rest_grid_m: FloatArray
    rss_n2: FloatArray


_ONSET_BEFORE_S = 0.15   # free-space stretch before the threshold crossing used by the onset fit
_ONSET_AFTER_S = 0.6     # contact stretch after it
_ONSET_SPAN_M = 1e-3     # rest positions tried: ± this around the first guess ...
_ONSET_STEP_M = 2e-6     # ... on this grid
_ONSET_SMOOTH_S = 0.021  # Savitzky-Golay window of the position and velocity


def onset_fit(pose_t_ns: IntArray, x_m: FloatArray, wrench_t_ns: IntArray, f_env_n: FloatArray, sign: float,
              onset_ns: int, guess_m: float) -> OnsetFit | None:
    """Rest position where the environment force of eq. (6) starts, from the approach through it.

    Fits ``f = c + [y > y_eq] (K (y - y_eq) + D ẏ)`` (eq. 6 switched on at the surface; ``c``: a
    residual force bias) to the force samples from ``_ONSET_BEFORE_S`` before to ``_ONSET_AFTER_S``
    after the threshold crossing, with ``y`` the position along the axis (positive into the
    environment) and ``ẏ`` its velocity, both from a Savitzky-Golay fit to the pose samples.  The
    free-space samples pin the force at zero and the damping term makes it jump at the surface, so
    the kink is located far better than by the threshold crossing (which lags by f_threshold/K_e
    plus the damping force of the approach).  For each trial ``y_eq`` on a grid the rest is linear
    least squares.

    Parameters
    ----------
    pose_t_ns : (N,) int64; x_m : (N,) measured position along the axis [m]
    wrench_t_ns : (M,) int64; f_env_n : (M,) force on the environment along the axis [N]
    sign : +1/-1, deformation = sign (x - x_eq)
    onset_ns : threshold crossing; guess_m : first estimate of x_eq [m]

    Returns the fit, or None when the data cannot locate the kink (no free-space stretch before the
    onset, no approach motion, too few samples, the best rest position on the edge of the grid).
    """
    before, after = int(_ONSET_BEFORE_S * 1e9), int(_ONSET_AFTER_S * 1e9)
    p_sel = sorted_range(pose_t_ns, onset_ns - before - 50_000_000, onset_ns + after + 50_000_000, inclusive=True)
    w_sel = sorted_range(wrench_t_ns, onset_ns - before, onset_ns + after, inclusive=True)
    if p_sel.stop - p_sel.start < 40 or w_sel.stop - w_sel.start < 30 or pose_t_ns[p_sel][0] > onset_ns - before // 2:
        return None
    tp = (pose_t_ns[p_sel] - onset_ns).astype(np.float64) * 1e-9
    dt = float(np.median(np.diff(tp)))
    if not dt > 0:
        return None
    window = max(5, round(_ONSET_SMOOTH_S / dt) | 1)
    if window >= len(tp):
        return None
    y_pose = sign * (x_m[p_sel] - guess_m)
    tw = (wrench_t_ns[w_sel] - onset_ns).astype(np.float64) * 1e-9
    y_smooth, v_smooth = _savgol2(y_pose, window, dt)
    y = np.interp(tw, tp, y_smooth)
    v = np.interp(tw, tp, v_smooth)
    f = f_env_n[w_sel]
    if not (np.isfinite(y).all() and np.isfinite(v).all() and np.isfinite(f).all()):
        return None
    grid = np.arange(-_ONSET_SPAN_M, _ONSET_SPAN_M + 0.5 * _ONSET_STEP_M, _ONSET_STEP_M)
    # the samples in contact for a trial y_eq are those with y > y_eq: a suffix of the samples sorted
    # by y, so every sum of the normal equations comes from suffix sums (no (grid, samples) arrays)
    order = np.argsort(y, kind="stable")
    ys, vs, fs = y[order], v[order], f[order]

    def suffix(x: FloatArray) -> FloatArray:
        out: FloatArray = np.concatenate([np.cumsum(x[::-1])[::-1], [0.0]])
        return out

    first_on = np.searchsorted(ys, grid, side="right")       # index of the first sample with y > y_eq
    n_on = (len(ys) - first_on).astype(np.float64)
    s_y, s_yy, s_v, s_yv, s_vv = (suffix(ys)[first_on], suffix(ys * ys)[first_on], suffix(vs)[first_on],
                                  suffix(ys * vs)[first_on], suffix(vs * vs)[first_on])
    s_yf, s_vf = suffix(ys * fs)[first_on], suffix(vs * fs)[first_on]
    su = s_y - grid * n_on                                      # Σ u, u = (y - y_eq) in contact, else 0
    suu = s_yy - 2.0 * grid * s_y + grid * grid * n_on
    sw, suw, sww = s_v, s_yv - grid * s_v, s_vv                 # w = ẏ in contact, else 0
    n = float(len(f))
    normal = np.stack([np.stack([np.full_like(su, n), su, sw], -1), np.stack([su, suu, suw], -1),
                       np.stack([sw, suw, sww], -1)], -2)   # (G, 3, 3)
    rhs = np.stack([np.full_like(su, f.sum()), s_yf - grid * suffix(fs)[first_on], s_vf], -1)
    ridge = 1e-12 * np.trace(normal, axis1=1, axis2=2)[:, None, None] * np.eye(3)
    coef = np.linalg.solve(normal + ridge, rhs[..., None])[..., 0]
    rss = float(f @ f) - np.einsum("gi,gi->g", coef, rhs)
    best = int(np.argmin(rss))
    if best in (0, len(grid) - 1) or not coef[best, 1] > 0 or not np.isfinite(rss[best]):
        return None
    # free space before the kink and contact after it must both be in the data
    if not (n_on[best] > 0 and len(ys) - n_on[best] >= 10):
        return None
    positions, rss = guess_m + sign * grid, np.maximum(rss, 0.0)
    if sign < 0:  # ascending positions, as np.interp wants them
        positions, rss = positions[::-1], rss[::-1]
    return OnsetFit(guess_m + sign * float(grid[best]), float(coef[best, 1]), float(coef[best, 2]), positions, rss)


def _window_means(pose_t_ns: IntArray, x_m: FloatArray, ft_ns: IntArray, f_n: FloatArray,
                  window_s: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Means over consecutive windows of the force and position, and the window's velocity.

    Returns window centre times [ns, float], mean force [N], mean position [m] and velocity
    (from window end points, each averaged over ±2 pose samples) [m/s]; windows with fewer than
    3 force samples are dropped.
    """
    t_s = (ft_ns - ft_ns[0]).astype(np.float64) * 1e-9
    edges = np.arange(0.0, t_s[-1] + 1e-12, window_s)
    # only the pose samples around the force stamps and window ends are read (by np.interp and the
    # search below): converting those, not the whole pose stream, gives the same numbers
    span = _covering(pose_t_ns, float(ft_ns[0]), float(ft_ns[-1]) + window_s * 1e9)
    pt = pose_t_ns[span].astype(np.float64)
    y = np.interp(ft_ns.astype(np.float64), pt, x_m[span])
    # per window: counts and sums of the force and position in sample order (np.bincount's), one pass
    counts, f_sum, y_sum = window_sums(edges, t_s, f_n, y)
    full = np.flatnonzero(counts >= 3)
    f_mean = f_sum[full] / counts[full]
    y_mean = y_sum[full] / counts[full]
    ends = np.stack([edges[full], edges[full] + window_s]) * 1e9 + float(ft_ns[0])
    idx = np.clip(np.searchsorted(pt, ends) + span.start, 2, len(pose_t_ns) - 3)
    pos_end = np.mean([x_m[idx + k] for k in range(-2, 3)], axis=0)
    vel = (pos_end[1] - pos_end[0]) / window_s
    centre = (edges[full] + 0.5 * window_s) * 1e9 + float(ft_ns[0])
    return centre, f_mean, y_mean, vel


def _covering(t_ns: IntArray, first: float, last: float) -> slice:
    """Rows of sorted ``t_ns`` whose float64 values np.interp / np.searchsorted read for keys in
    ``[first, last]`` (float64 ns): a margin of samples on each side, or the stream's end."""
    lo = int(np.searchsorted(t_ns, math.floor(first), side="left")) - 3
    hi = int(np.searchsorted(t_ns, math.ceil(last), side="right")) + 3
    return slice(max(lo, 0), min(hi, len(t_ns)))


def _fit_rest(pose_t_ns: IntArray, x_m: FloatArray, ft_ns: IntArray, f_axis_n: FloatArray, sign: float,
              force_sign: float, x_on: float, window_s: float = 0.05) -> tuple[float, float] | None:
    """Least-squares rest position along one axis; returns (x_eq [m], K [N/m]) or None.

    Fits window means of (6), ``f̄ = K (ȳ - y_eq) + D (y_end - y_start)/T``, over consecutive
    windows of ``window_s``: averaging inside a window keeps the regressors' noise small and the
    velocity comes from the window's end points (no differentiation of single noisy samples).
    """
    if len(ft_ns) < 20:
        return None
    window_s = max(window_s, 4e-9 * float(np.median(np.diff(ft_ns))))  # at least ~4 force samples a window
    _, f_mean, x_mean, vel = _window_means(pose_t_ns, x_m, ft_ns, sign * force_sign * f_axis_n, window_s)
    if len(f_mean) < 6:
        return None
    y_mean = sign * (x_mean - x_on)
    design = np.column_stack([y_mean, np.ones_like(y_mean), sign * vel])
    scale = np.abs(design).max(axis=0)
    scale[scale == 0] = 1.0
    coef, _, rank, sv = np.linalg.lstsq(design / scale, f_mean, rcond=None)
    if rank < 3 or sv[-1] / sv[0] < 1e-6:
        return None
    coef = coef / scale
    k = float(coef[0])
    if not np.isfinite(k) or k <= 0 or float(np.ptp(y_mean)) < 1e-5:
        return None
    y_eq = -float(coef[1]) / k
    return x_on + sign * y_eq, k


def refine_rest_position(geometry: ContactGeometry, pose_t_ns: IntArray, position_m: FloatArray,
                         wrench_t_ns: IntArray, force_n: FloatArray, stiffness_t_ns: IntArray,
                         stiffness_n_per_m: FloatArray, *, window_s: float = 0.05, chunk_s: float = 1.0,
                         max_change: float = 0.05, search_m: float = 1e-3) -> ContactGeometry:
    """Refine the rest position over the whole contact, given a first stiffness estimate.

    The contact is cut into chunks of ``chunk_s`` in which the first-pass K̂_e varies by less
    than ``max_change`` (steps and ramps are left out).  Each chunk has its own stiffness, all share
    the rest position and the damping: ``f̄ = K_c (ȳ - y_eq) + D v`` on window means (eq. 6); a
    damping that changes during the contact biases it (per-chunk damping was tried: too noisy).
    For a trial ``y_eq`` the chunk stiffnesses and D follow by linear least squares; the onset fit's
    residual profile (``geometry.onset_profiles``, :func:`onset_fit`) is added, both in per-sample
    units, and ``y_eq`` is the minimiser of the sum on a 5 µm then a 0.25 µm grid within
    ±``search_m`` of the current value (the profile has local minima).  Stiff chunks carry the most
    information (the force noise is worth σ_f/K_e of position).  The onset fit's damping, seen at the
    approach speed, is kept; this fit's D only fills in where the onset fit gave none.

    Parameters
    ----------
    geometry : the located environment (onset fit)
    pose_t_ns, position_m : (N,), (N, 3); wrench_t_ns, force_n : (M,), (M, 3) — logged streams
    stiffness_t_ns, stiffness_n_per_m : (L,), (L, 3) first-pass estimates (NaN outside contact)
    """
    rest = geometry.rest_position_m.copy()
    damping = geometry.fitted_damping_ns_per_m.copy()
    notes = list(geometry.notes)
    env_scale = geometry.force_sign * geometry.axis_signs  # ContactGeometry.environment_force_n, per axis
    for a in geometry.axes:
        k_hat = stiffness_n_per_m[:, a]
        valid = np.flatnonzero(np.isfinite(k_hat))
        if len(valid) < 10:
            continue
        # the stamps are sorted: the contact is a slice of the wrench stream
        sel = sorted_range(wrench_t_ns, int(stiffness_t_ns[valid[0]]), int(stiffness_t_ns[valid[-1]]), inclusive=True)
        if sel.stop - sel.start < 50:
            continue
        gap_ns = float(np.median(np.diff(wrench_t_ns[sel])))  # once: a partition of an hour of steps
        win_s = max(window_s, 4e-9 * gap_ns)
        env_force = (force_n[sel, a] - geometry.bias_n[a]) * env_scale[a]
        centre, f_mean, x_mean, vel = _window_means(pose_t_ns, position_m[:, a], wrench_t_ns[sel], env_force, win_s)
        del env_force
        if len(centre) < 12:
            notes.append(f"axis {AXIS_NAMES[a]}: too little contact data to refine the rest position further")
            continue
        k_at = np.interp(centre, stiffness_t_ns[valid].astype(np.float64), k_hat[valid])
        chunk = ((centre - centre[0]) * 1e-9 // chunk_s).astype(np.int64)
        n_chunks = int(chunk.max()) + 1
        k_min = np.full(n_chunks, np.inf)
        k_max = np.zeros(n_chunks)
        np.minimum.at(k_min, chunk, k_at)
        np.maximum.at(k_max, chunk, k_at)
        counts = np.bincount(chunk, minlength=n_chunks)
        good = (counts >= 4) & (k_max - k_min <= max_change * k_max)
        keep = good[chunk]
        if keep.sum() < 12 or good.sum() < 2:
            notes.append(f"axis {AXIS_NAMES[a]}: too few steady stretches to refine the rest position further")
            continue
        c_idx = np.unique(chunk[keep], return_inverse=True)[1]
        f_k, v_k = f_mean[keep], geometry.axis_signs[a] * vel[keep]
        y_k = geometry.axis_signs[a] * (x_mean[keep] - rest[a])

        # per-chunk sums, once: each trial y_eq below then costs O(chunks), not O(windows) (an hour
        # at 1 kHz has ~70 k windows and the search tries ~440 values)
        sums: dict[str, FloatArray] = {name: np.bincount(c_idx, w).astype(np.float64) for name, w in (
            ("n", None), ("y", y_k), ("f", f_k), ("v", v_k), ("yy", y_k * y_k), ("yf", y_k * f_k),
            ("yv", y_k * v_k), ("ff", f_k * f_k), ("fv", f_k * v_k), ("vv", v_k * v_k))}

        def fit(y_eq: float, s: dict[str, FloatArray] = sums) -> tuple[float, float]:
            # stiffness per chunk, damping shared: project the chunk regressors out (Frisch-Waugh), with
            # u = y - y_eq the chunk sums of u², u f, u v and of the residual products follow from s
            uu_sum = s["yy"] - 2.0 * y_eq * s["y"] + y_eq * y_eq * s["n"]
            uf = s["yf"] - y_eq * s["f"]
            uv = s["yv"] - y_eq * s["v"]
            uu = np.where(uu_sum > 0, uu_sum, 1e-30)
            beta, gamma = uf / uu, uv / uu  # per-chunk slopes of f and v on u
            ff = float(np.sum(s["ff"] - 2.0 * beta * uf + beta * beta * uu_sum))
            fv = float(np.sum(s["fv"] - gamma * uf - beta * uv + beta * gamma * uu_sum))
            vv = float(np.sum(s["vv"] - 2.0 * gamma * uv + gamma * gamma * uu_sum))
            damping = fv / vv if vv > 0 else 0.0
            return ff - 2.0 * damping * fv + damping * damping * vv, damping

        per_window = win_s / (1e-9 * gap_ns)  # force samples a window
        profile = geometry.onset_profiles.get(a)

        def objective(y_eq: float, a: int = a, per_window: float = per_window,
                      profile: tuple[FloatArray, FloatArray] | None = profile) -> float:
            # both residuals in per-sample units: window means carry 1/per_window of a sample's variance
            total = per_window * fit(y_eq)[0]
            if profile is not None:
                total += float(np.interp(rest[a] + geometry.axis_signs[a] * y_eq, profile[0], profile[1]))
            return total

        # the onset profile has local minima: the best point of a 5 um grid, then of a 0.25 um one around it
        coarse = np.arange(-search_m, search_m + 1e-9, 5e-6)
        start = float(coarse[int(np.argmin([objective(float(y)) for y in coarse]))])
        fine = np.clip(start + np.arange(-5e-6, 5e-6 + 1e-12, 2.5e-7), -search_m, search_m)
        y_eq = float(fine[int(np.argmin([objective(float(y)) for y in fine]))])
        if abs(y_eq) >= 0.999 * search_m:
            notes.append(f"axis {AXIS_NAMES[a]}: the whole-contact rest-position fit did not converge; kept the "
                         "onset fit")
            continue
        rest[a] = rest[a] + geometry.axis_signs[a] * y_eq
        damping_fit = fit(y_eq)[1]
        # the onset fit sees the approach speed (a damping force ~10x that of the small motions in
        # contact): its D is kept when there is one
        if damping_fit > 0 and not np.isfinite(damping[a]):
            damping[a] = damping_fit
        shift_um = y_eq * 1e6 * geometry.axis_signs[a]
        notes.append(f"axis {AXIS_NAMES[a]}: rest position refined by a further {shift_um:+.1f} um over "
                     f"{int(good.sum())} steady stretches of the contact (D = {damping[a]:.1f} N·s/m)")
    return replace(geometry, rest_position_m=rest, fitted_damping_ns_per_m=damping, notes=tuple(notes))


def interval_windows(intervals: Sequence[ContactInterval]) -> list[tuple[int, int | None]]:
    """(start_ns, end_ns) pairs of contact intervals, for :func:`deftrack_cli.observer.run_observer`."""
    return [(c.start_ns, c.end_ns) for c in intervals]


def saturation_mask(force_n: FloatArray, *, min_run: int = 5, extreme_fraction: float = 0.5,
                    rel_tol: float = 1e-9, noise_band: float = 0.0) -> Any:
    """Samples where a force component sits on a saturation plateau (clipped sensor).

    A plateau is a run of at least ``min_run`` consecutive samples whose value is (to ``rel_tol``
    of the component's range) equal to that component's maximum or minimum over the log, on a side
    whose magnitude is at least ``extreme_fraction`` of the component's peak magnitude, so that a
    quantised sensor repeating a small value at rest is not taken for clipping, and that holds
    less than half of the samples (otherwise it is the channel's usual value).  Such samples carry
    no information about the force beyond "at least this much" and are excluded from estimation.
    Once a plateau is found, every sample on that limit is flagged (short touches too), and those
    within ``noise_band`` noise sigmas (from the sample-to-sample differences) of it (0: none; a
    wider band was tried and made the estimate worse by leaving the filter without force data).

    Parameters
    ----------
    force_n : (M, 3) logged force [N] (non-finite entries are never flagged)

    Returns
    -------
    (M,) bool, True on a plateau of any component.
    """
    force_n = np.asarray(force_n, dtype=np.float64).reshape(len(force_n), -1)
    flagged = np.zeros(len(force_n), dtype=np.bool_)
    if len(force_n) < min_run:
        return flagged
    for c in range(force_n.shape[1]):
        col = force_n[:, c]
        finite = np.isfinite(col)
        if finite.sum() < min_run:
            continue
        hi, lo = float(col[finite].max()), float(col[finite].min())
        span = hi - lo
        peak = max(abs(hi), abs(lo))
        if not span > 0 or not np.isfinite(span):
            continue  # constant (or overflowing) component: nothing to tell a plateau from
        steps = np.diff(col[finite])
        steps = steps[steps != 0]  # the plateau's own zero steps say nothing about the noise
        noise = _MAD_TO_SIGMA * float(np.median(np.abs(steps))) / np.sqrt(2.0) if len(steps) else 0.0
        for extreme in (hi, lo):
            if abs(extreme) < extreme_fraction * peak or extreme == 0.0:
                continue
            at = finite & (np.abs(col - extreme) <= rel_tol * span)
            if at.sum() >= 0.5 * finite.sum():
                continue  # the usual value, not a limit (a constant channel with a few other samples)
            plateau = _long_runs(at, min_run)
            if plateau.any():
                flagged |= plateau | at | (finite & (np.abs(col - extreme) <= noise_band * noise))
    return flagged


def _long_runs(mask: Any, min_run: int) -> Any:
    """(M,) bool: the True runs of ``mask`` that are at least ``min_run`` long."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    starts, ends = edges[0::2], edges[1::2]
    out = np.zeros(len(mask), dtype=np.bool_)
    for s, e in zip(starts, ends, strict=True):
        if e - s >= min_run:
            out[s:e] = True
    return out


def flagged_intervals(t_ns: IntArray, mask: Any) -> tuple[tuple[int, int], ...]:
    """(first_ns, last_ns) of each True run of ``mask`` over the stamps ``t_ns`` (N,)."""
    padded = np.concatenate([[False], np.asarray(mask, dtype=np.bool_), [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return tuple((int(t_ns[s]), int(t_ns[e - 1])) for s, e in zip(edges[0::2], edges[1::2], strict=True))
