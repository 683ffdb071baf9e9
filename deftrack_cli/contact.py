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
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numba import njit

from deftrack_cli.checks import Check
from deftrack_cli.config import known_fields
from deftrack_cli.errors import ConfigError, DataError
from deftrack_cli.model import FloatArray, IntArray, median_period
from deftrack_cli.rest_position import (
    FINE_STEP_M,
    FREE_SPACE_S,
    ONSET_S,
    RestFit,
    fit_rest_position,
    savgol2,
    steady_pieces,
)
from deftrack_cli.timeline import interp_at, sorted_range, true_runs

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
        The first look at the log [s]: it sets where the free-space stretch ends (the force's first
        rise) and is where the evidence that a log starts in contact is looked for.
    subtract_bias : bool or "auto"
        Remove the median free-space force (sensor bias) before everything else; ``"auto"`` removes
        only the components that differ from zero by more than 3 standard errors (a tared sensor's
        bias estimate is noise: at 1 N of contact force, 0.01 N of it is 1 % of K̂_e).
    fit_window_s : float
        Stretch of contact after onset whose mean force gives the contact normal [s].
    approach_window_s : float
        Motion before onset used to tell the approach direction [s].
    axes : str
        ``"auto"`` (axes where |normal| >= axis_fraction) or letters such as ``"z"``, ``"xyz"``.
    axis_fraction : float
        Minimum |normal component| of an automatically estimated axis.
    free_space_until_s : float
        The tool is in free space from the start of the log until this time [s] (0: found from the
        force); its median force is the bias.
    force_bias_n : list of 3 floats
        The sensor's bias [N], given instead of estimated (empty: estimated).
    refine_passes : int
        Passes of the whole-contact rest-position refinement in ``estimate``, at most (0 = onset fit only); a
        pass that moves the rest position by no more than its standard error, or than 1 % of the mean
        deformation, is the last.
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
    free_space_until_s: float = 0.0
    force_bias_n: Sequence[float] = ()
    refine_passes: int = 2

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> ContactConfig:
        config = cls(**known_fields(cls, section))
        if config.threshold_n < 0 or config.debounce_s < 0 or not 0 < config.release_ratio <= 1:
            raise ConfigError("[contact] threshold_n and debounce_s must be >= 0 and release_ratio in (0, 1]")
        if config.axes != "auto" and (not config.axes or set(config.axes) - set("xyz")):
            raise ConfigError(f"[contact] axes must be 'auto' or letters among x, y, z, got {config.axes!r}")
        if config.free_space_until_s < 0:
            raise ConfigError("[contact] free_space_until_s must be >= 0 (0: found from the force)")
        _given_bias(config)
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
    bias_source: str = ""  # where the removed bias came from, in a few words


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
    bias_source: str = ""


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
    rest_position_std_m : (3,) standard error of the rest position [m] (NaN where not located)
    steady_pieces : per axis, the (start_ns, end_ns) stretches over which the stiffness was steady
        (found by :func:`refine_rest_position`)
    checks : self-check findings of the location (codes and sentences)
    free_from_ns : where the free space before this contact starts (the previous contact's end; None: the log's start)
    rest_fits : per axis, the whole-contact fit (:class:`deftrack_cli.rest_position.RestFit`, K per steady stretch)
    onset_fits : per axis, the onset fit of :func:`locate_environment` (its model of K(t) at the onset is
        the whole-contact fit's too)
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
    rest_position_std_m: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    steady_pieces: Mapping[int, tuple[tuple[int, int], ...]] = field(default_factory=dict)
    checks: tuple[Check, ...] = ()
    free_from_ns: int | None = None
    rest_fits: Mapping[int, RestFit] = field(default_factory=dict)
    onset_fits: Mapping[int, RestFit] = field(default_factory=dict)

    def deformation_m(self, position_m: FloatArray) -> FloatArray:
        """(N, 3) deformation along each axis, positive into the environment, from (N, 3) positions."""
        out: FloatArray = (np.asarray(position_m) - self.rest_position_m) * self.axis_signs
        return out

    def environment_force_n(self, force_n: FloatArray) -> FloatArray:
        """(N, 3) force on the environment per axis, positive into it, from logged (N, 3) forces."""
        out: FloatArray = (np.asarray(force_n) - self.bias_n) * (self.force_sign * self.axis_signs)
        return out


def estimated_axes(geometries: Iterable[ContactGeometry]) -> list[int]:
    """The axes (0, 1, 2 = x, y, z) any of the contacts ``geometries`` estimates, ascending."""
    return sorted(set().union(*(g.axes for g in geometries)))


def noise_floor(t_ns: IntArray, force_n: FloatArray, config: ContactConfig, *,
                motion: tuple[IntArray, FloatArray] | None = None, origin_ns: int | None = None) -> NoiseFloor:
    """Force bias, noise floor and "starts in contact" from the log's free-space stretch.

    Parameters
    ----------
    t_ns : (N,) int64 wrench stamps, sorted
    force_n : (N, 3) logged force [N]
    config : ContactConfig (``free_space_until_s`` and ``force_bias_n`` override the automatic choices)
    motion : (pose stamps (P,) int64, positions (P, 3) m) — the evidence that a force follows the
        motion; without it only the force is looked at
    origin_ns : time origin of ``free_space_until_s`` and of the note's times (default: first stamp)

    The free-space stretch runs from the start of the log to where |f - f̄| first rises above the
    contact threshold (less a margin), at least ``noise_window_s`` long unless the force rises
    earlier.  Its bias is the median force and its noise floor the RMS magnitude of the noise vector
    from per-component median absolute deviations of the *values* about that median: a low-pass
    filter (every F/T sensor has one, a wrench interpolated to the pose stamps is another) shrinks
    sample-to-sample differences, not the spread of the values.

    A constant force while the tool is still or moves freely is sensor bias (a tool's weight, an
    untared sensor), whatever its size.  The log starts in contact only when the force in that
    stretch follows the motion: a linear fit of the force on the position explains variation larger
    than the contact threshold and ``threshold_factor`` times its residual (a palpation, a hand
    pressing).  Then no bias is removed.
    """
    force_n = np.asarray(force_n, dtype=np.float64)
    if len(t_ns) == 0:
        raise DataError("the wrench stream is empty")
    t_ns = np.asarray(t_ns, dtype=np.int64)
    origin = int(t_ns[0] if origin_ns is None else origin_ns)
    given_bias = _given_bias(config)
    if config.free_space_until_s > 0:
        stretch = sorted_range(t_ns, None, origin + int(config.free_space_until_s * 1e9), inclusive=True)
        how = f"before {config.free_space_until_s:g} s (--free-space-until)"
        if stretch.stop - stretch.start < 3:
            raise DataError(f"--free-space-until {config.free_space_until_s:g} s leaves fewer than 3 wrench samples "
                            "before it")
    else:
        stretch, how = _free_space_stretch(t_ns, force_n, config, origin, given_bias)
    window = np.ascontiguousarray(force_n[stretch])
    median = np.median(window, axis=0) if given_bias is None else np.asarray(given_bias)
    sigma, diff_sigma = _value_sigma(window, median)
    floor = float(np.sqrt(np.sum(sigma**2)))
    follows = ""
    if config.free_space_until_s <= 0 and given_bias is None and motion is not None:
        # the evidence is looked for at the start of the stretch: a long still start or a whole log
        # without a rise would blend palpations at many places into one poor fit
        look = sorted_range(t_ns, None, int(t_ns[stretch.start]) + int(config.noise_window_s * 1e9), inclusive=True)
        look = slice(stretch.start, min(stretch.stop, look.stop))
        follows = _force_follows_motion(t_ns[look], force_n[look], motion, config.min_threshold_n,
                                        config.threshold_factor)
    starts_in_contact = bool(follows)
    span_s = (int(t_ns[stretch.stop - 1]) - int(t_ns[stretch.start])) * 1e-9
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    if starts_in_contact:
        # no free space to learn the noise from: the residual of the force-on-motion fit is the noise
        floor = float(np.sqrt(np.sum(diff_sigma**2)))
        note = f"no force bias removed (the log starts in contact: {follows})"
    elif given_bias is not None:
        bias = (float(median[0]), float(median[1]), float(median[2]))
        note = "force bias " + ", ".join(f"{a} {b:+.3f} N" for a, b in zip("xyz", bias, strict=True)) + \
            " removed (--force-bias)"
    elif not config.subtract_bias:
        note = "no force bias removed (subtract_bias = false)"
    else:
        # standard error of a median of n samples, 1.2533 sigma / sqrt(n_eff): a low-pass filtered
        # sensor has fewer independent samples, n_eff = n (1 - rho) / (1 + rho), and its lag-1
        # correlation rho shows as sample-to-sample differences smaller than the spread
        rho = np.clip(1.0 - (diff_sigma / np.maximum(sigma, 1e-12)) ** 2, 0.0, 0.99)
        n_eff = np.maximum(len(window) * (1.0 - rho) / (1.0 + rho), 1.0)
        std_err = 1.2533 * sigma / np.sqrt(n_eff)
        keep = np.ones(3, dtype=np.bool_)
        if config.subtract_bias == "auto":
            keep = np.abs(median) > 3.0 * std_err
        bias = (float(median[0]) if keep[0] else 0.0, float(median[1]) if keep[1] else 0.0,
                float(median[2]) if keep[2] else 0.0)
        parts = ", ".join(f"{axis} {m:+.3f} ± {e:.3f} N" + ("" if k else " (not significant, kept 0)")
                          for axis, m, e, k in zip("xyz", median, std_err, keep, strict=True))
        removed = "removed" if any(keep) else "nothing removed"
        note = (f"free-space force bias over {span_s:.2f} s {how} ({len(window)} samples, the force constant while "
                f"the tool moved freely or stood still: sensor offset or tool weight, {removed}): {parts}")
    source = ("--force-bias" if given_bias is not None else
              f"the median force over {span_s:.2f} s {how}, where the tool moved freely or stood still")
    return NoiseFloor(bias, max(floor, 1e-6), starts_in_contact, note, source)


def _given_bias(config: ContactConfig) -> tuple[float, float, float] | None:
    if not config.force_bias_n:
        return None
    values = [float(v) for v in config.force_bias_n]
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--force-bias must be three numbers FX,FY,FZ in N, got {config.force_bias_n!r}")
    return values[0], values[1], values[2]


def _value_sigma(window: FloatArray, centre: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per-component noise sigma [N] (3,) from the values' median absolute deviation about ``centre``,
    and the same from sample-to-sample differences (÷√2), which a low-pass filter shrinks.

    A quantised sensor repeats its value most of the time (MAD 0): the RMS deviation / step is used."""
    if len(window) < 3:
        return np.zeros(3), np.zeros(3)
    dev = window - centre
    sigma = _MAD_TO_SIGMA * np.median(np.abs(dev - np.median(dev, axis=0)), axis=0)
    flat = sigma <= 0
    sigma[flat] = np.sqrt(np.mean((dev[:, flat] - np.mean(dev[:, flat], axis=0)) ** 2, axis=0))
    steps = np.diff(window, axis=0)
    diff_sigma = _MAD_TO_SIGMA * np.median(np.abs(steps - np.median(steps, axis=0)), axis=0) / np.sqrt(2.0)
    flat = diff_sigma <= 0
    diff_sigma[flat] = np.sqrt(np.mean(steps[:, flat] ** 2, axis=0) / 2.0)
    return sigma, diff_sigma


_DEPARTURE_MARGIN_S = 0.1  # the free-space stretch ends this long before the force first rises
_MIN_TRAVEL_M = 1e-4       # a force can only be seen to follow a motion of at least this much


def _free_space_stretch(t_ns: IntArray, force_n: FloatArray, config: ContactConfig, origin: int,
                        given_bias: tuple[float, float, float] | None) -> tuple[slice, str]:
    """Rows of the free-space stretch at the start of the log, and how it was chosen (for the note).

    A first look at the first ``noise_window_s`` gives a centre and a threshold; the stretch then
    runs until |f - centre| first stays above that threshold for ``debounce_s`` (less a margin), so
    that a contact starting inside the window is left out and a long still start all counts."""
    first = sorted_range(t_ns, None, int(t_ns[0]) + int(config.noise_window_s * 1e9), inclusive=True)
    window = force_n[first]
    centre = np.median(window, axis=0) if given_bias is None else np.asarray(given_bias)
    sigma, _ = _value_sigma(window, centre)
    on = config.threshold_n or max(config.min_threshold_n,
                                   config.threshold_factor * float(np.sqrt(np.sum(sigma**2))))
    above = np.linalg.norm(force_n - centre, axis=1) > on
    departure = _first_sustained(t_ns, above, int(config.debounce_s * 1e9))
    if departure < 0:
        return slice(0, len(t_ns)), "(the force never rises above the noise)"
    end_ns = int(t_ns[departure]) - int(_DEPARTURE_MARGIN_S * 1e9)
    stretch = sorted_range(t_ns, None, end_ns, inclusive=True)
    if stretch.stop < max(10, first.stop // 5):
        # the force rises at once: the start of the log, whatever it is, is all there is
        return first, f"(the force rises {(int(t_ns[departure]) - origin) * 1e-9:.2f} s into the log)"
    return stretch, f"(until {_DEPARTURE_MARGIN_S:g} s before the force first rises at " \
                    f"{(int(t_ns[departure]) - origin) * 1e-9:.2f} s)"


def _first_sustained(t_ns: IntArray, above: Any, hold_ns: int) -> int:
    """Index of the first sample from which ``above`` holds for at least ``hold_ns`` (-1: never)."""
    for s, e in zip(*true_runs(above), strict=True):
        if int(t_ns[e - 1]) - int(t_ns[s]) >= hold_ns:
            return int(s)
    return -1


def _force_follows_motion(t_ns: IntArray, force_n: FloatArray, motion: tuple[IntArray, FloatArray],
                          min_swing_n: float, factor: float) -> str:
    """Evidence (a sentence) that the force in a stretch varies with the tool's motion, else "".

    Least squares of each force component on [1, x, y, z, ẋ, ẏ, ż] at the force stamps (eq. 6 with
    any stiffness and damping, the rates from a 21 ms Savitzky-Golay fit); the force follows the
    motion when the fitted force varies more than its residual (the noise: a spurious fit of noise,
    even low-pass filtered noise, explains far less) and swings, peak to peak along its main
    direction, by more than ``min_swing_n`` and ``factor`` times the residual.  Neither a force that
    stays put while the tool moves (an offset in free space) nor a tool standing still (moving less
    than ``_MIN_TRAVEL_M``: a wrench rotated with a jittering orientation follows the jitter) passes."""
    pose_t, position = motion
    if len(t_ns) < 10 or len(pose_t) < 10:
        return ""
    inside = (t_ns >= pose_t[0]) & (t_ns <= pose_t[-1])
    if inside.sum() < 10:
        return ""
    near = sorted_range(pose_t, int(t_ns[0]) - int(0.05e9), int(t_ns[-1]) + int(0.05e9), inclusive=True)
    tp = (pose_t[near] - t_ns[0]).astype(np.float64) * 1e-9
    if len(tp) < 10:
        return ""
    dt = median_period(tp)
    t_f = (t_ns[inside] - t_ns[0]).astype(np.float64) * 1e-9
    window = max(5, round(0.021 / dt) | 1) if dt > 0 else 5
    columns = []
    for a in range(3):
        x = position[near, a]
        columns.append(np.interp(t_f, tp, x))
        if window < len(tp):
            rate = savgol2(x, window, dt)[1]
            ok = np.isfinite(rate)
            columns.append(np.interp(t_f, tp[ok], rate[ok]) if ok.sum() > 1 else np.zeros(len(t_f)))
    travel = float(np.linalg.norm(np.ptp(np.column_stack(columns[::2] if len(columns) == 6 else columns), axis=0)))
    if travel < _MIN_TRAVEL_M:
        return ""  # the tool stands still: its pose jitter (and the wrench rotated with it) is no evidence
    regressors = np.column_stack(columns)
    regressors -= regressors.mean(axis=0)
    scale = np.abs(regressors).max(axis=0)
    if not (scale > 0).any():
        return ""
    regressors = regressors[:, scale > 0] / scale[scale > 0]
    f = force_n[inside]
    design = np.column_stack([np.ones(len(f)), regressors])
    coef, *_ = np.linalg.lstsq(design, f, rcond=None)
    fitted = design @ coef
    explained = fitted - fitted.mean(axis=0)
    residual = f - fitted
    explained_rms = float(np.sqrt(np.mean(np.sum(explained**2, axis=1))))
    residual_rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
    # the fitted force along its main direction of variation
    direction = np.linalg.svd(explained, full_matrices=False)[2][0]
    swing = float(np.ptp(explained @ direction))
    if explained_rms > max(residual_rms, 1e-9) and swing > max(min_swing_n, factor * residual_rms):
        return (f"over the first {(t_ns[-1] - t_ns[0]) * 1e-9:.2f} s the force varies with the tool's motion, "
                f"{swing:.2f} N peak to peak, {explained_rms / max(residual_rms, 1e-9):.1f}× its residual")
    return ""


def contact_thresholds(floor: NoiseFloor, config: ContactConfig,
                       threshold_n: float | None = None) -> tuple[float, float, str]:
    """The on and off thresholds [N] of |f - bias| that :func:`detect_contacts` uses, and how the on one was chosen:
    ``threshold_n``, else the configured one, else ``threshold_factor`` times the noise floor (at least
    ``min_threshold_n``); off is ``release_ratio`` times on."""
    explicit = threshold_n if threshold_n is not None else (config.threshold_n or None)
    if explicit is not None:
        on = float(explicit)
        how = "configured"
    else:
        on = max(config.min_threshold_n, config.threshold_factor * floor.noise_floor_n)
        how = f"noise floor {floor.noise_floor_n:.3g} N × {config.threshold_factor:g}"
        if on == config.min_threshold_n:
            how += f", raised to the {config.min_threshold_n:g} N minimum"
    return on, config.release_ratio * on, how


def detect_contacts(t_ns: IntArray, force_n: FloatArray, config: ContactConfig, *,
                    threshold_n: float | None = None, origin_ns: int | None = None,
                    motion: tuple[IntArray, FloatArray] | None = None) -> tuple[ContactInterval, ...]:
    """All sustained contacts, with hysteresis and debounce.

    Parameters
    ----------
    t_ns : (N,) int64, strictly increasing
    force_n : (N, 3) logged force [N] (either sign convention)
    config : ContactConfig
    threshold_n : contact threshold [N] overriding the configured / automatic one
    origin_ns : time origin of the evidence strings and of ``free_space_until_s`` (default: first stamp)
    motion : (pose stamps, (P, 3) positions [m]): lets :func:`noise_floor` tell a log that starts in
        contact (the force follows the motion) from a sensor offset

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
    floor = noise_floor(t_ns, force_n, config, motion=motion, origin_ns=origin)
    on, off, how = contact_thresholds(floor, config, threshold_n)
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
        intervals.append(ContactInterval(t_up, end_ns, on, evidence, off, floor.noise_floor_n, bias, floor.bias_note,
                                         floor.bias_source))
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
                       normal: FloatArray | None = None, free_from_ns: int | None = None) -> ContactGeometry:
    """Contact normal, estimated axes and refined rest position at the start of ``interval``.

    Parameters
    ----------
    pose_t_ns, position_m : (N,) int64, (N, 3) m — measured tool position
    wrench_t_ns, force_n : (M,) int64, (M, 3) N — logged force (either sign convention)
    interval : the contact to locate
    normal : (3,) override of the normal direction (into the environment)
    free_from_ns : the end of the previous contact (the free space before this one starts there)

    The normal is the direction of the mean contact force over ``fit_window_s`` after the onset,
    its sign taken from the approach motion (the tool moves into the environment).  The rest
    position along each estimated axis is where the force of eq. (6) starts: the free space before
    the onset, the kink and the first ramp fitted together
    (:func:`deftrack_cli.rest_position.fit_rest_position` without steady stretches), between the
    tool's position in free space and at the threshold crossing.  :func:`refine_rest_position`
    then uses the whole contact.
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
    rest_std = np.full(3, np.nan)
    checks: list[Check] = []
    onset_fits: dict[int, RestFit] = {}
    bounds = _rest_bounds(position_at, start)
    # the onset fit reads the force around the onset only: a slice of the sorted stamps
    near = sorted_range(wrench_t_ns, start - int(FREE_SPACE_S * 1e9), start + int((ONSET_S + 0.1) * 1e9),
                        inclusive=True)
    for a in axes:
        f_env = force_sign * signs[a] * (force_n[near, a] - bias[a])
        fit = fit_rest_position(pose_t_ns, position_m[:, a], wrench_t_ns[near], f_env, signs[a], start,
                                interval.end_ns, float(p_on[a]), bounds_m=(float(bounds[0][a]), float(bounds[1][a])),
                                free_from_ns=free_from_ns)
        # the surface at the tool's position where the force along the axis had already risen: no deformation
        # under a force, which eq. (6) cannot give (a stiffness that jumps right after the touch can)
        pressed = fit is not None and fit.on_bound and abs(fit.rest_m - p_on[a]) <= FINE_STEP_M and abs(
            interp_at(float(start), wrench_t_ns[near], f_env)) >= 0.5 * interval.threshold_n
        if fit is None or fit.on_edge or pressed:
            why = "too little free space or motion around the onset" if fit is None else \
                "the best fit is on the edge of the search range" if fit.on_edge else \
                "the best fit puts the surface where the tool already pressed with the force above threshold"
            notes.append(f"axis {AXIS_NAMES[a]}: the rest position could not be located where the force starts "
                         f"({why}); the position at the threshold crossing is used")
            checks.append(Check("rest-position-unlocated", f"the environment's rest position along {AXIS_NAMES[a]} "
                                f"could not be located ({why}); the stiffness is not identifiable", AXIS_NAMES[a]))
            continue
        rest[a], fitted[a], fitted_damping[a], rest_std[a] = fit.rest_m, fit.stiffness_n_per_m[0], \
            fit.damping_ns_per_m, fit.rest_std_m
        onset_fits[a] = fit
        notes.append(f"axis {AXIS_NAMES[a]}: rest position {(rest[a] - p_on[a]) * 1e3:+.3f} ± "
                     f"{fit.rest_std_m * 1e3:.3f} mm from the onset position, where the force of eq. (6) starts "
                     f"(K {fit.onset_model}, "
                     f"K = {fitted[a]:.0f} N/m at the onset, D = {fitted_damping[a]:.1f} N·s/m)")
    return ContactGeometry(rest, n, axes, signs, force_sign, bias, start, fitted, tuple(notes), fitted_damping,
                           rest_std, {}, tuple(checks), free_from_ns, onset_fits=onset_fits)


def _rest_bounds(position_at: Any, onset_ns: int) -> tuple[FloatArray, FloatArray]:
    """Where the surface can be: between the tool's position ``FREE_SPACE_S`` before the onset (free
    space) and at the onset (the force already above threshold), per axis, lower / upper [m]."""
    free, on = position_at(onset_ns - int(FREE_SPACE_S * 1e9)), position_at(onset_ns)
    return np.minimum(free, on), np.maximum(free, on)


def refine_rest_position(geometry: ContactGeometry, pose_t_ns: IntArray, position_m: FloatArray,
                         wrench_t_ns: IntArray, force_n: FloatArray, stiffness_t_ns: IntArray,
                         stiffness_n_per_m: FloatArray, end_ns: int | None, *,
                         consistency_sigmas: float = 5.0) -> ContactGeometry:
    """The rest position as one parameter of the whole contact, given a first-pass K̂_e(t).

    The steady stretches of K̂_e (:func:`deftrack_cli.rest_position.steady_pieces`) each get one
    stiffness; with the onset they locate x_e,eq jointly
    (:func:`deftrack_cli.rest_position.fit_rest_position`).  The result is accepted only when it is
    within ``consistency_sigmas`` combined standard errors of the onset fit's (a stretch that is not
    a spring cannot carry the surface away): otherwise the onset fit is kept, with a warning, and
    the axis is marked not identifiable.

    Parameters
    ----------
    geometry : the located environment (:func:`locate_environment`)
    pose_t_ns, position_m : (N,), (N, 3); wrench_t_ns, force_n : (M,), (M, 3) — logged streams
    stiffness_t_ns, stiffness_n_per_m : (L,), (L, 3) first-pass estimates (NaN outside contact)
    end_ns : the contact's end (None: end of data)
    """
    rest = geometry.rest_position_m.copy()
    rest_std = geometry.rest_position_std_m.copy()
    damping = geometry.fitted_damping_ns_per_m.copy()
    notes = list(geometry.notes)
    checks = list(geometry.checks)
    pieces: dict[int, tuple[tuple[int, int], ...]] = dict(geometry.steady_pieces)
    fits: dict[int, RestFit] = dict(geometry.rest_fits)
    onset = geometry.onset_ns
    bounds = _rest_bounds(lambda t: np.array([interp_at(float(t), pose_t_ns, position_m[:, a]) for a in range(3)]),
                          onset)
    name = AXIS_NAMES
    span = sorted_range(wrench_t_ns, onset - int(FREE_SPACE_S * 1e9), end_ns, inclusive=True)
    for a in geometry.axes:
        if not np.isfinite(rest_std[a]):
            continue  # the onset could not be located: nothing to refine from
        steady = tuple(steady_pieces(stiffness_t_ns, stiffness_n_per_m[:, a], onset, end_ns))
        pieces[a] = steady
        if not steady:
            notes.append(f"axis {name[a]}: the stiffness never stays constant during the contact; the rest position "
                         "is the onset fit's (K(t) modelled there)")
            continue
        f_env = geometry.force_sign * geometry.axis_signs[a] * (force_n[span, a] - geometry.bias_n[a])
        # K(t) at the onset as the onset fit chose it: the steady stretches say nothing more about its shape
        onset_fit = geometry.onset_fits.get(a)
        degree = onset_fit.onset_degree if onset_fit is not None and onset_fit.onset_degree >= 0 else None
        fit = fit_rest_position(pose_t_ns, position_m[:, a], wrench_t_ns[span], f_env, float(geometry.axis_signs[a]),
                                onset, end_ns, float(rest[a]), steady,
                                bounds_m=(float(bounds[0][a]), float(bounds[1][a])), onset_degree=degree,
                                free_from_ns=geometry.free_from_ns,
                                onset_step_s=None if onset_fit is None else onset_fit.onset_step_s)
        if fit is None or fit.on_edge:
            notes.append(f"axis {name[a]}: the whole-contact rest-position fit failed; kept the onset fit")
            continue
        if fit.on_bound:  # its standard error would be that of a minimum it does not have: it locates nothing
            notes.append(f"axis {name[a]}: the whole-contact fit puts the rest position on the limit of where it can "
                         f"be (the tool's position at the onset or {FREE_SPACE_S:g} s before it); kept the onset fit")
            continue
        shift = fit.rest_m - rest[a]
        allowed = consistency_sigmas * float(np.hypot(rest_std[a], fit.rest_std_m))
        if abs(shift) > allowed:
            notes.append(f"axis {name[a]}: the whole contact puts the rest position {shift * 1e6:+.0f} um from the "
                         f"onset fit, more than {consistency_sigmas:g} standard errors ({allowed * 1e6:.0f} um); "
                         "kept the "
                         "onset fit")
            checks.append(Check("rest-position-inconsistent", f"along {name[a]} the contact does not behave like "
                                "one spring at one rest position (the whole contact and its onset disagree by "
                                f"{shift * 1e6:+.0f} um, > {consistency_sigmas:g} σ); the stiffness is not "
                                "identifiable", name[a]))
            continue
        rest[a], rest_std[a] = fit.rest_m, fit.rest_std_m
        fits[a] = fit
        if fit.damping_ns_per_m > 0:
            damping[a] = fit.damping_ns_per_m
        notes.append(f"axis {name[a]}: rest position {shift * 1e6:+.1f} um from the onset fit, ± "
                     f"{fit.rest_std_m * 1e6:.1f} um, fitted jointly with {len(steady)} steady "
                     f"stretch{'es' if len(steady) != 1 else ''} of the "
                     f"contact (K = {', '.join(f'{k:.0f}' for k in fit.stiffness_n_per_m)} N/m, "
                     f"D = {fit.damping_ns_per_m:.1f} N·s/m)")
    return replace(geometry, rest_position_m=rest, rest_position_std_m=rest_std, fitted_damping_ns_per_m=damping,
                   notes=tuple(notes), checks=tuple(checks), steady_pieces=pieces, rest_fits=fits)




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
    out = np.zeros(len(mask), dtype=np.bool_)
    for s, e in zip(*true_runs(mask), strict=True):
        if e - s >= min_run:
            out[s:e] = True
    return out


def flagged_intervals(t_ns: IntArray, mask: Any) -> tuple[tuple[int, int], ...]:
    """(first_ns, last_ns) of each True run of ``mask`` over the stamps ``t_ns`` (N,)."""
    return tuple((int(t_ns[s]), int(t_ns[e - 1])) for s, e in zip(*true_runs(mask), strict=True))
