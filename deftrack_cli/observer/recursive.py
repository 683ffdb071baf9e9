"""Recursive least squares with exponential forgetting and sliding-window least squares of eq. (6).

Two estimators independent of the EKF, both on ``f = K δ + D δ̇`` at the wrench stamps (δ from the
pose interpolated to them, δ̇ its local least-squares slope, :func:`local_rate`), both causal, so
that their convergence after a change of the environment can be compared with the filter's
(Haddadi & Hashtrudi-Zaad, T-RO 2012):

* :func:`rls_kelvin_voigt`: RLS whose past is forgotten with the time constant ``memory_s``
  (``λ_i = exp(-Δt_i / memory_s)`` per sample, so irregular stamps forget by time, not count);
* :func:`window_kelvin_voigt`: the least-squares fit over the last ``window_s`` before each sample.

Their standard errors assume uncorrelated residuals (σ² from the residuals themselves): they are a
scale for comparing methods, not the honest errors of
:func:`deftrack_cli.observer.least_squares.fit_kelvin_voigt`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from deftrack_cli.model import FloatArray, IntArray

__all__ = ["RecursiveFit", "local_rate", "rls_kelvin_voigt", "window_kelvin_voigt"]

# regressor scales: δ ~ 1 mm, δ̇ ~ 10 mm/s; the kernels work on δ/S_DEF, δ̇/S_RATE (well-conditioned P)
_S_DEF = 1e-3
_S_RATE = 1e-2
_P0 = 1e6  # initial covariance of the scaled parameters [N²]: no prior to speak of


@dataclass(frozen=True, eq=False)
class RecursiveFit:
    """Estimates at every sample of the stretch, (M,) each; NaN until the fit is defined.

    stiffness_n_per_m, stiffness_std_n_per_m : K̂ and its standard error [N/m]
    damping_ns_per_m, damping_std_ns_per_m : D̂ and its standard error [N·s/m]
    """

    stiffness_n_per_m: FloatArray
    stiffness_std_n_per_m: FloatArray
    damping_ns_per_m: FloatArray
    damping_std_ns_per_m: FloatArray


@njit(cache=True, nogil=True)
def _local_rate(t: Any, y: Any, lo: Any, hi: Any, out: Any) -> None:  # pragma: no cover - compiled
    """out[i] = slope at t[i] of the least-squares parabola through the samples lo[i]:hi[i]."""
    for i in range(t.shape[0]):
        n = 0
        s1 = s2 = s3 = s4 = 0.0
        y0 = y1 = y2 = 0.0
        for j in range(lo[i], hi[i]):
            if y[j] != y[j]:
                continue
            dt = (t[j] - t[i]) * 1e-9
            dt2 = dt * dt
            n += 1
            s1 += dt
            s2 += dt2
            s3 += dt2 * dt
            s4 += dt2 * dt2
            y0 += y[j]
            y1 += dt * y[j]
            y2 += dt2 * y[j]
        # normal equations [[n, s1, s2], [s1, s2, s3], [s2, s3, s4]] c = [y0, y1, y2]; c1 by Cramer's rule
        det = n * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s3 * s2) + s2 * (s1 * s3 - s2 * s2)
        num = n * (y1 * s4 - s3 * y2) - y0 * (s1 * s4 - s3 * s2) + s2 * (s1 * y2 - y1 * s2)
        scale = n * s2 * s4
        out[i] = num / det if n >= 4 and det > 1e-12 * scale else np.nan


def local_rate(t_ns: IntArray, y: FloatArray, half_window_s: float) -> FloatArray:
    """Rate of ``y`` (N,) at each of the sorted stamps ``t_ns`` (N,): the slope at the stamp of a parabola
    fitted by least squares to the samples within ``± half_window_s`` [s] (the Savitzky-Golay first
    derivative, for irregular stamps and one-sided windows at the ends too); NaN samples are skipped,
    NaN where fewer than 4 remain.  Units of y per s."""
    from deftrack_cli.timeline import window_bounds

    t = np.ascontiguousarray(t_ns, dtype=np.int64)
    lo, hi = window_bounds(t, int(half_window_s * 1e9))
    out = np.empty(len(t))
    _local_rate(t, np.ascontiguousarray(y, dtype=np.float64), lo, hi, out)
    return out


@njit(cache=True, nogil=True)
def _rls(t: Any, d: Any, v: Any, f: Any, memory_s: float, forgetting: float, theta0_k: float, theta0_d: float,
         out: Any) -> None:  # pragma: no cover - compiled
    """Exponentially weighted RLS of f = θ_k d + θ_d v (scaled), outputs θ and std per sample into out (M, 4)."""
    tk = theta0_k
    td = theta0_d
    p00 = _P0
    p01 = 0.0
    p11 = _P0
    noise = -1.0
    last = -1
    for i in range(t.shape[0]):
        if d[i] != d[i] or v[i] != v[i] or f[i] != f[i]:
            for c in range(4):
                out[i, c] = out[i - 1, c] if i > 0 else np.nan
            continue
        if forgetting > 0.0:
            lam = forgetting
        elif last >= 0:
            lam = math.exp(-(t[i] - t[last]) * 1e-9 / memory_s)
        else:
            lam = 1.0
        last = i
        a = d[i]
        b = v[i]
        pa = p00 * a + p01 * b
        pb = p01 * a + p11 * b
        denominator = lam + a * pa + b * pb
        gain_a = pa / denominator
        gain_b = pb / denominator
        error = f[i] - (tk * a + td * b)
        tk += gain_a * error
        td += gain_b * error
        p00 = (p00 - gain_a * pa) / lam
        p01 = (p01 - gain_a * pb) / lam
        p11 = (p11 - gain_b * pb) / lam
        if p00 > _P0 or p11 > _P0:  # no wind-up along a direction the data stopped exciting
            scale = _P0 / max(p00, p11)
            p00 *= scale
            p01 *= scale
            p11 *= scale
        # residual variance: the a-posteriori residual, weighted like the data
        post = f[i] - (tk * a + td * b)
        noise = post * post if noise < 0.0 else lam * noise + (1.0 - lam) * post * post
        out[i, 0] = tk
        out[i, 1] = td
        # cov(θ̂) ≈ σ² P / (1 + λ) for exponentially weighted least squares (stationary regressors)
        out[i, 2] = math.sqrt(max(noise * p00 / (1.0 + lam), 0.0))
        out[i, 3] = math.sqrt(max(noise * p11 / (1.0 + lam), 0.0))


def _scaled(deformation_m: FloatArray, rate_m_s: FloatArray, force_n: FloatArray) -> tuple[FloatArray, ...]:
    d = np.ascontiguousarray(deformation_m, dtype=np.float64) / _S_DEF
    v = np.ascontiguousarray(rate_m_s, dtype=np.float64) / _S_RATE
    f = np.ascontiguousarray(force_n, dtype=np.float64)
    if not len(d) == len(v) == len(f):
        raise ValueError(f"deformation, rate and force must have the same length, got {len(d)}, {len(v)}, {len(f)}")
    return d, v, f


def _unscaled(out: FloatArray) -> RecursiveFit:
    return RecursiveFit(out[:, 0] / _S_DEF, out[:, 2] / _S_DEF, out[:, 1] / _S_RATE, out[:, 3] / _S_RATE)


def rls_kelvin_voigt(t_ns: IntArray, deformation_m: FloatArray, rate_m_s: FloatArray, force_n: FloatArray, *,
                     memory_s: float = 0.5, forgetting: float = 0.0, initial_stiffness_n_per_m: float = 0.0,
                     initial_damping_ns_per_m: float = 0.0) -> RecursiveFit:
    """RLS estimate of eq. (6), ``f = K δ + D δ̇``, with exponential forgetting, at every sample.

    Parameters
    ----------
    t_ns : (M,) int64 sorted stamps [ns]; deformation_m : (M,) δ [m], positive into the environment
    rate_m_s : (M,) δ̇ [m/s] (e.g. :func:`local_rate`); force_n : (M,) force on the environment [N]
    memory_s : time constant of the forgetting [s]: a sample Δt old weighs exp(-Δt / memory_s)
    forgetting : a fixed forgetting factor λ per sample instead (0 < λ <= 1); 0 uses ``memory_s``
    initial_stiffness_n_per_m, initial_damping_ns_per_m : start of the recursion (its prior is flat)

    Samples with a non-finite value hold the previous estimate.
    """
    if not (memory_s > 0 and 0 <= forgetting <= 1):
        raise ValueError("memory_s must be positive and forgetting in [0, 1]")
    d, v, f = _scaled(deformation_m, rate_m_s, force_n)
    out = np.empty((len(d), 4))
    _rls(np.ascontiguousarray(t_ns, dtype=np.int64), d, v, f, float(memory_s), float(forgetting),
         initial_stiffness_n_per_m * _S_DEF, initial_damping_ns_per_m * _S_RATE, out)
    return _unscaled(out)


def window_kelvin_voigt(t_ns: IntArray, deformation_m: FloatArray, rate_m_s: FloatArray, force_n: FloatArray, *,
                        window_s: float = 0.5, min_samples: int = 10) -> RecursiveFit:
    """Least-squares fit of eq. (6), ``f = K δ + D δ̇``, over the samples of the last ``window_s`` [s]
    before (and including) each sample; arrays as in :func:`rls_kelvin_voigt`.

    The window sums come from prefix sums of the products (one pass, any window length); windows
    with fewer than ``min_samples`` finite samples, or singular ones, give NaN.
    """
    if not window_s > 0:
        raise ValueError("window_s must be positive")
    d, v, f = _scaled(deformation_m, rate_m_s, force_n)
    t = np.ascontiguousarray(t_ns, dtype=np.int64)
    ok = np.isfinite(d) & np.isfinite(v) & np.isfinite(f)
    d0, v0, f0 = np.where(ok, d, 0.0), np.where(ok, v, 0.0), np.where(ok, f, 0.0)

    def prefix(x: FloatArray) -> FloatArray:
        out: FloatArray = np.concatenate([[0.0], np.cumsum(x)])
        return out

    lo = np.searchsorted(t, t - int(window_s * 1e9), side="right")
    hi = np.arange(1, len(t) + 1)
    sums = {name: (lambda c: c[hi] - c[lo])(prefix(x)) for name, x in
            (("n", ok.astype(np.float64)), ("dd", d0 * d0), ("dv", d0 * v0), ("vv", v0 * v0), ("df", d0 * f0),
             ("vf", v0 * f0), ("ff", f0 * f0))}
    n, dd, dv, vv, df, vf, ff = (sums[k] for k in ("n", "dd", "dv", "vv", "df", "vf", "ff"))
    det = dd * vv - dv * dv
    with np.errstate(divide="ignore", invalid="ignore"):
        good = (n >= max(min_samples, 3)) & (det > 1e-12 * np.maximum(dd * vv, 1e-300))
        k = np.where(good, (vv * df - dv * vf) / det, np.nan)
        c = np.where(good, (dd * vf - dv * df) / det, np.nan)
        rss = np.maximum(ff - k * df - c * vf, 0.0)
        noise = rss / np.maximum(n - 2.0, 1.0)
        out = np.column_stack([k, c, np.sqrt(noise * vv / det), np.sqrt(noise * dd / det)])
    out[~good] = np.nan
    return _unscaled(out)
