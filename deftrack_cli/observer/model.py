"""Readable numpy reference of the per-axis EKF of the paper, section II-C, eqs. (6)-(15).

One axis, augmented state (7) ``s = [Δx_e, K_e, D_e, f]`` (m, N/m, N·s/m, N), dynamics (8)::

    dΔx_e/dt = (f - K_e Δx_e + ν_x) / D_e,   dK_e/dt = ν_K,   dD_e/dt = ν_D,   df/dt = ν_f

A fifth component ``b`` [m] is the offset of the true rest position x_e,eq from the one the
contact detector located (constant, or a slow random walk); the position measurement is
``y = s_a (x_a - x̂_e,eq) = Δx_e + b`` so that the rest position is refined over the whole contact
(``b``'s prior spread 0 gives exactly the paper's four states).

Measurements are the deformation (from the measured position) and the force, each a scalar
update at its own timestamp.  Between samples the state follows (8) exactly (K_e, D_e, f held)
and the covariance follows the linearised (13) without its measurement term, integrated in
closed form over the exact interval (continuous-discrete EKF).  The measurement term of (13) is
applied as discrete Joseph-form updates at the sample times.

The Jacobian ``A_a`` (14) has a single non-zero row ``a``, so ``A^2 = a_0 A`` and
``expm(A t) = I + A φ(t)`` with ``φ(t) = (e^{a_0 t} - 1) / a_0``; the discrete process noise
``Q_d = ∫ Φ Q_c Φᵀ`` follows from the same identity.  This module is the reference the numba
kernel (:mod:`deftrack_cli.observer.kernel`) is tested against; it is slow and meant to be read.
"""

from __future__ import annotations

import math

import numpy as np

from deftrack_cli.model import FloatArray

N_STATE = 5
DEFORMATION, STIFFNESS, DAMPING, FORCE, OFFSET = 0, 1, 2, 3, 4
_SERIES_LIMIT = 0.1
_SERIES_TERMS = 14


def phi_integrals(a0_per_s: float, dt_s: float) -> tuple[float, float, float]:
    """``φ(dt)``, ``∫₀^dt φ`` and ``∫₀^dt φ²`` for ``φ(t) = (e^{a0 t} - 1)/a0``.

    Series expansions for small ``a0·dt`` avoid the cancellation of the closed forms.

    Returns
    -------
    phi_s, int_phi_s2, int_phi2_s3 : float
        In s, s², s³.
    """
    x = a0_per_s * dt_s
    if abs(x) < _SERIES_LIMIT:
        # φ/dt = Σ x^m/(m+1)!,  ∫φ/dt² = Σ x^m/(m+2)!,  ∫φ²/dt³ = Σ x^m (2^(m+2) - 2)/(m+3)!
        s0 = s1 = s2 = 0.0
        power = 1.0
        for m in range(_SERIES_TERMS):
            s0 += power / math.factorial(m + 1)
            s1 += power / math.factorial(m + 2)
            s2 += power * (2.0 ** (m + 2) - 2.0) / math.factorial(m + 3)
            power *= x
        return s0 * dt_s, s1 * dt_s**2, s2 * dt_s**3
    # overflow gives inf (as in the compiled kernel), not Python's OverflowError: the filter restarts
    e1 = math.expm1(x) if x < 709.0 else math.inf
    e2 = math.expm1(2.0 * x) if x < 354.0 else math.inf
    return ((e1 / x) * dt_s, (e1 - x) / (x * x) * (dt_s * dt_s),
            (0.5 * e2 - 2.0 * e1 + x) / (x * x * x) * (dt_s * dt_s * dt_s))


def dynamics_row(state: FloatArray) -> FloatArray:
    """Non-zero row of the Jacobian ``A_a`` of (8), eq. (14); shape (5,).

    ``a = [-K/D, -Δx/D, (K Δx - f)/D², 1/D, 0]`` (1/s, m/(N·s), ..., the offset b does not enter).
    """
    dx, k, d, f = state[:4]
    return np.array([-k / d, -dx / d, (k * dx - f) / (d * d), 1.0 / d, 0.0])


def process_density(state: FloatArray, psd: FloatArray, relative_stiffness: bool = False,
                    stiffness_floor: float = 0.0) -> FloatArray:
    """Continuous process-noise density ``G_a V G_aᵀ`` of eqs. (14)-(15), shape (5, 5).

    ``G_a = diag(1/D_e, 1, 1, 1, 1)``; ``psd = [ν_x (N²/s), ν_K ((N/m)²/s), ν_D ((N·s/m)²/s), ν_f (N²/s),
    ν_b (m²/s)]``.  With ``relative_stiffness`` the stiffness noise is multiplicative,
    ``dK_e/dt = K_e ν_K``, so ``G_a[1, 1] = K_e`` (eq. 14 evaluated at the estimate) and ν_K is in 1/s;
    ``stiffness_floor`` [N/m] bounds that factor from below (K̂_e at its projection bound is no trap).
    """
    g_k = max(state[STIFFNESS], stiffness_floor) if relative_stiffness else 1.0
    g = np.diag([1.0 / state[DAMPING], g_k, 1.0, 1.0, 1.0])
    out: FloatArray = g @ np.diag(psd) @ g.T
    return out


def predict(state: FloatArray, cov: FloatArray, dt_s: float, psd: FloatArray,
            relative_stiffness: bool = False, stiffness_floor: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """Propagate state (8) and covariance (13, without the measurement term) over ``dt_s``.

    Parameters
    ----------
    state : (5,) [m, N/m, N·s/m, N, m]
    cov : (5, 5)
    dt_s : float, s, >= 0
    psd : (5,) continuous noise densities, see :func:`process_density`
    relative_stiffness, stiffness_floor : multiplicative stiffness noise, see :func:`process_density`

    Returns
    -------
    state, cov : new arrays
    """
    if dt_s <= 0.0:
        return state.copy(), cov.copy()
    a = dynamics_row(state)
    phi, i1, i2 = phi_integrals(float(a[0]), dt_s)
    rate = (state[FORCE] - state[STIFFNESS] * state[DEFORMATION]) / state[DAMPING]
    new_state = state.copy()
    new_state[DEFORMATION] += rate * phi  # exact solution of (8) with K, D, f held
    big_a = np.zeros((N_STATE, N_STATE))
    big_a[0] = a
    transition = np.eye(N_STATE) + big_a * phi  # expm(A dt)
    qc = process_density(state, psd, relative_stiffness, stiffness_floor)
    qd = qc * dt_s + (big_a @ qc + qc @ big_a.T) * i1 + big_a @ qc @ big_a.T * i2
    new_cov = transition @ cov @ transition.T + qd
    new_cov = 0.5 * (new_cov + new_cov.T)
    return new_state, new_cov


def update(state: FloatArray, cov: FloatArray, z: float, index: int,
           variance: float) -> tuple[FloatArray, FloatArray, float]:
    """Scalar measurement update (Joseph form): ``index`` 0 is the position, 3 the force.

    The row of ``C_a`` is ``[1, 0, 0, 0, 1]`` for the position (y = Δx_e + b) and picks f for the
    force; ``R`` is the scalar ``variance`` (eq. 11 with H = 1).

    Returns
    -------
    state, cov, nis : new state and covariance, normalised innovation squared (dimensionless).
    """
    h = np.zeros(N_STATE)
    h[index] = 1.0
    if index == DEFORMATION:
        h[OFFSET] = 1.0
    innovation = z - float(h @ state)
    s = float(h @ cov @ h) + variance
    gain = cov @ h / s  # eq. (10) for a scalar measurement
    new_state = state + gain * innovation
    i_kh = np.eye(N_STATE) - np.outer(gain, h)
    new_cov = i_kh @ cov @ i_kh.T + variance * np.outer(gain, gain)
    new_cov = 0.5 * (new_cov + new_cov.T)
    return new_state, new_cov, innovation * innovation / s


def _ewma_weight(x: float) -> float:
    """``1 - e^(-x)``: seven series terms below x = 0.1, as the kernel (same rounding), expm1 above."""
    if x < 0.1:
        return x * (1.0 - x * (1.0 / 2.0 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x * (1.0 / 120.0 - x * (
            1.0 / 720.0 - x * (1.0 / 5040.0)))))))
    return -math.expm1(-x)


def adapt(state: FloatArray, cov: FloatArray, nis: float, is_pose: bool, dt_s: float, params: FloatArray,
          means: list[float]) -> FloatArray:
    """Step detection on the innovations (the kernel's ``adapt``); returns the new covariance.

    ``means`` = [short, long NIS mean, time since the update] for the position and then the force
    updates, then the hold time left [s]; updated in place.  When the short exponential mean of
    either kind (time constant ``params[17]``) exceeds ``params[16]`` times its long one
    (``params[18]``), P's stiffness variance is raised to at least ``(params[19] K̂_e)²`` and no
    other inflation follows for ``params[20]`` s: a change of K_e is followed quickly, a steady one
    keeps the small process noise.
    """
    if params[16] <= 0.0:
        return cov
    means[2] += dt_s
    means[5] += dt_s
    means[6] -= dt_s
    if not math.isfinite(nis):
        return cov
    j = 0 if is_pose else 3
    if means[j + 1] <= 0.0:
        means[j] = means[j + 1] = nis
    else:
        means[j] += (nis - means[j]) * _ewma_weight(means[j + 2] / params[17])
        means[j + 1] += (nis - means[j + 1]) * _ewma_weight(means[j + 2] / params[18])
    means[j + 2] = 0.0
    if means[6] > 0.0 or means[j] <= params[16] * means[j + 1]:
        return cov
    out = cov.copy()
    out[STIFFNESS, STIFFNESS] = max(out[STIFFNESS, STIFFNESS], (params[19] * max(state[STIFFNESS], params[15])) ** 2)
    means[0], means[3], means[6] = means[1], means[4], float(params[20])
    return out


def project(state: FloatArray, min_stiffness: float, min_damping: float) -> FloatArray:
    """Keep K_e and D_e positive (projection onto the feasible set)."""
    out = state.copy()
    out[STIFFNESS] = max(out[STIFFNESS], min_stiffness)
    out[DAMPING] = max(out[DAMPING], min_damping)
    return out


def healthy(state: FloatArray, cov: FloatArray) -> bool:
    """True when the state is finite and P symmetric PSD with a positive diagonal (b's may be 0)."""
    diag = np.diag(cov)
    if not (np.isfinite(state).all() and np.isfinite(cov).all() and (diag[:4] > 0.0).all() and diag[4] >= 0.0):
        return False
    if not np.allclose(cov, cov.T, rtol=1e-9, atol=1e-300):
        return False
    scale = np.sqrt(np.outer(diag, diag))
    corr = np.divide(cov, scale, out=np.zeros_like(cov), where=scale > 0)  # b fixed: its row is zero
    return bool(np.linalg.eigvalsh(0.5 * (corr + corr.T)).min() >= -1e-9)


def initial_covariance(params: FloatArray) -> FloatArray:
    """P at (re)start: measurement variances on Δx_e and f, prior spreads on K_e, D_e and b; (5, 5)."""
    return np.diag([params[0], params[8] ** 2, params[9] ** 2, params[1], params[12] ** 2])


def run_axis(t_ns: np.ndarray, kind: np.ndarray, z: FloatArray, active: np.ndarray, pose_row: np.ndarray,
             n_pose: int, params: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, np.ndarray]:
    """Reference twin of :func:`deftrack_cli.observer.kernel.run_axis` (same inputs and outputs)."""
    states = np.full((n_pose, N_STATE), np.nan)
    variances = np.full((n_pose, N_STATE), np.nan)
    nis = np.full(len(t_ns), np.nan)
    restarts = np.zeros(len(t_ns), dtype=np.int8)
    psd = np.array([*params[2:6], params[13]], dtype=np.float64)
    state = np.zeros(N_STATE)
    cov = np.zeros((N_STATE, N_STATE))
    running, last_x, last_f = False, None, None
    means = [0.0] * 7
    t_prev = 0
    for i in range(len(t_ns)):
        is_pose = int(kind[i]) == 0
        finite = bool(np.isfinite(z[i]))  # a NaN/inf sample is a missing measurement: predict only
        if is_pose and finite:
            last_x = float(z[i])
        elif finite:
            last_f = float(z[i])
        if not active[i]:
            running = False
            continue
        if not running:
            if last_x is not None and last_f is not None:
                state = np.array([last_x, params[6], params[7], last_f, 0.0])
                cov = initial_covariance(params)
                running, t_prev = True, int(t_ns[i])
                means = [0.0] * 7
                restarts[i] = 1
        else:
            dt_s = (int(t_ns[i]) - t_prev) * 1e-9
            state, cov = predict(state, cov, dt_s, psd, bool(params[14] > 0.5), float(params[15]))
            t_prev = int(t_ns[i])
            index, variance = (DEFORMATION, params[0]) if is_pose else (FORCE, params[1])
            if finite:
                state, cov, nis[i] = update(state, cov, float(z[i]), index, float(variance))
            state = project(state, float(params[10]), float(params[11]))
            cov = adapt(state, cov, float(nis[i]), is_pose, dt_s, params, means)
            if not healthy(state, cov):
                assert last_x is not None and last_f is not None
                state = np.array([last_x, params[6], params[7], last_f, 0.0])
                cov = initial_covariance(params)
                means = [0.0] * 7
                restarts[i], nis[i] = 2, np.nan
        if running and is_pose and pose_row[i] >= 0:
            states[pose_row[i]] = state
            variances[pose_row[i]] = np.diag(cov)
    return states, variances, nis, restarts
