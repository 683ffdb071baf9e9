"""Numba kernel of the per-axis EKF; the same mathematics as :mod:`deftrack_cli.observer.model`.

The algebra is unrolled using the single non-zero row of the Jacobian (see the reference's
docstring), so a step costs about a hundred flops.  ``run_axis_streams`` (what ``estimate`` runs)
and ``run_axis`` / ``run_axis_into`` process a whole run offline; ``run_online_rows`` is what
:class:`~deftrack_cli.observer.OnlineObserver` calls as samples arrive; all share :func:`_step`.

Inside the loops the filter lives in tuples of floats, not arrays: the state ``s = (Δx_e, K_e, D_e,
f, b)``, the upper triangle of P row by row ``p = (p00, p01, p02, p03, p04, p11, ..., p34, p44)``,
the step detector's means ``m`` and the parameters.  Arrays handed from one compiled function to
another are reference-counted with atomic instructions, which made two thirds of the hot loop;
tuples of floats stay in registers.  ``predict``, ``update``, ``healthy``, ... are array wrappers of
the same functions for tests and the step-by-step reference comparisons.

Parameter vector ``params`` (float64, length ``N_PARAMS``)::

    0 r_x   deformation measurement variance [m²]
    1 r_f   force measurement variance [N²]
    2 q_x   ν_x density [N²/s]          3 q_K  ν_K density [(N/m)²/s]
    4 q_D   ν_D density [(N·s/m)²/s]    5 q_f  ν_f density [N²/s]
    6 K0    initial stiffness [N/m]     7 D0   initial damping [N·s/m]
    8 sK0   initial stiffness std       9 sD0  initial damping std
    10 K_min  11 D_min  projection bounds
    12 sB0  initial std of the rest-position offset b [m] (0: rest position fixed, the paper's 4 states)
    13 q_B  random-walk density of b [m²/s]
    14 rel  1.0: ν_K is relative (dK/dt = K ν_K, G_a[1,1] = K of eq. 14, q_K in 1/s); 0.0: absolute
    15 K_floor  relative noise: G_a[1,1] = max(K, K_floor), so K_e near its bound is not a trap [N/m]
    16 a_ratio  step detection: a short-window NIS mean this many times the long-window one
                inflates P's stiffness variance (0: off, the paper's filter)
    17 a_short  18 a_long  time constants of the two NIS means [s]
    19 a_frac   the stiffness variance is raised to at least (a_frac K)²
    20 a_hold   no new inflation for this long after one [s]

The state carries a fifth component ``b``, the offset of the true rest position from the one
:mod:`deftrack_cli.contact` located, so that the position measurement is ``y = Δx_e + b``: the rest
position is refined over the whole contact instead of only its first stretch.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

N_PARAMS = 21
N = 5
EVENT_POSE = 0
EVENT_WRENCH = 1
RESTART_NONE = 0
RESTART_CONTACT = 1
RESTART_BREAKDOWN = 2
_SERIES_LIMIT = 0.1
_SERIES_TERMS = 14
# series coefficients of φ/dt, ∫φ/dt², ∫φ²/dt³ (see the reference): 1/(m+1)!, 1/(m+2)!, (2^(m+2) - 2)/(m+3)!
# (tuples of floats: compile-time constants of the kernel)
_PHI_C0 = tuple(1.0 / math.factorial(m + 1) for m in range(_SERIES_TERMS))
_PHI_C1 = tuple(1.0 / math.factorial(m + 2) for m in range(_SERIES_TERMS))
_PHI_C2 = tuple((2.0 ** (m + 2) - 2.0) / math.factorial(m + 3) for m in range(_SERIES_TERMS))
_ZERO_MEANS = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True, inline="always")
def _series14(c: Any, x: float, x2: float, x4: float, x8: float) -> float:  # pragma: no cover - compiled
    """Σ_{m<14} c[m] x^m by Estrin's scheme (``c`` a tuple of 14 floats; x2, x4, x8 the powers of x)."""
    r0 = (c[0] + c[1] * x) + (c[2] + c[3] * x) * x2
    r1 = (c[4] + c[5] * x) + (c[6] + c[7] * x) * x2
    r2 = (c[8] + c[9] * x) + (c[10] + c[11] * x) * x2
    r3 = c[12] + c[13] * x
    total: float = (r0 + r1 * x4) + (r2 + r3 * x4) * x8
    return total


@njit(cache=True, inline="always")
def phi_integrals(a0: float, dt: float) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """φ(dt), ∫φ, ∫φ² for φ(t) = (e^{a0 t} - 1)/a0 (see the reference)."""
    x = a0 * dt
    if abs(x) < _SERIES_LIMIT:
        # Estrin's scheme on precomputed coefficients: no divisions, and a dependency chain of four
        # multiply-adds instead of Horner's fourteen (the predict step waited on it)
        x2 = x * x
        x4 = x2 * x2
        x8 = x4 * x4
        return (_series14(_PHI_C0, x, x2, x4, x8) * dt, _series14(_PHI_C1, x, x2, x4, x8) * dt * dt,
                _series14(_PHI_C2, x, x2, x4, x8) * dt * dt * dt)
    e1 = math.expm1(x)
    e2 = math.expm1(2.0 * x)
    return (e1 / x) * dt, (e1 - x) / (x * x) * dt * dt, (0.5 * e2 - 2.0 * e1 + x) / (x * x * x) * dt * dt * dt


@njit(cache=True, inline="always")
def _params_tuple(params: Any) -> Any:  # pragma: no cover - compiled
    """The (N_PARAMS,) parameter array as a tuple of floats (read once per call of a driver)."""
    return (params[0], params[1], params[2], params[3], params[4], params[5], params[6], params[7], params[8],
            params[9], params[10], params[11], params[12], params[13], params[14], params[15], params[16],
            params[17], params[18], params[19], params[20])


@njit(cache=True, inline="always")
def _load(state: Any, cov: Any) -> Any:  # pragma: no cover - compiled
    """(state tuple, upper-triangle tuple) of the arrays ``state`` (N,) and ``cov`` (N, N)."""
    s = (state[0], state[1], state[2], state[3], state[4])
    p = (cov[0, 0], cov[0, 1], cov[0, 2], cov[0, 3], cov[0, 4], cov[1, 1], cov[1, 2], cov[1, 3], cov[1, 4],
         cov[2, 2], cov[2, 3], cov[2, 4], cov[3, 3], cov[3, 4], cov[4, 4])
    return s, p


@njit(cache=True, inline="always")
def _store(s: Any, p: Any, state: Any, cov: Any) -> None:  # pragma: no cover - compiled
    """Write the tuples back into ``state`` (N,) and both triangles of ``cov`` (N, N)."""
    for i in range(N):
        state[i] = s[i]
    k = 0
    for i in range(N):
        for j in range(i, N):
            cov[i, j] = p[k]
            cov[j, i] = p[k]
            k += 1


@njit(cache=True, inline="always")
def _predict(s: Any, p: Any, dt: float, prm: Any) -> Any:  # pragma: no cover - compiled
    """State by the exact solution of (8), covariance by (13) without measurement term; returns (s, p).

    Φ = I + e0 aᵀ φ touches row and column 0 only; Q_d = Q_c dt + (A Q_c + Q_c Aᵀ) ∫φ + A Q_c Aᵀ ∫φ²
    with A = e0 aᵀ, a = [-K/D, -Δx/D, (K Δx - f)/D², 1/D, 0] (eq. 14).
    """
    if dt <= 0.0:
        return s, p
    dx, k, d, f, b = s
    p00, p01, p02, p03, p04, p11, p12, p13, p14, p22, p23, p24, p33, p34, p44 = p
    a3 = 1.0 / d  # one division: the loop is bound by them
    a0 = -k * a3
    a1 = -dx * a3
    a2 = (k * dx - f) * (a3 * a3)
    phi, i1, i2 = phi_integrals(a0, dt)
    q0 = prm[2] * (a3 * a3)
    k_noise = max(k, prm[15])
    q1 = prm[3] * (k_noise * k_noise if prm[14] > 0.5 else 1.0)
    q2 = prm[4]
    q3 = prm[5]
    q4 = prm[13]
    # v = P a (a4 = 0)
    v0 = p00 * a0 + p01 * a1 + p02 * a2 + p03 * a3
    v1 = p01 * a0 + p11 * a1 + p12 * a2 + p13 * a3
    v2 = p02 * a0 + p12 * a1 + p22 * a2 + p23 * a3
    v3 = p03 * a0 + p13 * a1 + p23 * a2 + p33 * a3
    v4 = p04 * a0 + p14 * a1 + p24 * a2 + p34 * a3
    av = a0 * v0 + a1 * v1 + a2 * v2 + a3 * v3
    aqa = a0 * a0 * q0 + a1 * a1 * q1 + a2 * a2 * q2 + a3 * a3 * q3
    s_new = (dx + (f - k * dx) * a3 * phi, k, d, f, b)
    p_new = (p00 + (2.0 * phi * v0 + phi * phi * av + q0 * dt + 2.0 * i1 * a0 * q0 + i2 * aqa),
             p01 + (phi * v1 + i1 * a1 * q1), p02 + (phi * v2 + i1 * a2 * q2), p03 + (phi * v3 + i1 * a3 * q3),
             p04 + phi * v4,
             p11 + q1 * dt, p12, p13, p14,
             p22 + q2 * dt, p23, p24,
             p33 + q3 * dt, p34,
             p44 + q4 * dt)
    return s_new, p_new


@njit(cache=True, inline="always")
def _update(s: Any, p: Any, z: float, is_pose: bool, variance: float) -> Any:  # pragma: no cover - compiled
    """Scalar Joseph-form update with the position (y = Δx_e + b) or the force; returns (s, p, NIS).

    With Ph = P h, S = hᵀPh + r and any gain g, the Joseph form is
    (I - g hᵀ) P (I - g hᵀ)ᵀ + r g gᵀ = P - g (Ph)ᵀ - (Ph) gᵀ + S g gᵀ: symmetric term by term.
    """
    dx, k, d, f, b = s
    p00, p01, p02, p03, p04, p11, p12, p13, p14, p22, p23, p24, p33, p34, p44 = p
    if is_pose:  # h = e0 + e4
        ph0 = p00 + p04
        ph1 = p01 + p14
        ph2 = p02 + p24
        ph3 = p03 + p34
        ph4 = p04 + p44
        s_ = variance + (ph0 + ph4)
        innovation = z - dx - b
    else:  # h = e3
        ph0 = p03
        ph1 = p13
        ph2 = p23
        ph3 = p33
        ph4 = p34
        s_ = variance + ph3
        innovation = z - f
    inv_s = 1.0 / s_
    g0 = ph0 * inv_s
    g1 = ph1 * inv_s
    g2 = ph2 * inv_s
    g3 = ph3 * inv_s
    g4 = ph4 * inv_s
    s_new = (dx + g0 * innovation, k + g1 * innovation, d + g2 * innovation, f + g3 * innovation,
             b + g4 * innovation)
    p_new = (
        p00 + (s_ * g0 * g0 - 2.0 * g0 * ph0),
        p01 + (s_ * g0 * g1 - g0 * ph1 - ph0 * g1),
        p02 + (s_ * g0 * g2 - g0 * ph2 - ph0 * g2),
        p03 + (s_ * g0 * g3 - g0 * ph3 - ph0 * g3),
        p04 + (s_ * g0 * g4 - g0 * ph4 - ph0 * g4),
        p11 + (s_ * g1 * g1 - 2.0 * g1 * ph1),
        p12 + (s_ * g1 * g2 - g1 * ph2 - ph1 * g2),
        p13 + (s_ * g1 * g3 - g1 * ph3 - ph1 * g3),
        p14 + (s_ * g1 * g4 - g1 * ph4 - ph1 * g4),
        p22 + (s_ * g2 * g2 - 2.0 * g2 * ph2),
        p23 + (s_ * g2 * g3 - g2 * ph3 - ph2 * g3),
        p24 + (s_ * g2 * g4 - g2 * ph4 - ph2 * g4),
        p33 + (s_ * g3 * g3 - 2.0 * g3 * ph3),
        p34 + (s_ * g3 * g4 - g3 * ph4 - ph3 * g4),
        p44 + (s_ * g4 * g4 - 2.0 * g4 * ph4),
    )
    return s_new, p_new, innovation * innovation * inv_s


@njit(cache=True, inline="always")
def ewma_weight(x: float) -> float:  # pragma: no cover - compiled
    """1 - e^(-x), the weight of a new sample in an exponential mean after x time constants.

    Seven series terms below x = 0.1 (relative error < 3e-12; a sample every 1-2 ms against 20 ms
    and 1 s means is always there), ``expm1`` above: the hot loop calls it twice per update.
    """
    if x < 0.1:
        return x * (1.0 - x * (1.0 / 2.0 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x * (1.0 / 120.0 - x * (
            1.0 / 720.0 - x * (1.0 / 5040.0)))))))
    return -math.expm1(-x)


@njit(cache=True, inline="always")
def _adapt(s: Any, p: Any, nis: float, is_pose: bool, dt: float, prm: Any, m: Any) -> Any:  # pragma: no cover
    """Step detection on the innovations; returns (p, m, inflated).

    ``m`` (7 floats) carries, for the position and then the force updates, the short and long
    exponential means of their NIS and the time since their last update [s], then the hold time
    left [s].  A change of K_e makes the model's predictions wrong for a while: the short mean of
    either kind rises well above its long one (the filter's usual consistency for that kind), and
    the stiffness variance is raised so that K̂_e moves quickly; a steady K_e keeps its small
    process noise.  Called after every event (``nis`` NaN when there was no update).
    """
    if prm[16] <= 0.0:
        return p, m, False
    short_x, long_x, age_x, short_f, long_f, age_f, hold = m
    age_x += dt
    age_f += dt
    hold -= dt
    if not math.isfinite(nis):
        return p, (short_x, long_x, age_x, short_f, long_f, age_f, hold), False
    if is_pose:
        if long_x <= 0.0:  # first update of this kind after a (re)start
            short_x = nis
            long_x = nis
        else:
            short_x += (nis - short_x) * ewma_weight(age_x / prm[17])
            long_x += (nis - long_x) * ewma_weight(age_x / prm[18])
        age_x = 0.0
        short, long = short_x, long_x
    else:
        if long_f <= 0.0:
            short_f = nis
            long_f = nis
        else:
            short_f += (nis - short_f) * ewma_weight(age_f / prm[17])
            long_f += (nis - long_f) * ewma_weight(age_f / prm[18])
        age_f = 0.0
        short, long = short_f, long_f
    if hold > 0.0 or short <= prm[16] * long:
        return p, (short_x, long_x, age_x, short_f, long_f, age_f, hold), False
    floor = prm[19] * max(s[1], prm[15])
    p11 = max(p[5], floor * floor)
    p = (p[0], p[1], p[2], p[3], p[4], p11, p[6], p[7], p[8], p[9], p[10], p[11], p[12], p[13], p[14])
    return p, (long_x, long_x, age_x, long_f, long_f, age_f, prm[20]), True


@njit(cache=True, inline="always")
def _project(s: Any, prm: Any) -> Any:  # pragma: no cover - compiled
    """Keep K_e and D_e above their bounds."""
    return (s[0], max(s[1], prm[10]), max(s[2], prm[11]), s[3], s[4])


@njit(cache=True, inline="always")
def _healthy(s: Any, p: Any) -> bool:  # pragma: no cover - compiled
    """Finite state and P, P positive semi-definite with positive variances (b's may be 0).

    PSD by a tolerant LDLᵀ factorisation written out on scalars: a pivot below -1e-9 of its
    diagonal entry fails; a zero pivot (b fixed) must have a zero column below it.
    """
    dx, k, d, f, b = s
    p00, p01, p02, p03, p04, p11, p12, p13, p14, p22, p23, p24, p33, p34, p44 = p
    # written out: a loop over a tuple indexes it at run time, through a copy on the stack
    if not (math.isfinite(dx) and math.isfinite(k) and math.isfinite(d) and math.isfinite(f)
            and math.isfinite(b) and math.isfinite(p00) and math.isfinite(p01) and math.isfinite(p02)
            and math.isfinite(p03) and math.isfinite(p04) and math.isfinite(p11) and math.isfinite(p12)
            and math.isfinite(p13) and math.isfinite(p14) and math.isfinite(p22) and math.isfinite(p23)
            and math.isfinite(p24) and math.isfinite(p33) and math.isfinite(p34) and math.isfinite(p44)):
        return False
    if not (p00 > 0.0 and p11 > 0.0 and p22 > 0.0 and p33 > 0.0 and p44 >= 0.0):
        return False
    acc = p00
    if acc < -1e-9 * p00:
        return False
    d0 = acc if acc > 1e-12 * p00 else 0.0
    inv_d0 = 1.0 / d0 if d0 > 0.0 else 0.0
    acc = p01
    if d0 > 0.0:
        l10 = acc * inv_d0
    elif abs(acc) > 1e-9 * math.sqrt(p11 * p00) + 1e-300:
        return False
    else:
        l10 = 0.0
    acc = p02
    if d0 > 0.0:
        l20 = acc * inv_d0
    elif abs(acc) > 1e-9 * math.sqrt(p22 * p00) + 1e-300:
        return False
    else:
        l20 = 0.0
    acc = p03
    if d0 > 0.0:
        l30 = acc * inv_d0
    elif abs(acc) > 1e-9 * math.sqrt(p33 * p00) + 1e-300:
        return False
    else:
        l30 = 0.0
    acc = p04
    if d0 > 0.0:
        l40 = acc * inv_d0
    elif abs(acc) > 1e-9 * math.sqrt(p44 * p00) + 1e-300:
        return False
    else:
        l40 = 0.0
    acc = p11 - l10 * l10 * d0
    if acc < -1e-9 * p11:
        return False
    d1 = acc if acc > 1e-12 * p11 else 0.0
    inv_d1 = 1.0 / d1 if d1 > 0.0 else 0.0
    acc = p12 - l20 * l10 * d0
    if d1 > 0.0:
        l21 = acc * inv_d1
    elif abs(acc) > 1e-9 * math.sqrt(p22 * p11) + 1e-300:
        return False
    else:
        l21 = 0.0
    acc = p13 - l30 * l10 * d0
    if d1 > 0.0:
        l31 = acc * inv_d1
    elif abs(acc) > 1e-9 * math.sqrt(p33 * p11) + 1e-300:
        return False
    else:
        l31 = 0.0
    acc = p14 - l40 * l10 * d0
    if d1 > 0.0:
        l41 = acc * inv_d1
    elif abs(acc) > 1e-9 * math.sqrt(p44 * p11) + 1e-300:
        return False
    else:
        l41 = 0.0
    acc = p22 - l20 * l20 * d0 - l21 * l21 * d1
    if acc < -1e-9 * p22:
        return False
    d2 = acc if acc > 1e-12 * p22 else 0.0
    inv_d2 = 1.0 / d2 if d2 > 0.0 else 0.0
    acc = p23 - l30 * l20 * d0 - l31 * l21 * d1
    if d2 > 0.0:
        l32 = acc * inv_d2
    elif abs(acc) > 1e-9 * math.sqrt(p33 * p22) + 1e-300:
        return False
    else:
        l32 = 0.0
    acc = p24 - l40 * l20 * d0 - l41 * l21 * d1
    if d2 > 0.0:
        l42 = acc * inv_d2
    elif abs(acc) > 1e-9 * math.sqrt(p44 * p22) + 1e-300:
        return False
    else:
        l42 = 0.0
    acc = p33 - l30 * l30 * d0 - l31 * l31 * d1 - l32 * l32 * d2
    if acc < -1e-9 * p33:
        return False
    d3 = acc if acc > 1e-12 * p33 else 0.0
    inv_d3 = 1.0 / d3 if d3 > 0.0 else 0.0
    acc = p34 - l40 * l30 * d0 - l41 * l31 * d1 - l42 * l32 * d2
    if d3 > 0.0:
        l43 = acc * inv_d3
    elif abs(acc) > 1e-9 * math.sqrt(p44 * p33) + 1e-300:
        return False
    else:
        l43 = 0.0
    acc = p44 - l40 * l40 * d0 - l41 * l41 * d1 - l42 * l42 * d2 - l43 * l43 * d3
    ok: bool = acc >= -1e-9 * p44
    return ok


@njit(cache=True, inline="always")
def _initial(deformation: float, force: float, prm: Any) -> Any:  # pragma: no cover - compiled
    """(s, p) at contact from the latest deformation and force samples (b = 0)."""
    s = (deformation, prm[6], prm[7], force, 0.0)
    p = (prm[0], 0.0, 0.0, 0.0, 0.0, prm[8] * prm[8], 0.0, 0.0, 0.0, prm[9] * prm[9], 0.0, 0.0, prm[1], 0.0,
         prm[12] * prm[12])
    return s, p


@njit(cache=True, inline="always")
def _step(s: Any, p: Any, m: Any, dt: float, z: float, finite: bool, is_pose: bool, last_x: float,
          last_f: float, prm: Any) -> Any:  # pragma: no cover - compiled
    """One step of the running filter, the same in every driver: (8) and (13) over ``dt``, the update
    with ``z`` when finite, projection, step detection and the health check; a numerical breakdown
    restarts from the latest deformation and force.  Returns (s, p, m, NIS or NaN, restarted)."""
    s, p = _predict(s, p, dt, prm)
    nis = np.nan
    if finite:
        s, p, nis = _update(s, p, z, is_pose, prm[0] if is_pose else prm[1])
    s = _project(s, prm)
    p, m, _ = _adapt(s, p, nis, is_pose, dt if dt > 0.0 else 0.0, prm, m)
    if not _healthy(s, p):
        s, p = _initial(last_x, last_f, prm)
        return s, p, _ZERO_MEANS, np.nan, True
    return s, p, m, nis, False


# array wrappers (tests, the step-by-step comparison with the reference)


@njit(cache=True)
def predict(state: Any, cov: Any, dt: float, params: Any) -> None:  # pragma: no cover - compiled
    """In place: state by the exact solution of (8), covariance by (13) without measurement term."""
    s, p = _load(state, cov)
    s, p = _predict(s, p, dt, _params_tuple(params))
    _store(s, p, state, cov)


@njit(cache=True)
def update(state: Any, cov: Any, z: float, index: int, variance: float) -> float:  # pragma: no cover
    """In place scalar Joseph-form update; ``index`` 0: position (y = Δx_e + b), 3: force. Returns the NIS."""
    s, p = _load(state, cov)
    s, p, nis = _update(s, p, z, index == 0, variance)
    _store(s, p, state, cov)
    out: float = nis
    return out


@njit(cache=True)
def adapt(state: Any, cov: Any, nis: float, is_pose: bool, dt: float, params: Any,
          means: Any) -> bool:  # pragma: no cover - compiled
    """In place: step detection (:func:`_adapt`) with ``means`` (7,); True when P was inflated."""
    s, p = _load(state, cov)
    m = (means[0], means[1], means[2], means[3], means[4], means[5], means[6])
    p, m, inflated = _adapt(s, p, nis, is_pose, dt, _params_tuple(params), m)
    _store(s, p, state, cov)
    for i in range(7):
        means[i] = m[i]
    out: bool = inflated
    return out


@njit(cache=True)
def project(state: Any, params: Any) -> None:  # pragma: no cover - compiled
    """In place: keep K_e and D_e above their bounds."""
    s = _project((state[0], state[1], state[2], state[3], state[4]), _params_tuple(params))
    for i in range(N):
        state[i] = s[i]


@njit(cache=True)
def healthy(state: Any, cov: Any) -> bool:  # pragma: no cover - compiled
    """Finite state, P symmetric positive semi-definite with positive variances (b's may be 0)."""
    for i in range(N):
        for j in range(i + 1, N):
            if cov[i, j] != cov[j, i]:
                return False
    s, p = _load(state, cov)
    ok: bool = _healthy(s, p)
    return ok


@njit(cache=True)
def initialise(state: Any, cov: Any, deformation: float, force: float, params: Any) -> None:  # pragma: no cover
    """Start the filter at contact from the latest deformation and force samples (b = 0)."""
    s, p = _initial(deformation, force, _params_tuple(params))
    _store(s, p, state, cov)


@njit(cache=True)
def run_axis(t_ns: Any, kind: Any, z: Any, active: Any, pose_row: Any, n_pose: int,
             params: Any) -> tuple[Any, Any, Any, Any]:  # pragma: no cover - compiled
    """Run one axis over a merged, time-ordered event sequence (allocating :func:`run_axis_into`).

    Parameters
    ----------
    t_ns : (M,) int64, non-decreasing
    kind : (M,) int8, EVENT_POSE (z is a deformation, m) or EVENT_WRENCH (z is a force, N)
    z : (M,) float64; NaN/inf are missing measurements
    active : (M,) bool, True inside contact; a False->True edge (re)starts the filter
    pose_row : (M,) int64, row of the pose output written after a pose event (-1 otherwise)
    params : (N_PARAMS,) float64

    Returns
    -------
    states : (n_pose, 5) posterior state [Δx_e, K_e, D_e, f, b] after each pose sample, NaN when inactive
    variances : (n_pose, 5) diagonal of P for K_e and D_e (columns 1 and 2; the others NaN)
    nis : (M,) NaN where no update was made
    restarts : (M,) int8 RESTART_* codes
    """
    m_events = t_ns.shape[0]
    states = np.full((n_pose, N), np.nan)
    variances = np.full((n_pose, N), np.nan)
    nis = np.empty(m_events)
    restarts = np.empty(m_events, dtype=np.int8)
    run_axis_into(t_ns, kind, z, active, pose_row, params, states[:, 0], states[:, 1], states[:, 2], states[:, 3],
                  states[:, 4], variances[:, 1], variances[:, 2], nis, restarts)
    return states, variances, nis, restarts


@njit(cache=True, nogil=True)
def run_axis_into(t_ns: Any, kind: Any, z: Any, active: Any, pose_row: Any, params: Any, out_x: Any, out_k: Any,
                  out_d: Any, out_f: Any, out_b: Any, var_k: Any, var_d: Any, nis: Any,
                  restarts: Any) -> None:  # pragma: no cover - compiled
    """:func:`run_axis` writing into caller-owned arrays (no (n_pose, 5) temporaries on long logs).

    ``out_x .. out_b`` : (n_pose,) state components after each pose sample, ``var_k``, ``var_d`` :
    (n_pose,) their variances; rows are written only while the filter runs (fill them with NaN
    first).  ``nis`` (M,) and ``restarts`` (M,) are overwritten entirely.
    """
    m_events = t_ns.shape[0]
    for i in range(m_events):
        nis[i] = np.nan
        restarts[i] = RESTART_NONE
    prm = _params_tuple(params)
    s = (0.0, 0.0, 0.0, 0.0, 0.0)
    p = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    m = _ZERO_MEANS  # the step detector's NIS means, update ages and hold time, reset at each (re)start
    running = False
    have_x = False
    have_f = False
    last_x = 0.0
    last_f = 0.0
    t_prev = 0
    for i in range(m_events):
        is_pose = kind[i] == EVENT_POSE
        finite = math.isfinite(z[i])  # a NaN/inf sample is a missing measurement: predict only
        if is_pose and finite:
            last_x = z[i]
            have_x = True
        elif finite:
            last_f = z[i]
            have_f = True
        if not active[i]:
            running = False
            continue
        if not running:
            if have_x and have_f:
                s, p = _initial(last_x, last_f, prm)
                m = _ZERO_MEANS
                running = True
                t_prev = t_ns[i]
                restarts[i] = RESTART_CONTACT
        else:
            dt = (t_ns[i] - t_prev) * 1e-9
            t_prev = t_ns[i]
            s, p, m, nis[i], broke = _step(s, p, m, dt, z[i], finite, is_pose, last_x, last_f, prm)
            if broke:
                restarts[i] = RESTART_BREAKDOWN
        if running and is_pose and pose_row[i] >= 0:
            r = pose_row[i]
            out_x[r] = s[0]
            out_k[r] = s[1]
            out_d[r] = s[2]
            out_f[r] = s[3]
            out_b[r] = s[4]
            var_k[r] = p[5]
            var_d[r] = p[9]


@njit(cache=True, nogil=True)
def run_axis_streams(pose_t_ns: Any, position_m: Any, rest_m: float, position_sign: float, wrench_t_ns: Any,
                     force_n: Any, bias_n: float, force_scale: float, window_start_ns: Any, window_end_ns: Any,
                     params: Any, pose_rows: Any, out_x: Any, out_k: Any, out_d: Any, out_f: Any, out_b: Any,
                     var_k: Any, var_d: Any, nis_pose: Any, nis_wrench: Any, restarts_pose: Any,
                     restarts_wrench: Any) -> None:  # pragma: no cover - compiled
    """:func:`run_axis_into` on the pose and wrench streams themselves, merged on the fly.

    The same events in the same order as :func:`deftrack_cli.observer.merge_events` (a pose first on
    equal stamps) and the same steps as :func:`run_axis_into` (a test compares them), without the
    (M,) merged arrays, which an hour at 1 kHz makes ~0.5 GB of.  The loop body is written out
    again rather than shared through a helper: carrying the filter's flags in an array made the
    hour-long run 60 % slower.

    Parameters
    ----------
    pose_t_ns : (P,) int64 sorted; position_m : (P,) measured position along the axis [m]
    rest_m, position_sign : deformation z = (position - rest) * sign (eq. 6's Δx_e)
    wrench_t_ns : (W,) int64 sorted; force_n : (W,) logged force along the axis [N]
    bias_n, force_scale : force on the environment z = (force - bias) * scale
    window_start_ns, window_end_ns : (K,) int64 contact windows [start, end): the filter runs inside them
    params : (N_PARAMS,) float64
    pose_rows : (P,) int64 output row of each pose sample, or empty for row = sample index
    out_x .. var_d : as :func:`run_axis_into` (rows written only while the filter runs)
    nis_pose (P,), nis_wrench (W,) : NIS of each update, NaN where none was made (overwritten)
    restarts_pose (P,), restarts_wrench (W,) : int8 RESTART_* code of each sample (overwritten)
    """
    prm = _params_tuple(params)
    s = (0.0, 0.0, 0.0, 0.0, 0.0)
    p = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    m = _ZERO_MEANS  # the step detector's NIS means, update ages and hold time, reset at each (re)start
    running = False
    have_x = False
    have_f = False
    last_x = 0.0
    last_f = 0.0
    t_prev = 0
    n_pose = pose_t_ns.shape[0]
    n_wrench = wrench_t_ns.shape[0]
    identity = pose_rows.shape[0] == 0
    ip = 0
    iw = 0
    while ip < n_pose or iw < n_wrench:
        is_pose = iw >= n_wrench or (ip < n_pose and pose_t_ns[ip] <= wrench_t_ns[iw])
        if is_pose:
            t = pose_t_ns[ip]
            z = (position_m[ip] - rest_m) * position_sign
        else:
            t = wrench_t_ns[iw]
            z = (force_n[iw] - bias_n) * force_scale
        active = False
        for k in range(window_start_ns.shape[0]):
            if window_start_ns[k] <= t < window_end_ns[k]:
                active = True
                break
        finite = math.isfinite(z)  # a NaN/inf sample is a missing measurement: predict only
        if is_pose and finite:
            last_x = z
            have_x = True
        elif finite:
            last_f = z
            have_f = True
        code = RESTART_NONE
        nis = np.nan
        if not active:
            running = False
        elif not running:
            if have_x and have_f:
                s, p = _initial(last_x, last_f, prm)
                m = _ZERO_MEANS
                running = True
                t_prev = t
                code = RESTART_CONTACT
        else:
            dt = (t - t_prev) * 1e-9
            t_prev = t
            s, p, m, nis, broke = _step(s, p, m, dt, z, finite, is_pose, last_x, last_f, prm)
            if broke:
                code = RESTART_BREAKDOWN
        if is_pose:
            nis_pose[ip] = nis
            restarts_pose[ip] = code
            if running:
                r = ip if identity else pose_rows[ip]
                out_x[r] = s[0]
                out_k[r] = s[1]
                out_d[r] = s[2]
                out_f[r] = s[3]
                out_b[r] = s[4]
                var_k[r] = p[5]
                var_d[r] = p[9]
            ip += 1
        else:
            nis_wrench[iw] = nis
            restarts_wrench[iw] = code
            iw += 1


@njit(cache=True)
def run_online_rows(t_ns: Any, position_m: Any, position_valid: Any, force_n: Any, force_valid: Any, start: int,
                    stop: int, axis: int, geometry: Any, t0_ns: int, state: Any, cov: Any, params: Any, clock: Any,
                    last: Any, restarts: Any) -> int:  # pragma: no cover - compiled
    """Rows of samples through one axis of the online filter, exactly as one step per sample.

    The step-wise form of :class:`~deftrack_cli.observer.OnlineObserver`: each row holds a pose
    sample, then a wrench sample, at the same stamp (either may be absent); a sample with a
    non-finite component on any axis is skipped (a missing measurement).  The filter starts at the
    first sample at or after ``t0_ns`` once a deformation and a force are known, then predicts over
    each interval, updates with the sample and restarts after a numerical breakdown.

    Parameters
    ----------
    t_ns : (R,) int64 stamps; rows ``start`` to ``stop - 1`` are used
    position_m : (R, >=3) measured position [m]; position_valid : (R,) bool, a pose sample in the row
    force_n : (R, >=3) logged force [N]; force_valid : (R,) bool, a wrench sample in the row
    axis : the axis (column) filtered
    geometry : (4,) rest position [m], deformation sign, force bias [N], force scale:
        z = (position - rest) * sign and (force - bias) * scale (ContactGeometry's conversions)
    t0_ns : earliest start of the filter
    state : (N,), cov : (N, N) the filter, carried from call to call (updated in place)
    params : (N_PARAMS,)
    clock : (4,) int64 carried: running, have deformation, have force, previous stamp
    last : (9,) float64 carried: latest deformation [m] and force [N] (what a restart starts from),
        then the step detector's means (:func:`_adapt`)
    restarts : (R - start, 2) int8 RESTART_* code of each row's pose and wrench sample (written)

    Returns the number of samples with a restart.
    """
    prm = _params_tuple(params)
    s, p = _load(state, cov)
    m = (last[2], last[3], last[4], last[5], last[6], last[7], last[8])
    count = 0
    for r in range(start, stop):
        for pose in (True, False):
            out = r - start
            restarts[out, 0 if pose else 1] = RESTART_NONE
            if pose:
                if not position_valid[r]:
                    continue
                if not (math.isfinite(position_m[r, 0]) and math.isfinite(position_m[r, 1])
                        and math.isfinite(position_m[r, 2])):
                    continue
                z = (position_m[r, axis] - geometry[0]) * geometry[1]
                last[0] = z
                clock[1] = 1
            else:
                if not force_valid[r]:
                    continue
                if not (math.isfinite(force_n[r, 0]) and math.isfinite(force_n[r, 1])
                        and math.isfinite(force_n[r, 2])):
                    continue
                z = (force_n[r, axis] - geometry[2]) * geometry[3]
                last[1] = z
                clock[2] = 1
            t = t_ns[r]
            if t < t0_ns or clock[1] == 0 or clock[2] == 0:
                continue
            if clock[0] == 0:
                s, p = _initial(last[0], last[1], prm)
                m = _ZERO_MEANS
                clock[0] = 1
                clock[3] = t
                restarts[out, 0 if pose else 1] = RESTART_CONTACT
                count += 1
                continue
            dt = (t - clock[3]) * 1e-9
            if t > clock[3]:
                clock[3] = t
            s, p, m, _, broke = _step(s, p, m, dt, z, True, pose, last[0], last[1], prm)
            if broke:
                restarts[out, 0 if pose else 1] = RESTART_BREAKDOWN
                count += 1
    _store(s, p, state, cov)
    for i in range(7):
        last[2 + i] = m[i]
    return count
