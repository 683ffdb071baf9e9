"""Least-squares fit of the Kelvin-Voigt contact model, eq. (6), over one stretch of samples (pure numpy).

An estimate independent of the EKF: ``f = K δ + D δ̇ + c`` fitted to *window means* of the samples.
The window mean of eq. (6) is exact whatever the window length, ``f̄ = K δ̄ + D (mean δ̇) + c``, and
the mean rate over a window is its least-squares slope of δ against time (a smoothing derivative:
no differences of single noisy samples).  Averaging makes the regressors' noise small, and the
residuals of separate windows are close to independent, so standard errors computed from them
are honest; what correlation remains (slow model error, coloured force noise) is covered by a
Newey-West (HAC) covariance over the windows.  The regressors' own noise (the deformation noise
left in δ̄ and in the slope) would bias the fit towards zero (attenuation); its variance is
measured inside the windows and subtracted from the normal equations (corrected least squares),
as long as the signal clearly dominates it.

The offset ``c`` makes K independent of an error ``e`` of the rest position: with
``δ_measured = δ_true + e`` eq. (6) becomes ``f = K δ_measured + D δ̇ - K e``, so ``c = -K e``
(and a residual force bias adds to it); :attr:`KelvinVoigtFit.rest_shift_m` is ``-c / K``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from deftrack_cli.model import FloatArray, IntArray, median_period

__all__ = ["KelvinVoigtFit", "WindowMeans", "fit_kelvin_voigt", "sandwich_covariance", "window_means"]

DEFAULT_WINDOW_S = 0.02   # window of the means; at least MIN_WINDOW_SAMPLES samples whatever the rate
MIN_WINDOW_SAMPLES = 5
MIN_WINDOWS = 8           # fewer windows than this: no fit (NaN)
# the regressor-noise correction is applied while it removes at most this fraction of a regressor's
# spread; else the windows are made up to 2³ times longer (the rate's noise falls as T⁻³), and
# beyond that the regressor is mostly noise and the plain fit (with its large error) is reported
_MAX_NOISE_FRACTION = 0.5
_MAX_DOUBLINGS = 3


@dataclass(frozen=True)
class KelvinVoigtFit:
    """Result of :func:`fit_kelvin_voigt`; NaN where not identifiable (too few samples, no excitation).

    stiffness_n_per_m, stiffness_std_n_per_m : K and its standard error [N/m]
    damping_ns_per_m, damping_std_ns_per_m : D and its standard error [N·s/m]
    offset_n, offset_std_n : c and its standard error [N] (NaN when fitted without offset)
    residual_rms_n : RMS of ``f - (K δ + D δ̇ + c)`` over the samples used [N] (δ̇ of each sample: its
        window's slope); includes the force noise and K × the deformation noise
    window_residual_rms_n : RMS of the same residual of the window means [N] (the model error the
        fit sees; compare models on this one)
    samples : number of finite samples in the windows used; windows : number of windows
    window_s : window length used [s]
    noise_corrected : whether the regressor-noise correction was applied
    """

    stiffness_n_per_m: float
    stiffness_std_n_per_m: float
    damping_ns_per_m: float
    damping_std_ns_per_m: float
    offset_n: float
    offset_std_n: float
    residual_rms_n: float
    window_residual_rms_n: float
    samples: int
    windows: int
    window_s: float
    noise_corrected: bool

    @property
    def rest_shift_m(self) -> float:
        """``-c / K`` [m]: how far the rest position the deformation was measured from is from the one
        that fits eq. (6) best (positive: the true surface lies deeper, into the environment)."""
        if not (math.isfinite(self.offset_n) and math.isfinite(self.stiffness_n_per_m)) or self.stiffness_n_per_m == 0:
            return math.nan
        return -self.offset_n / self.stiffness_n_per_m


@dataclass(frozen=True, eq=False)
class WindowMeans:
    """Consecutive windows of one stretch (each array (B,)): centre stamp [ns, float64], sample count,
    mean force [N], mean deformation [m], deformation rate (slope of δ over the window) [m/s], and the
    sampling variances of the mean deformation [m²] and of the rate [(m/s)²] that the deformation
    noise alone would cause (from the scatter of δ about its line inside the windows, see
    :func:`window_means`)."""

    centre_ns: FloatArray
    count: IntArray
    force_n: FloatArray
    deformation_m: FloatArray
    rate_m_per_s: FloatArray
    deformation_noise_var_m2: FloatArray
    rate_noise_var: FloatArray
    sample_window: IntArray   # (M,) window index of every input sample, -1 for samples not used
    window_s: float


def window_means(t_ns: IntArray, deformation_m: FloatArray, force_n: FloatArray, *,
                 window_s: float = DEFAULT_WINDOW_S) -> WindowMeans:
    """Window means of force and deformation and the deformation rate over consecutive windows.

    Parameters
    ----------
    t_ns : (M,) int64 sorted stamps [ns] (of the wrench samples)
    deformation_m : (M,) deformation at those stamps [m]; force_n : (M,) force [N]
    window_s : window length [s]; raised to at least ``MIN_WINDOW_SAMPLES`` median sample gaps

    Rows with a non-finite deformation or force are left out.  Windows with fewer than
    ``MIN_WINDOW_SAMPLES`` samples or less than half the median count (a gap, the ends) are
    dropped.  The deformation noise variance σ² is the median over the windows of the scatter of
    δ about each window's straight line (the median ignores windows where δ curves, in a step);
    the mean's noise variance is then σ²/n and the slope's σ²/Σ(τ - τ̄)².
    """
    t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    y = np.asarray(deformation_m, dtype=np.float64).reshape(-1)
    f = np.asarray(force_n, dtype=np.float64).reshape(-1)
    if not len(t) == len(y) == len(f):
        raise ValueError(f"t_ns, deformation_m and force_n must have the same length, got {len(t)}, {len(y)}, "
                         f"{len(f)}")
    which = np.full(len(t), -1, dtype=np.int64)
    ok = np.flatnonzero(np.isfinite(y) & np.isfinite(f))
    empty = np.zeros(0)
    nothing = WindowMeans(empty, np.zeros(0, dtype=np.int64), empty, empty, empty, empty, empty, which,
                          float(window_s))
    if len(ok) < MIN_WINDOW_SAMPLES:
        return nothing
    if np.any(np.diff(t[ok]) < 0):
        raise ValueError("window_means needs sorted stamps")
    t_s = (t[ok] - t[ok[0]]).astype(np.float64) * 1e-9
    gap = median_period(t_s) if len(t_s) > 1 else 0.0
    window_s = max(float(window_s), MIN_WINDOW_SAMPLES * gap)
    if not window_s > 0:
        return nothing
    index = np.floor(t_s / window_s).astype(np.int64)
    tau = t_s - (index + 0.5) * window_s      # time from the window centre: bounded sums, no cancellation
    y0 = float(np.median(y[ok]))
    yc, fo = y[ok] - y0, f[ok]
    bins = int(index[-1]) + 1
    n = np.bincount(index, minlength=bins).astype(np.float64)
    s_t, s_tt = np.bincount(index, tau, bins), np.bincount(index, tau * tau, bins)
    s_y, s_ty = np.bincount(index, yc, bins), np.bincount(index, tau * yc, bins)
    s_yy = np.bincount(index, yc * yc, bins)
    s_f = np.bincount(index, fo, bins)
    median_count = float(np.median(n[n > 0]))
    keep = np.flatnonzero((n >= MIN_WINDOW_SAMPLES) & (n >= 0.5 * median_count))
    if not len(keep):
        return nothing
    n, s_t, s_tt, s_y, s_ty, s_yy, s_f = np.stack([n, s_t, s_tt, s_y, s_ty, s_yy, s_f])[:, keep]
    y_mean = s_y / n
    c_tt = s_tt - s_t * s_t / n
    c_ty = s_ty - s_t * s_y / n
    slope = c_ty / c_tt
    scatter = np.maximum(s_yy - s_y * y_mean - slope * c_ty, 0.0) / np.maximum(n - 2.0, 1.0)
    noise_var = float(np.median(scatter))
    deformation = y_mean + y0
    position = np.full(bins, -1, dtype=np.int64)
    position[keep] = np.arange(len(keep))
    which[ok] = position[index]
    centre = (keep + 0.5) * window_s * 1e9 + float(t[ok[0]])
    return WindowMeans(centre, n.astype(np.int64), s_f / n, deformation, slope, noise_var / n, noise_var / c_tt,
                       which, window_s)


def _nan_fit(samples: int, windows: int, window_s: float) -> KelvinVoigtFit:
    nan = math.nan
    return KelvinVoigtFit(nan, nan, nan, nan, nan, nan, nan, nan, samples, windows, window_s, False)


def sandwich_covariance(score: FloatArray, residual: FloatArray, normal_matrix: FloatArray) -> FloatArray:
    """Newey-West (HAC) covariance ``A⁻¹ S A⁻¹ · B / (B - p)`` of least-squares coefficients.

    score : (B, p) each observation's term of the estimating equations (``x_b e_b`` for linear least
        squares, ``J_b e_b`` with the Jacobian row for nonlinear), in time order
    residual : (B,) the residuals (their lag-1 correlation sets the bandwidth, :func:`_hac_bandwidth`)
    normal_matrix : (p, p) A, the (Gauss-Newton) normal matrix ``XᵀX`` / ``JᵀJ``
    """
    windows, columns = score.shape
    meat = score.T @ score
    bandwidth = _hac_bandwidth(residual)
    for lag in range(1, bandwidth + 1):
        weight = 1.0 - lag / (bandwidth + 1.0)
        cross = score[lag:].T @ score[:-lag]
        meat += weight * (cross + cross.T)
    bread = np.linalg.inv(normal_matrix)
    covariance: FloatArray = bread @ meat @ bread * windows / max(windows - columns, 1)
    return covariance


def _hac_bandwidth(residual: FloatArray) -> int:
    """Newey-West lag truncation for the window residuals: Andrews' (1991) AR(1) plug-in for the
    Bartlett kernel, ``1.1447 (α B)^(1/3)`` with ``α = 4ρ² / ((1 - ρ)² (1 + ρ)²)``, at least 2 lags."""
    windows = len(residual)
    rho = float(residual[1:] @ residual[:-1] / max(float(residual @ residual), 1e-300))
    rho = min(max(rho, 0.0), 0.97)
    alpha = 4.0 * rho * rho / ((1.0 - rho) ** 2 * (1.0 + rho) ** 2)
    return int(min(max(2, math.ceil(1.1447 * (alpha * windows) ** (1.0 / 3.0))), windows // 4))


@dataclass(frozen=True, eq=False)
class _System:
    """Scaled normal equations of the window means and their solution (see :func:`_corrected_system`)."""

    means: WindowMeans
    x: FloatArray        # (B, p) scaled regressors δ̄, rate (, 1)
    target: FloatArray   # (B,) mean force [N]
    noise: FloatArray    # (B, p) scaled noise variances of the regressors
    matrix: FloatArray   # (p, p) corrected (or plain) normal matrix
    coef: FloatArray     # (p,) scaled coefficients
    scale: FloatArray    # (p,) column scales
    corrected: bool


def _corrected_system(means: WindowMeans, offset: bool) -> _System | None:
    """Least squares on the window means with the regressors' noise removed from the normal matrix
    when it is at most ``_MAX_NOISE_FRACTION`` of each regressor's spread; None when singular."""
    windows = len(means.force_n)
    design = np.column_stack([means.deformation_m, means.rate_m_per_s] + ([np.ones(windows)] if offset else []))
    noise = np.zeros_like(design)
    noise[:, 0], noise[:, 1] = means.deformation_noise_var_m2, means.rate_noise_var
    # scaled columns: δ ~ 1e-3 m, δ̇ ~ 1e-2 m/s and 1 differ by orders of magnitude
    scale = np.sqrt(np.mean(design * design, axis=0))
    if not np.all(np.isfinite(scale)) or np.any(scale == 0):
        return None
    x = design / scale
    noise = noise / (scale * scale)
    normal = x.T @ x
    correction = np.diag(noise.sum(axis=0))
    # each regressor's spread about its mean (about zero without offset) against its noise share
    spread = np.diag(normal) - (x.sum(axis=0) ** 2 / windows if offset else 0.0)
    corrected = bool(np.all(np.diag(correction) <= _MAX_NOISE_FRACTION * np.maximum(spread, 0.0)))
    matrix = normal - correction if corrected else normal
    try:
        eigen = np.linalg.eigvalsh(matrix)
        if not eigen[0] > 1e-10 * eigen[-1]:
            return None
        coef = np.linalg.solve(matrix, x.T @ means.force_n)
    except np.linalg.LinAlgError:
        return None
    return _System(means, x, means.force_n, noise, matrix, coef, scale, corrected)


def fit_kelvin_voigt(t_ns: IntArray, deformation_m: FloatArray, force_n: FloatArray, *, offset: bool = True,
                     window_s: float = DEFAULT_WINDOW_S, adapt_window: bool = True) -> KelvinVoigtFit:
    """Fit eq. (6), ``f = K δ + D δ̇ (+ c)``, over one stretch of samples by least squares on window means.

    Parameters
    ----------
    t_ns : (M,) int64 sorted sample stamps [ns] (the wrench stamps)
    deformation_m : (M,) deformation δ at those stamps, positive into the environment [m] (e.g. the
        pose interpolated to the wrench stamps, measured from the rest position)
    force_n : (M,) force on the environment along the axis [N]
    offset : fit a constant ``c`` [N] too, which makes K independent of an error in the rest
        position (and of a force bias); without it K also explains the mean force
    window_s : length of the windows the samples are averaged over [s] (see :func:`window_means`)
    adapt_window : lengthen the windows while the deformation noise dominates the rate (below);
        False keeps ``window_s`` (to compare residuals with another fit on the same windows)

    Returns
    -------
    KelvinVoigtFit with K [N/m], D [N·s/m], c [N] and their standard errors, the residual RMS [N] and
    the sample count.  Non-finite samples are ignored; with fewer than ``MIN_WINDOWS`` windows, or
    regressors that do not vary (a constant δ with ``offset``: K and c cannot be told apart), the
    numbers are NaN, never an exception.

    The standard errors come from a sandwich (HAC, Newey-West) covariance of the window means'
    residuals, so they hold for correlated residuals and for noise in the regressors; the
    deformation noise's share of the regressors' spread is removed first (corrected least squares).
    """
    columns = 3 if offset else 2
    least = max(MIN_WINDOWS, columns + 3)
    system: _System | None = None
    length = float(window_s)
    for _ in range(_MAX_DOUBLINGS + 1 if adapt_window else 1):
        means = window_means(t_ns, deformation_m, force_n, window_s=length)
        trial = _corrected_system(means, offset) if len(means.force_n) >= least else None
        if trial is None:  # too few windows, or singular: longer windows do not help
            break
        system = trial
        if trial.corrected:
            break
        length = 2.0 * means.window_s
    if system is None:
        means = window_means(t_ns, deformation_m, force_n, window_s=window_s)
        return _nan_fit(int(np.count_nonzero(means.sample_window >= 0)), len(means.force_n), means.window_s)
    means, x, target, noise, matrix, coef, scale, corrected = (
        system.means, system.x, system.target, system.noise, system.matrix, system.coef, system.scale, system.corrected)
    windows, used = len(target), int(np.count_nonzero(means.sample_window >= 0))
    residual = target - x @ coef
    # influence of each window on the estimating equations Σ_b (x_b e_b + Ω_b β) = 0
    score = x * residual[:, None] + (noise * coef if corrected else 0.0)
    covariance = sandwich_covariance(score, residual, matrix)
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0)) / scale
    coef = coef / scale
    sel = means.sample_window >= 0
    y = np.asarray(deformation_m, dtype=np.float64).reshape(-1)[sel]
    f = np.asarray(force_n, dtype=np.float64).reshape(-1)[sel]
    rate = means.rate_m_per_s[means.sample_window[sel]]
    c = float(coef[2]) if offset else 0.0
    sample_residual = f - (coef[0] * y + coef[1] * rate + c)
    return KelvinVoigtFit(
        stiffness_n_per_m=float(coef[0]), stiffness_std_n_per_m=float(std[0]),
        damping_ns_per_m=float(coef[1]), damping_std_ns_per_m=float(std[1]),
        offset_n=c if offset else math.nan, offset_std_n=float(std[2]) if offset else math.nan,
        residual_rms_n=float(np.sqrt(np.mean(sample_residual ** 2))),
        window_residual_rms_n=float(np.sqrt(np.mean(residual ** 2))),
        samples=used, windows=windows, window_s=means.window_s, noise_corrected=corrected)
