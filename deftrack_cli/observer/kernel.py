"""Numba kernel of the per-axis EKF; the same mathematics as :mod:`deftrack_cli.observer.model`.

The algebra is unrolled using the single non-zero row of the Jacobian (see the reference's
docstring), so a step costs a few dozen flops.  ``run_axis`` processes a whole merged event
sequence offline; ``predict``/``update``/``initialise`` are what :class:`OnlineObserver` calls
step by step, so offline and online share one implementation.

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
_PHI_C0 = np.array([1.0 / math.factorial(m + 1) for m in range(_SERIES_TERMS)])
_PHI_C1 = np.array([1.0 / math.factorial(m + 2) for m in range(_SERIES_TERMS)])
_PHI_C2 = np.array([(2.0 ** (m + 2) - 2.0) / math.factorial(m + 3) for m in range(_SERIES_TERMS)])


@njit(cache=True)
def phi_integrals(a0: float, dt: float) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """φ(dt), ∫φ, ∫φ² for φ(t) = (e^{a0 t} - 1)/a0 (see the reference)."""
    x = a0 * dt
    if abs(x) < _SERIES_LIMIT:
        # Horner on precomputed coefficients: no divisions in the hot loop
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for m in range(_SERIES_TERMS - 1, -1, -1):
            s0 = s0 * x + _PHI_C0[m]
            s1 = s1 * x + _PHI_C1[m]
            s2 = s2 * x + _PHI_C2[m]
        return s0 * dt, s1 * dt * dt, s2 * dt * dt * dt
    e1 = math.expm1(x)
    e2 = math.expm1(2.0 * x)
    return (e1 / x) * dt, (e1 - x) / (x * x) * dt * dt, (0.5 * e2 - 2.0 * e1 + x) / (x * x * x) * dt * dt * dt


@njit(cache=True)
def predict(state: Any, cov: Any, dt: float, params: Any) -> None:  # pragma: no cover - compiled
    """In place: state by the exact solution of (8), covariance by (13) without measurement term."""
    _predict(state, cov, dt, params, np.empty((8, N)))


@njit(cache=True)
def _predict(state: Any, cov: Any, dt: float, params: Any, work: Any) -> None:  # pragma: no cover - compiled
    """:func:`predict` with caller-provided scratch ``work`` (8, N), so the offline loop does not allocate."""
    if dt <= 0.0:
        return
    dx = state[0]
    k = state[1]
    d = state[2]
    f = state[3]
    a = work[0]
    a[4] = 0.0
    a[0] = -k / d
    a[1] = -dx / d
    a[2] = (k * dx - f) / (d * d)
    a[3] = 1.0 / d
    phi, i1, i2 = phi_integrals(a[0], dt)
    rate = (f - k * dx) / d
    state[0] = dx + rate * phi
    q = work[1]
    q[0] = params[2] / (d * d)
    k_noise = max(k, params[15])
    q[1] = params[3] * (k_noise * k_noise if params[14] > 0.5 else 1.0)
    q[2] = params[4]
    q[3] = params[5]
    q[4] = params[13]
    # Φ P Φᵀ with Φ = I + e0 aᵀ φ
    v = work[2]
    for i in range(N):
        v[i] = 0.0
        for j in range(N):
            v[i] += cov[i, j] * a[j]
    av = 0.0
    for j in range(N):
        av += a[j] * v[j]
    for j in range(N):
        cov[0, j] += phi * v[j]
    for i in range(N):
        cov[i, 0] += phi * v[i]
    cov[0, 0] += phi * phi * av
    # Q_d = Q_c dt + (A Q_c + Q_c Aᵀ) ∫φ + A Q_c Aᵀ ∫φ²
    aqa = 0.0
    for j in range(N):
        aqa += a[j] * a[j] * q[j]
        cov[j, j] += q[j] * dt
        cov[0, j] += i1 * a[j] * q[j]
        cov[j, 0] += i1 * a[j] * q[j]
    cov[0, 0] += i2 * aqa
    for i in range(N):
        for j in range(i + 1, N):
            m = 0.5 * (cov[i, j] + cov[j, i])
            cov[i, j] = m
            cov[j, i] = m


@njit(cache=True)
def update(state: Any, cov: Any, z: float, index: int, variance: float) -> float:  # pragma: no cover
    """In place scalar Joseph-form update; ``index`` 0: position (y = Δx_e + b), 3: force. Returns the NIS."""
    return _update(state, cov, z, index, variance, np.empty((8, N)), np.empty((N, N)))


@njit(cache=True)
def _update(state: Any, cov: Any, z: float, index: int, variance: float, work: Any,
            m: Any) -> float:  # pragma: no cover - compiled
    """:func:`update` with caller-provided scratch ``work`` (8, N) and ``m`` (N, N)."""
    h = work[3]
    for i in range(N):
        h[i] = 0.0
    h[index] = 1.0
    if index == 0:
        h[4] = 1.0
    innovation = z - state[index]
    if index == 0:
        innovation -= state[4]
    ph = work[4]  # P h
    for i in range(N):
        ph[i] = 0.0
        for j in range(N):
            ph[i] += cov[i, j] * h[j]
    s = variance
    for i in range(N):
        s += h[i] * ph[i]
    g = work[5]
    for i in range(N):
        g[i] = ph[i] / s
    for i in range(N):
        state[i] += g[i] * innovation
    # m = (I - g hᵀ) P
    for i in range(N):
        for j in range(N):
            m[i, j] = cov[i, j] - g[i] * ph[j]
    mh = work[6]
    for i in range(N):
        mh[i] = 0.0
        for j in range(N):
            mh[i] += m[i, j] * h[j]
    for i in range(N):
        for j in range(N):
            cov[i, j] = m[i, j] - mh[i] * g[j] + variance * g[i] * g[j]
    for i in range(N):
        for j in range(i + 1, N):
            mm = 0.5 * (cov[i, j] + cov[j, i])
            cov[i, j] = mm
            cov[j, i] = mm
    nis: float = innovation * innovation / s
    return nis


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


@njit(cache=True)
def adapt(state: Any, cov: Any, nis: float, is_pose: bool, dt: float, params: Any,
          means: Any) -> bool:  # pragma: no cover - compiled
    """Step detection on the innovations: True when P's stiffness variance was inflated.

    ``means`` (7,) carries, for the position and then the force updates, the short and long
    exponential means of their NIS and the time since their last update [s], then the hold time
    left [s].  A change of K_e makes the model's predictions wrong for a while: the short mean of
    either kind rises well above its long one (the filter's usual consistency for that kind), and
    the stiffness variance is raised so that K̂_e moves quickly; a steady K_e keeps its small
    process noise.  Called after every event (``nis`` NaN when there was no update).
    """
    if params[16] <= 0.0:
        return False
    means[2] += dt
    means[5] += dt
    means[6] -= dt
    if not math.isfinite(nis):
        return False
    j = 0 if is_pose else 3
    if means[j + 1] <= 0.0:  # first update of this kind after a (re)start
        means[j] = nis
        means[j + 1] = nis
    else:
        means[j] += (nis - means[j]) * ewma_weight(means[j + 2] / params[17])
        means[j + 1] += (nis - means[j + 1]) * ewma_weight(means[j + 2] / params[18])
    means[j + 2] = 0.0
    if means[6] > 0.0 or means[j] <= params[16] * means[j + 1]:
        return False
    floor = params[19] * max(state[1], params[15])
    if cov[1, 1] < floor * floor:
        cov[1, 1] = floor * floor
    means[0] = means[1]
    means[3] = means[4]
    means[6] = params[20]
    return True


@njit(cache=True)
def project(state: Any, params: Any) -> None:  # pragma: no cover - compiled
    """Keep K_e and D_e above their bounds."""
    if state[1] < params[10]:
        state[1] = params[10]
    if state[2] < params[11]:
        state[2] = params[11]


@njit(cache=True)
def healthy(state: Any, cov: Any) -> bool:  # pragma: no cover - compiled
    """Finite state, P symmetric positive semi-definite with positive variances (b's may be 0)."""
    return _healthy(state, cov, np.empty((N, N)), np.empty(N))


@njit(cache=True)
def _healthy(state: Any, cov: Any, low: Any, d: Any) -> bool:  # pragma: no cover - compiled
    """:func:`healthy` with scratch arrays (N, N) and (N,), so the offline loop does not allocate.

    PSD by a tolerant LDLᵀ factorisation: a pivot below -1e-9 of its diagonal entry fails; a zero
    pivot (b fixed) must have a zero column below it.  About 60 flops on the 5×5 P.
    """
    # P is symmetrised after every predict and update, so one triangle says all about finiteness
    for i in range(N):
        if not math.isfinite(state[i]) or not cov[i, i] >= 0.0 or (i < 4 and not cov[i, i] > 0.0):
            return False
        for j in range(i + 1, N):
            if not math.isfinite(cov[i, j]) or cov[i, j] != cov[j, i]:
                return False
    for j in range(N):
        acc = cov[j, j]
        for k in range(j):
            acc -= low[j, k] * low[j, k] * d[k]
        if acc < -1e-9 * cov[j, j]:
            return False
        d[j] = acc if acc > 1e-12 * cov[j, j] else 0.0
        for i in range(j + 1, N):
            acc_ij = cov[i, j]
            for k in range(j):
                acc_ij -= low[i, k] * low[j, k] * d[k]
            if d[j] > 0.0:
                low[i, j] = acc_ij / d[j]
            elif abs(acc_ij) > 1e-9 * math.sqrt(cov[i, i] * cov[j, j]) + 1e-300:
                return False
            else:
                low[i, j] = 0.0
    return True


@njit(cache=True)
def initialise(state: Any, cov: Any, deformation: float, force: float, params: Any) -> None:  # pragma: no cover
    """Start the filter at contact from the latest deformation and force samples (b = 0)."""
    state[0] = deformation
    state[1] = params[6]
    state[2] = params[7]
    state[3] = force
    state[4] = 0.0
    for i in range(N):
        for j in range(N):
            cov[i, j] = 0.0
    cov[0, 0] = params[0]
    cov[1, 1] = params[8] * params[8]
    cov[2, 2] = params[9] * params[9]
    cov[3, 3] = params[1]
    cov[4, 4] = params[12] * params[12]


@njit(cache=True, inline="always")
def _restart(state: Any, cov: Any, deformation: float, force: float, params: Any,
             means: Any) -> None:  # pragma: no cover - compiled
    """(Re)start: :func:`initialise` and a fresh step detector."""
    initialise(state, cov, deformation, force, params)
    means[:] = 0.0


@njit(cache=True, inline="always")
def _step(state: Any, cov: Any, work: Any, mwork: Any, dwork: Any, means: Any, dt: float, z: float, finite: bool,
          is_pose: bool, last_x: float, last_f: float, params: Any) -> tuple[float, bool]:  # pragma: no cover
    """One step of the running filter, the same in every driver: (8) and (13) over ``dt``, the update
    with ``z`` when finite, projection, step detection and the health check; a numerical breakdown
    restarts from the latest deformation and force.  Returns (NIS or NaN, restarted)."""
    _predict(state, cov, dt, params, work)
    nis = np.nan
    if finite:
        nis = _update(state, cov, z, 0 if is_pose else 3, params[0] if is_pose else params[1], work, mwork)
    project(state, params)
    adapt(state, cov, nis, is_pose, dt if dt > 0.0 else 0.0, params, means)
    if not _healthy(state, cov, mwork, dwork):
        _restart(state, cov, last_x, last_f, params, means)
        return np.nan, True
    return nis, False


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
    state = np.zeros(N)
    cov = np.zeros((N, N))
    work = np.empty((8, N))
    mwork = np.empty((N, N))
    dwork = np.empty(N)
    means = np.zeros(7)  # adapt's NIS means, update ages and hold time, reset at each (re)start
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
                _restart(state, cov, last_x, last_f, params, means)
                running = True
                t_prev = t_ns[i]
                restarts[i] = RESTART_CONTACT
        else:
            dt = (t_ns[i] - t_prev) * 1e-9
            t_prev = t_ns[i]
            nis[i], broke = _step(state, cov, work, mwork, dwork, means, dt, z[i], finite, is_pose, last_x, last_f,
                                  params)
            if broke:
                restarts[i] = RESTART_BREAKDOWN
        if running and is_pose and pose_row[i] >= 0:
            r = pose_row[i]
            out_x[r] = state[0]
            out_k[r] = state[1]
            out_d[r] = state[2]
            out_f[r] = state[3]
            out_b[r] = state[4]
            var_k[r] = cov[1, 1]
            var_d[r] = cov[2, 2]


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
    state = np.zeros(N)
    cov = np.zeros((N, N))
    work = np.empty((8, N))
    mwork = np.empty((N, N))
    dwork = np.empty(N)
    means = np.zeros(7)  # adapt's NIS means, update ages and hold time, reset at each (re)start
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
                _restart(state, cov, last_x, last_f, params, means)
                running = True
                t_prev = t
                code = RESTART_CONTACT
        else:
            dt = (t - t_prev) * 1e-9
            t_prev = t
            nis, broke = _step(state, cov, work, mwork, dwork, means, dt, z, finite, is_pose, last_x, last_f, params)
            if broke:
                code = RESTART_BREAKDOWN
        if is_pose:
            nis_pose[ip] = nis
            restarts_pose[ip] = code
            if running:
                r = ip if identity else pose_rows[ip]
                out_x[r] = state[0]
                out_k[r] = state[1]
                out_d[r] = state[2]
                out_f[r] = state[3]
                out_b[r] = state[4]
                var_k[r] = cov[1, 1]
                var_d[r] = cov[2, 2]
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
        then the step detector's means (:func:`adapt`)
    restarts : (R - start, 2) int8 RESTART_* code of each row's pose and wrench sample (written)

    Returns the number of samples with a restart.
    """
    work = np.empty((8, N))
    mwork = np.empty((N, N))
    dwork = np.empty(N)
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
                _restart(state, cov, last[0], last[1], params, last[2:9])
                clock[0] = 1
                clock[3] = t
                restarts[out, 0 if pose else 1] = RESTART_CONTACT
                count += 1
                continue
            dt = (t - clock[3]) * 1e-9
            if t > clock[3]:
                clock[3] = t
            if _step(state, cov, work, mwork, dwork, last[2:9], dt, z, True, pose, last[0], last[1], params)[1]:
                restarts[out, 0 if pose else 1] = RESTART_BREAKDOWN
                count += 1
    return count
