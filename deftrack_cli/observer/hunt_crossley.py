"""Hunt-Crossley contact, ``f = k δⁿ + λ δⁿ δ̇``, fitted by nonlinear least squares over one stretch.

Soft materials (tissue, foam) stiffen with depth, which the Kelvin-Voigt model of eq. (6) cannot
follow (Hunt & Crossley 1975; compared with the Kelvin-Voigt estimators by Haddadi &
Hashtrudi-Zaad, T-RO 2012).  The fit uses the window means of
:func:`deftrack_cli.observer.least_squares.window_means` (force, deformation and its rate per
window), so the deformation is never differentiated sample by sample, and it also fits a shift
``e`` of the rest position, ``δ = δ_measured - e``: a power law is pinned at δ = 0, and where the
force rises smoothly from zero the contact detector's surface lies too deep or too shallow by a
few tenths of a millimetre.  Standard errors are the Newey-West sandwich of
:func:`deftrack_cli.observer.least_squares.sandwich_covariance` with the Jacobian at the solution.

For comparison with Kelvin-Voigt estimators, :attr:`HuntCrossleyFit.equivalent_stiffness_n_per_m`
is the slope ``dF/dδ = n k δ_wⁿ⁻¹`` at the working point δ_w (the median depth of the stretch's
last 60 %), with its standard error by the delta method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from deftrack_cli.model import FloatArray, IntArray
from deftrack_cli.observer.least_squares import DEFAULT_WINDOW_S, MIN_WINDOWS, sandwich_covariance, window_means

__all__ = ["HuntCrossleyFit", "equivalent_stiffness", "fit_hunt_crossley", "hunt_crossley_force"]

_EXPONENT_BOUNDS = (0.3, 4.0)
_MAX_SHIFT_M = 2e-3        # the rest-position shift stays within ± this
_WORKING_TAIL = 0.6        # the working point: median depth over this last fraction of the stretch
SHIFT_SIGNIFICANCE = 3.0   # a fitted rest-position shift is kept beyond this many standard errors
MAX_WINDOWS = 20_000       # longer stretches get longer windows (the optimiser's cost grows with them)


@dataclass(frozen=True)
class HuntCrossleyFit:
    """Result of :func:`fit_hunt_crossley`; NaN where the fit failed or is not identifiable.

    k, k_std : k [N/mⁿ] and its standard error
    exponent, exponent_std : n [-]
    damping, damping_std : λ [N·s/mⁿ⁺¹]
    rest_shift_m, rest_shift_std_m : e [m] (0 and 0 when not fitted): the fitted surface lies e
        deeper into the environment than the one δ was measured from
    working_deformation_m : δ_w, the median depth δ - e of the stretch's last 60 % [m]
    equivalent_stiffness_n_per_m, equivalent_stiffness_std_n_per_m : dF/dδ = n k δ_wⁿ⁻¹ [N/m]
    equivalent_damping_ns_per_m : λ δ_wⁿ [N·s/m]
    residual_rms_n : RMS residual of the window means [N] (compare with
        ``KelvinVoigtFit.window_residual_rms_n`` on the same stretch)
    samples, windows : samples and windows used; converged : the optimiser's verdict
    """

    k: float
    k_std: float
    exponent: float
    exponent_std: float
    damping: float
    damping_std: float
    rest_shift_m: float
    rest_shift_std_m: float
    working_deformation_m: float
    equivalent_stiffness_n_per_m: float
    equivalent_stiffness_std_n_per_m: float
    equivalent_damping_ns_per_m: float
    residual_rms_n: float
    samples: int
    windows: int
    converged: bool


def hunt_crossley_force(deformation_m: FloatArray, rate_m_s: FloatArray, k: float, exponent: float,
                        damping: float) -> FloatArray:
    """``k δⁿ + λ δⁿ δ̇`` for δ > 0, 0 elsewhere [N]; arrays (M,), δ [m], δ̇ [m/s]."""
    depth = np.maximum(np.asarray(deformation_m, dtype=np.float64), 0.0)
    power = depth ** exponent
    out: FloatArray = k * power + damping * power * np.asarray(rate_m_s, dtype=np.float64)
    return out


def equivalent_stiffness(deformation_m: FloatArray, k: float, exponent: float) -> FloatArray:
    """The Kelvin-Voigt-equivalent stiffness ``dF/dδ = n k δⁿ⁻¹`` at depths δ (M,) [m] -> [N/m]
    (NaN where δ <= 0)."""
    depth = np.asarray(deformation_m, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        out: FloatArray = np.where(depth > 0, exponent * k * np.abs(depth) ** (exponent - 1.0), np.nan)
    return out


def _nan(samples: int, windows: int) -> HuntCrossleyFit:
    nan = math.nan
    return HuntCrossleyFit(nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, samples, windows, False)


def fit_hunt_crossley(t_ns: IntArray, deformation_m: FloatArray, force_n: FloatArray, *,
                      fit_rest_shift: bool | None = None, window_s: float = DEFAULT_WINDOW_S) -> HuntCrossleyFit:
    """Fit ``f = k (δ - e)ⁿ + λ (δ - e)ⁿ δ̇`` to one stretch of samples by nonlinear least squares.

    Parameters
    ----------
    t_ns : (M,) int64 sorted stamps [ns] (wrench stamps)
    deformation_m : (M,) δ at those stamps, positive into the environment [m]
    force_n : (M,) force on the environment along the axis [N]
    fit_rest_shift : fit the rest-position shift e too (False: e = 0); None (default) fits it and
        keeps it only when it differs from zero by more than ``SHIFT_SIGNIFICANCE`` standard errors
        (else the fit is repeated with e = 0: n and e trade off against each other, and a shift the
        data do not call for would only widen the exponent's error, ±0.06 instead of ±0.004 on a
        simulated Kelvin-Voigt press)
    window_s : window of the means [s]; at least the stretch's length / ``MAX_WINDOWS``

    The fit starts from a straight line through log f against log δ, and is bounded to
    0.3 <= n <= 4, |e| <= 2 mm.  The exponent is identifiable only when the depth varies within
    the stretch (an approach, a change of the set-point): a hold at one depth gives a large
    ``exponent_std``.  Non-finite samples are ignored; too few windows give NaN (no exception).
    """
    if fit_rest_shift is None:
        shifted = fit_hunt_crossley(t_ns, deformation_m, force_n, fit_rest_shift=True, window_s=window_s)
        if abs(shifted.rest_shift_m) > SHIFT_SIGNIFICANCE * shifted.rest_shift_std_m or not shifted.converged:
            return shifted
        return fit_hunt_crossley(t_ns, deformation_m, force_n, fit_rest_shift=False, window_s=window_s)
    from scipy.optimize import least_squares

    if len(t_ns) > 1:
        window_s = max(window_s, float(t_ns[-1] - t_ns[0]) * 1e-9 / MAX_WINDOWS)
    means = window_means(t_ns, deformation_m, force_n, window_s=window_s)
    used, windows = int(np.count_nonzero(means.sample_window >= 0)), len(means.force_n)
    y, rate, f = means.deformation_m, means.rate_m_per_s, means.force_n
    params = 4 if fit_rest_shift else 3
    if windows < max(MIN_WINDOWS, params + 3):
        return _nan(used, windows)
    if not float(np.median(y)) > 0:  # mostly outside the body: no power law to fit (a wrong rest position / normal)
        return _nan(used, windows)
    # a first guess from the loaded windows: log f = log k + n log δ
    loaded = (y > 0) & (f > 0.05 * max(float(np.max(f)), 1e-12))
    if np.count_nonzero(loaded) < 4 or float(np.ptp(y[loaded])) <= 0:
        return _nan(used, windows)
    slope, intercept = np.polyfit(np.log(y[loaded]), np.log(f[loaded]), 1)
    n0 = float(np.clip(slope, 1.0, 2.5)) if np.isfinite(slope) else 1.0
    k0 = float(np.exp(np.mean(np.log(f[loaded]) - n0 * np.log(y[loaded]))))
    del intercept
    depth_scale = float(np.median(y[loaded]))
    # parameters scaled to order one: k as k δ_sⁿ [N], λ/k [s], e/δ_s
    k_unit = depth_scale ** n0

    def unpack(p: FloatArray) -> tuple[float, float, float, float]:
        return (float(p[0]) / k_unit, float(p[1]), float(p[2] * p[0]) / k_unit,
                float(p[3]) * depth_scale if fit_rest_shift else 0.0)

    def residual(p: FloatArray) -> FloatArray:
        k, n, lam, e = unpack(p)
        out: FloatArray = hunt_crossley_force(y - e, rate, k, n, lam) - f
        return out

    start = np.array([k0 * k_unit, n0, 0.0] + ([0.0] if fit_rest_shift else []))
    shift = _MAX_SHIFT_M / depth_scale
    lower = np.array([1e-9, _EXPONENT_BOUNDS[0], -10.0] + ([-shift] if fit_rest_shift else []))
    upper = np.array([np.inf, _EXPONENT_BOUNDS[1], 10.0] + ([shift] if fit_rest_shift else []))
    start = np.clip(start, lower + 1e-9, upper - 1e-9)
    try:
        result = least_squares(residual, start, bounds=(lower, upper), x_scale="jac", method="trf", max_nfev=400)
    except (ValueError, np.linalg.LinAlgError):
        return _nan(used, windows)
    p = result.x
    k, n, lam, e = unpack(p)
    jac = np.asarray(result.jac, dtype=np.float64)
    res = np.asarray(result.fun, dtype=np.float64)
    # the covariance of the natural parameters: Jacobian chained through the unpacking
    to_natural = np.zeros((params, params))
    to_natural[0, 0] = 1.0 / k_unit
    to_natural[1, 1] = 1.0
    to_natural[2, 0], to_natural[2, 2] = p[2] / k_unit, p[0] / k_unit
    if fit_rest_shift:
        to_natural[3, 3] = depth_scale
    normal = jac.T @ jac
    try:
        if not np.linalg.eigvalsh(normal)[0] > 1e-12 * np.linalg.eigvalsh(normal)[-1]:
            raise np.linalg.LinAlgError("singular")
        cov_scaled = sandwich_covariance(jac * res[:, None], res, normal)
    except np.linalg.LinAlgError:
        cov_scaled = np.full((params, params), np.nan)
    cov = to_natural @ cov_scaled @ to_natural.T
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    tail = slice(int((1.0 - _WORKING_TAIL) * windows), windows)
    depth_w = float(np.median(y[tail] - e))
    if depth_w > 0:
        eq = n * k * depth_w ** (n - 1.0)
        # gradient of n k δ_wⁿ⁻¹ with δ_w = δ_median - e
        grad = np.array([n * depth_w ** (n - 1.0), k * depth_w ** (n - 1.0) * (1.0 + n * math.log(depth_w)), 0.0]
                        + ([-n * (n - 1.0) * k * depth_w ** (n - 2.0)] if fit_rest_shift else []))
        eq_std = float(np.sqrt(max(float(grad @ cov @ grad), 0.0)))
        eq_damping = lam * depth_w ** n
    else:
        eq = eq_std = eq_damping = math.nan
    return HuntCrossleyFit(
        k=k, k_std=float(std[0]), exponent=n, exponent_std=float(std[1]), damping=lam, damping_std=float(std[2]),
        rest_shift_m=e, rest_shift_std_m=float(std[3]) if fit_rest_shift else 0.0, working_deformation_m=depth_w,
        equivalent_stiffness_n_per_m=eq, equivalent_stiffness_std_n_per_m=eq_std,
        equivalent_damping_ns_per_m=eq_damping, residual_rms_n=float(np.sqrt(np.mean(res ** 2))), samples=used,
        windows=windows, converged=bool(result.success))
