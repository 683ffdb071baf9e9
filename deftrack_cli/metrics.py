"""Estimation and tracking metrics against ground truth; pure numpy (sorted searches in :mod:`deftrack_cli.timeline`).

Used by ``estimate`` (when the log carries truth), the simulator's tests and batch runs.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from deftrack_cli.model import FloatArray, IntArray
from deftrack_cli.timeline import all_finite, constant_runs, finite_differences, finite_pair_rows, search_sorted


@dataclass(frozen=True)
class Segment:
    """A stretch of constant truth and how the estimate behaved in it (relative errors, 0.01 = 1 %)."""

    start_s: float
    end_s: float
    truth: float
    mean_estimate: float
    steady_state_error: float  # |mean(est) - truth| / truth over the last 60 % of the segment
    steady_state_rms: float  # RMS of (est - truth)/truth over the same window
    settling_time_s: float | None  # after a step: time until the estimate stays within ±5 %
    overshoot: float | None  # after a step: peak excursion beyond the new value / step size


_SEGMENT_FIELDS = tuple(f.name for f in fields(Segment))


def constant_segments(t_s: FloatArray, truth: FloatArray, min_duration_s: float = 0.2,
                      rel_tol: float = 1e-6) -> list[tuple[int, int]]:
    """Index ranges [i0, i1) where ``truth`` is constant (ramps give no segment); shape (N,) inputs.

    Neighbours are equal when ``|Δtruth| <= rel_tol max(|truth|, 1e-12)`` (of the later one); a run
    of equal neighbours over the samples [i, j] counts when ``t_s[j] - t_s[i] >= min_duration_s``.
    One compiled pass (an hour at 1 kHz has 3.6 M samples).
    """
    return constant_runs(t_s, truth, min_duration_s, rel_tol)


STEP_GUARD_S = 0.02  # the last stretch of a segment before the next step belongs to that step


def segment_metrics(t_s: FloatArray, estimate: FloatArray, truth: FloatArray, *, band: float = 0.05,
                    steady_fraction: float = 0.6, segments: list[tuple[int, int]] | None = None,
                    step_guard_s: float = STEP_GUARD_S) -> list[Segment]:
    """Per constant-truth segment: steady-state error, settling time and overshoot after its step.

    Parameters
    ----------
    t_s : (N,) s; estimate, truth : (N,) same unit (NaN estimates are ignored)
    band : settling band, relative (±5 %)
    steady_fraction : the last fraction of each segment used for the steady-state error
    segments : ``constant_segments(t_s, truth)`` when computed beforehand (it needs only the truth)
    step_guard_s : a segment that ends in a step is judged without its last ``step_guard_s``: an
        estimate smoothed forwards and backwards (``[observer] smoothing``) meets that step from both
        sides, so its last milliseconds are the next step's transient, as the first are this one's
    """
    out: list[Segment] = []
    prev_truth: float | None = None
    for i0, i1 in (constant_segments(t_s, truth) if segments is None else segments):
        k = float(truth[i0])
        if i1 < len(truth) and np.isfinite(truth[i1]) and truth[i1] != k and i1 - i0 > 2:
            guard_end = int(np.searchsorted(t_s[i0:i1], t_s[i1 - 1] - step_guard_s, side="right"))
            i1 = i0 + max(guard_end, 2)
        est = estimate[i0:i1]
        ts = t_s[i0:i1]
        if k == 0 or not np.isfinite(est).any():
            prev_truth = k
            continue
        tail = ts >= ts[0] + (1 - steady_fraction) * (ts[-1] - ts[0])
        tail_est = est[tail & np.isfinite(est)]
        mean = float(np.mean(tail_est)) if len(tail_est) else float("nan")
        rel = (tail_est - k) / k
        settle: float | None = None
        overshoot: float | None = None
        step_before = prev_truth if prev_truth is not None else (float(truth[i0 - 1]) if i0 > 0 else None)
        if i0 > 0 and step_before is not None and step_before != k:
            outside = ~(np.abs(est - k) <= band * abs(k))  # NaN counts as outside
            bad = np.flatnonzero(outside)
            settle = 0.0 if len(bad) == 0 else (float(ts[bad[-1]] - ts[0]) if bad[-1] + 1 < len(ts) else None)
            step = k - step_before
            finite = est[np.isfinite(est)]
            if len(finite) and step != 0:
                beyond = (finite - k) / step
                overshoot = max(float(beyond.max()), 0.0)
        out.append(Segment(float(ts[0]), float(ts[-1]), k, mean, abs(mean - k) / abs(k),
                           float(np.sqrt(np.mean(rel**2))) if len(rel) else float("nan"), settle, overshoot))
        prev_truth = k
    return out


def lag_s(t_s: FloatArray, estimate: FloatArray, truth: FloatArray, max_lag_s: float = 2.0,
          grid_hz: float = 200.0) -> float:
    """Delay of ``estimate`` behind ``truth``: the shift maximising their cross-correlation [s].

    Both are resampled on a uniform ``grid_hz`` grid (NaN stretches dropped), mean-removed, and
    correlated by FFT; the resolution is 1/grid_hz.  The shifts searched are 0 to ``max_lag_s``,
    and below half the truth's period when it repeats (a sine, an operator's rhythm): a lag is only
    defined modulo that period, and a shift of a whole period correlates as well as none while it
    leaves the start of the estimate (the filter settling after onset) out of the overlap, so it
    would win.  The period is the lag of the first peak of the truth's autocorrelation after its
    first zero crossing, where that peak is above 0.3 (:func:`repeat_period_samples`).  NaN when
    the best shift is the last one searched: the lag is not inside the range.
    """
    ok = finite_pair_rows(estimate, truth)  # a slice in the usual case: views, not three gathered copies
    t, e, g = t_s[ok], estimate[ok], truth[ok]
    if len(t) < 10:
        return float("nan")
    dt = 1.0 / grid_hz
    grid = np.arange(t[0], t[-1], dt)
    if len(grid) < 4:
        return float("nan")
    e_u = np.interp(grid, t, e)
    g_u = np.interp(grid, t, g)
    e_u -= e_u.mean()
    g_u -= g_u.mean()
    if not np.any(g_u) or not np.any(e_u):
        return 0.0
    n = len(grid)
    size = 1 << int(np.ceil(np.log2(2 * n)))
    g_f = np.fft.rfft(g_u, size)
    corr = np.fft.irfft(np.fft.rfft(e_u, size) * np.conj(g_f), size)
    max_shift = min(int(max_lag_s / dt), n - 1)
    period = repeat_period_samples(np.fft.irfft(g_f * np.conj(g_f), size)[:n])
    if period is not None:
        max_shift = min(max_shift, (period - 1) // 2)
    shifts = np.arange(max_shift + 1)
    # normalise by the energies of the overlapping parts (correlation coefficient per shift)
    e_tail = np.cumsum((e_u**2)[::-1])[::-1]  # Σ_{i>=s} e²
    g_head = np.cumsum(g_u**2)  # Σ_{i<=j} g²
    denom = np.sqrt(e_tail[shifts] * g_head[n - 1 - shifts])
    scores = np.where(denom > 0, corr[: max_shift + 1] / np.where(denom > 0, denom, 1.0), -np.inf)
    best = int(np.argmax(scores))
    # still rising at the end of the range: the lag is not inside it (or the truth never repeats and
    # the longest shift only wins by leaving the filter's start out of the overlap)
    return float("nan") if best == max_shift > 0 else float(best * dt)


def repeat_period_samples(autocorrelation: FloatArray, min_peak: float = 0.3) -> int | None:
    """The period [samples] of a signal from its autocorrelation (N,) (lag 0 first), or None.

    The lag of the highest autocorrelation after its first zero crossing, when that is above
    ``min_peak`` × the value at lag 0 (a step or a ramp never comes back: None).  The biased
    estimate (sums over the overlap) is what the FFT gives; it shrinks long lags, so a signal
    must repeat within its record to count.
    """
    acf = np.asarray(autocorrelation, dtype=np.float64)
    if len(acf) < 3 or not acf[0] > 0:
        return None
    crossed = np.flatnonzero(acf <= 0)
    if not len(crossed):
        return None
    first = int(crossed[0])
    peak = first + int(np.argmax(acf[first:]))
    return peak if acf[peak] > min_peak * acf[0] else None


def _correlation(a: FloatArray, b: FloatArray) -> float:
    if len(a) < 3:
        return -1.0
    a = a - a.mean()
    b = b - b.mean()
    denom = float(np.sqrt(np.dot(a, a) * np.dot(b, b)))
    return float(np.dot(a, b)) / denom if denom > 0 else -1.0


def tracking_error(deformation_m: FloatArray, desired_m: FloatArray) -> dict[str, float]:
    """Deformation tracking error of the control law: RMS and final |x_d - Δx| [m], (N,) inputs."""
    err = finite_differences(deformation_m, desired_m)  # desired - deformation where it is finite
    if not len(err):
        return {"rms_m": float("nan"), "final_m": float("nan")}
    tail = err[int(0.6 * len(err)):]
    return {"rms_m": float(np.sqrt(np.mean(err**2))), "final_m": float(abs(np.mean(tail)))}


def nis_statistics(nis: FloatArray) -> dict[str, float]:
    """Consistency of a scalar-measurement filter: mean NIS (≈1 when consistent) and the fraction
    inside the two-sided 95 % χ²(1) interval [0.00098, 5.024]."""
    nis = np.asarray(nis)
    if not (nis.dtype == np.float64 and nis.ndim == 1 and nis.flags.c_contiguous and all_finite(nis)):
        nis = nis[np.isfinite(nis)]  # (the usual all-finite float array is used as it is: no copy)
    if len(nis) == 0:
        return {"count": 0.0, "mean": float("nan"), "fraction_in_95": float("nan")}
    inside = np.count_nonzero((nis >= 0.000982) & (nis <= 5.0239))  # the mean of the mask, counted exactly
    return {"count": float(len(nis)), "mean": float(np.mean(nis)), "fraction_in_95": float(inside / len(nis))}


def truth_at(t_ns: IntArray, truth_t_ns: IntArray, truth: FloatArray) -> FloatArray:
    """Zero-order-hold truth (M, C) at stamps (N,) -> (N, C); NaN before the first truth sample."""
    idx = search_sorted(truth_t_ns, t_ns, "right") - 1
    out: FloatArray = np.where((idx >= 0)[:, None], truth[np.clip(idx, 0, None)], np.nan)
    return out


def summary_of(segments: list[Segment]) -> dict[str, Any]:
    """JSON-ready summary: worst steady-state error and settling time, and every segment."""
    settles = [s.settling_time_s for s in segments if s.settling_time_s is not None]
    unsettled = [s for s in segments if s.settling_time_s is None and s is not segments[0]]
    return {
        "max_steady_state_error": max((s.steady_state_error for s in segments), default=float("nan")),
        "max_settling_time_s": max(settles, default=None),
        "steps_never_settled": len(unsettled),
        # the fields as asdict gives them, without its deep copies (an hour of 5 s steps: 720 segments)
        "segments": [{f: getattr(s, f) for f in _SEGMENT_FIELDS} for s in segments],
    }
