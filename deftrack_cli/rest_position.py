"""The environment's rest position x_e,eq as one parameter of a whole contact (eq. 6).

A wrong rest position ε biases every stiffness estimate by about -ε/δ̄ (δ̄ the mean deformation:
20 µm at 3 mm is -0.7 %), so it is fitted from all the data that carries information about it,
jointly with the stiffness:

* the free-space samples before the onset, where the force of eq. (6) is zero;
* the kink, where the force starts (the damping term jumps by D_e ẋ at the surface);
* every loading ramp and hold over which K_e stays constant: ``f = K (y - y_eq) + D ẏ`` with one
  K per steady stretch and one y_eq for the whole contact.

Stretches where the stiffness changes (found from a first pass of the filter, see
:func:`steady_pieces`) are left out.  Where no steady stretch reaches back to the onset (a
stiffness that varies all the time: a sine, an operator), the onset stretch gets its own K(t),
constant, linear or quadratic in time (chosen by BIC).  The damping is shared and kept >= 0.

Pure numpy; no I/O.  Coordinates along one axis: ``y = sign (x - guess)``, positive into the
environment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from deftrack_cli.model import FloatArray, IntArray
from deftrack_cli.timeline import sorted_range

FREE_SPACE_S = 0.3      # free-space stretch before the onset used by the fit [s]
ONSET_S = 0.6           # stretch after the onset fitted sample by sample (the kink and the first ramp) [s]
SMOOTH_S = 0.021        # Savitzky-Golay window of the position and its rate [s]
COARSE_STEP_M = 5e-6    # grid of trial rest positions, then ...
FINE_STEP_M = 2.5e-7    # ... around the best one
SEARCH_M = 1e-3         # trial rest positions within this of the first guess


@dataclass(frozen=True, eq=False)
class RestFit:
    """Result of :func:`fit_rest_position` along one axis.

    rest_m : x_e,eq [m] (base frame); rest_std_m : its standard error [m] (residual autocorrelation
    accounted for); stiffness_n_per_m / stiffness_std_n_per_m : K per steady stretch (pieces order),
    preceded by the onset stretch's own K at the onset when it has one [N/m]; damping_ns_per_m : the
    shared D_e [N·s/m]; onset_model : how K was modelled at the onset; samples : force samples used;
    on_edge : the best trial rest position is on the edge of the ±``SEARCH_M`` search range (not located);
        a best fit on a physical bound (the tool's position at the onset, or in free space) is accepted.
    """

    rest_m: float
    rest_std_m: float
    stiffness_n_per_m: tuple[float, ...]
    stiffness_std_n_per_m: tuple[float, ...]
    damping_ns_per_m: float
    onset_model: str
    samples: int
    on_edge: bool
    residual_rms_n: float


def steady_pieces(t_ns: IntArray, stiffness_n_per_m: FloatArray, start_ns: int, end_ns: int | None, *,
                  tolerance: float = 0.08, span_s: float = 0.1, margin_s: float = 0.2,
                  min_length_s: float = 0.3) -> list[tuple[int, int]]:
    """Stretches of a contact over which a first-pass K̂_e(t) stays constant.

    Parameters
    ----------
    t_ns : (L,) int64 stamps of the first-pass estimate; stiffness_n_per_m : (L,) K̂_e [N/m] (NaN: none)
    start_ns, end_ns : the contact (end None: the end of the data)
    tolerance : relative change of K̂_e over ±``span_s`` above which the stiffness is changing
    margin_s : data this close to a change is left out (the filter's and the controller's transients)
    min_length_s : shorter steady stretches are dropped

    Returns (start_ns, end_ns) of each steady stretch, in time order; neighbours whose median K̂_e
    agree within ``tolerance`` are kept apart (each gets its own K in the fit, which costs little).
    """
    sel = sorted_range(t_ns, start_ns, end_ns)
    t = t_ns[sel]
    k = stiffness_n_per_m[sel]
    ok = np.isfinite(k)
    if ok.sum() < 10:
        return []
    t, k = t[ok], k[ok]
    step_ns = int(0.01e9)
    grid = np.arange(int(t[0]), int(t[-1]) + 1, step_ns, dtype=np.int64)
    if len(grid) < 4:
        return []
    level = np.interp(grid.astype(np.float64), t.astype(np.float64), k)
    shift = max(1, round(span_s * 1e9 / step_ns))
    ahead = np.concatenate([level[shift:], np.full(shift, level[-1])])
    behind = np.concatenate([np.full(shift, level[0]), level[:-shift]])
    changing = np.abs(ahead - behind) > tolerance * np.maximum(np.abs(level), 1e-9)
    # the filter's own start-up at the onset is a change too
    changing[: max(1, round(margin_s * 1e9 / step_ns))] = True
    grow = round(margin_s * 1e9 / step_ns)
    if grow and changing.any():
        kernel = np.ones(2 * grow + 1)
        changing = np.convolve(changing.astype(np.float64), kernel, mode="same") > 0
    pieces: list[tuple[int, int]] = []
    padded = np.concatenate([[False], ~changing, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    for s, e in zip(edges[0::2], edges[1::2], strict=True):
        if (e - 1 - s) * step_ns < min_length_s * 1e9:
            continue
        # a stiffness that drifts or oscillates without a jump (a sine, an operator) is no steady stretch
        low, mid, high = np.quantile(level[s:e], [0.05, 0.5, 0.95])
        if high - low <= tolerance * abs(mid):
            pieces.append((int(grid[s]), int(grid[e - 1])))
    return pieces


def savgol2(y: FloatArray, window: int, dt_s: float) -> tuple[FloatArray, FloatArray]:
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
class _Samples:
    """Force samples of a contact with the position and its rate at their stamps (axis coordinates)."""

    tau_s: FloatArray      # time from the onset [s]
    y_m: FloatArray        # position into the environment, relative to the guess [m]
    v_m_s: FloatArray      # its rate [m/s]
    f_n: FloatArray        # force on the environment [N]
    piece: IntArray        # steady stretch of each sample (-1: the onset stretch, -2: left out)


def _samples(pose_t_ns: IntArray, x_m: FloatArray, wrench_t_ns: IntArray, f_env_n: FloatArray, sign: float,
             onset_ns: int, end_ns: int | None, guess_m: float, pieces: Sequence[tuple[int, int]],
             free_from_ns: int | None) -> _Samples | None:
    lo = onset_ns - int(FREE_SPACE_S * 1e9)
    if free_from_ns is not None:
        lo = max(lo, free_from_ns)
    last = end_ns if end_ns is not None else int(wrench_t_ns[-1]) if len(wrench_t_ns) else onset_ns
    last = min(last, max(p[1] for p in pieces) if pieces else onset_ns + int(ONSET_S * 1e9))
    margin = int(0.05e9)
    p_sel = sorted_range(pose_t_ns, lo - margin, last + margin, inclusive=True)
    w_sel = sorted_range(wrench_t_ns, lo, last, inclusive=True)
    if p_sel.stop - p_sel.start < 20 or w_sel.stop - w_sel.start < 20:
        return None
    tp = (pose_t_ns[p_sel] - onset_ns).astype(np.float64) * 1e-9
    dt = float(np.median(np.diff(tp)))
    if not dt > 0:
        return None
    window = max(5, round(SMOOTH_S / dt) | 1)
    if window >= len(tp):
        return None
    y_smooth, v_smooth = savgol2(sign * (x_m[p_sel] - guess_m), window, dt)
    tw = (wrench_t_ns[w_sel] - onset_ns).astype(np.float64) * 1e-9
    y = np.interp(tw, tp, y_smooth)
    v = np.interp(tw, tp, v_smooth)
    f = np.asarray(f_env_n[w_sel], dtype=np.float64)
    piece = np.full(len(tw), -2, dtype=np.int64)
    piece[tw < ONSET_S] = -1
    stamps = wrench_t_ns[w_sel]
    for j, (s, e) in enumerate(pieces):
        inside = (stamps >= s) & (stamps <= e)
        piece[inside & (piece == -2)] = j
    if pieces and pieces[0][0] <= onset_ns + int(ONSET_S * 1e9):
        # the first steady stretch reaches back into the onset stretch: one K for both
        piece[piece == -1] = 0
    keep = np.isfinite(y) & np.isfinite(v) & np.isfinite(f) & (piece > -2)
    if keep.sum() < 20:
        return None
    return _Samples(tw[keep], y[keep], v[keep], f[keep], piece[keep])


def fit_rest_position(pose_t_ns: IntArray, x_m: FloatArray, wrench_t_ns: IntArray, f_env_n: FloatArray,
                      sign: float, onset_ns: int, end_ns: int | None, guess_m: float,
                      pieces: Sequence[tuple[int, int]] = (), *, bounds_m: tuple[float, float] | None = None,
                      onset_degree: int | None = None, free_from_ns: int | None = None) -> RestFit | None:
    """Rest position along one axis, jointly with the stiffness of every steady stretch (eq. 6).

    Fits ``f = [y > y_eq] (K(t) (y - y_eq) + D ẏ)`` (``y`` the position into the environment, ``ẏ``
    its rate, both from a Savitzky-Golay fit to the pose samples, at the force stamps; the force
    bias already removed) to the force samples from ``FREE_SPACE_S`` before the onset to the end of
    the last steady stretch.  K(t) is one constant per steady stretch in ``pieces``; the onset
    stretch (``ONSET_S`` after the threshold crossing) shares the first stretch's K when that
    stretch reaches back into it, else has its own K(t) of degree ``onset_degree`` in time (None:
    0, 1 or 2 by BIC).  For each trial ``y_eq`` the rest is linear least squares (D >= 0), with
    Huber weights from a first solution so that a few wild samples cannot pull the kink; ``y_eq``
    minimises the residual on a 5 µm and then a 0.25 µm grid.  Samples deep in contact for every
    trial enter through per-stretch sums, so a long contact costs one pass over its samples.

    Parameters
    ----------
    pose_t_ns : (N,) int64; x_m : (N,) measured position along the axis [m]
    wrench_t_ns : (M,) int64; f_env_n : (M,) force on the environment along the axis [N]
    sign : +1/-1, deformation = sign (x - x_eq)
    onset_ns, end_ns : the contact (threshold crossing; end None = end of data)
    guess_m : first estimate of x_eq [m]
    pieces : (start_ns, end_ns) steady stretches (:func:`steady_pieces`); empty: the onset stretch only
    bounds_m : (lower, upper) trial x_eq in the base frame [m]; default ±``SEARCH_M`` around the guess
    free_from_ns : the free-space stretch starts no earlier than this (the end of a previous contact)

    Returns None when the data cannot locate the rest position (too few samples, no positive
    stiffness).  ``on_edge`` says the best trial was on the edge of the ±``SEARCH_M`` range, i.e. the
    data put the surface further away than any plausible error of the guess.  Without free space before the
    onset (a log that starts in contact) only the ramps locate it.  The standard errors are those of
    the least-squares problem with y_eq as one more parameter (Gauss-Newton), inflated for the
    residuals' lag-1 autocorrelation.
    """
    data = _samples(pose_t_ns, x_m, wrench_t_ns, f_env_n, sign, onset_ns, end_ns, guess_m, pieces, free_from_ns)
    if data is None:
        return None
    y_lo, y_hi = -SEARCH_M, SEARCH_M
    if bounds_m is not None:
        a, b = sign * (bounds_m[0] - guess_m), sign * (bounds_m[1] - guess_m)
        y_lo, y_hi = max(min(a, b), -SEARCH_M), min(max(a, b), SEARCH_M)
    if not y_hi > y_lo:
        return None
    # only the edges of the search range mean "not found"; a physical bound may hold the answer
    open_lo, open_hi = y_lo <= -SEARCH_M, y_hi >= SEARCH_M
    own_onset = bool((data.piece == -1).any())
    degrees = [onset_degree] if (onset_degree is not None and own_onset) else ([0, 1, 2] if own_onset else [0])
    best: tuple[float, _Solution, int] | None = None
    n = len(data.f_n)
    for degree in degrees:
        layout = _Layout(data, len(pieces), degree if own_onset else -1, y_hi)
        solution = _profile(layout, y_lo, y_hi, open_lo, open_hi)
        if solution is None:
            continue
        bic = n * np.log(max(solution.rss, 1e-300) / n) + solution.n_params * np.log(n)
        if best is None or bic < best[0]:
            best = (float(bic), solution, degree)
    if best is None:
        return None
    _, solution, degree = best
    model = ("constant", "linear in time", "quadratic in time")[degree] if own_onset else \
        "shared with the first steady stretch"
    return RestFit(guess_m + sign * solution.y_eq, solution.y_eq_std, solution.stiffness, solution.stiffness_std,
                   solution.damping, model, n, solution.on_edge, solution.residual_rms)


@dataclass(frozen=True, eq=False)
class _Solution:
    y_eq: float
    y_eq_std: float
    rss: float
    n_params: int
    stiffness: tuple[float, ...]
    stiffness_std: tuple[float, ...]
    damping: float
    on_edge: bool
    residual_rms: float


class _Layout:
    """The least-squares problem of one model of K(t): parameters [D, onset K(t) terms..., K per stretch].

    Samples that may be on either side of the surface for some trial y_eq (and every sample of the
    onset stretch with its own K(t)) are kept explicitly; the others are deep in contact for all
    trials and their normal equations are quadratic in y_eq, from per-stretch sums.
    """

    def __init__(self, data: _Samples, n_pieces: int, onset_degree: int, y_hi: float) -> None:
        self.data = data
        self.n_pieces = n_pieces
        self.onset_terms = onset_degree + 1 if onset_degree >= 0 else 0
        self.n_params = 1 + self.onset_terms + n_pieces
        self.explicit = (data.piece < 0) | (data.y_m <= y_hi)
        self.bulk = ~self.explicit
        self.weights = np.ones(len(data.f_n))

    def k_columns(self) -> list[int]:
        return list(range(1, self.n_params))

    def design(self, y_eq: FloatArray) -> FloatArray:
        """(G, n_explicit, P) regressors of the explicit samples for trial rest positions (G,)."""
        d = self.data
        sel = self.explicit
        y = d.y_m[sel][None, :] - y_eq[:, None]
        contact = y > 0
        u = np.where(contact, y, 0.0)
        x = np.zeros((len(y_eq), int(sel.sum()), self.n_params))
        x[:, :, 0] = np.where(contact, d.v_m_s[sel][None, :], 0.0)
        piece = d.piece[sel]
        onset = (piece == -1)[None, :]
        for k in range(self.onset_terms):
            x[:, :, 1 + k] = np.where(onset, u * d.tau_s[sel][None, :] ** k, 0.0)
        for j in range(self.n_pieces):
            x[:, :, 1 + self.onset_terms + j] = np.where((piece == j)[None, :], u, 0.0)
        return x

    def normal_equations(self, y_eq: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        """X'WX (G, P, P), X'Wf (G, P) and f'Wf over all samples, for trial rest positions (G,)."""
        d, w = self.data, self.weights
        x = self.design(y_eq)
        we = w[self.explicit]
        fe = d.f_n[self.explicit]
        xw = x * np.sqrt(we)[None, :, None]
        normal = np.matmul(xw.transpose(0, 2, 1), xw)  # batched X'WX through BLAS
        rhs = np.matmul(x.transpose(0, 2, 1), we * fe)
        ff = float(np.sum(we * fe * fe))
        if self.bulk.any():
            s = self._sums()
            col = 1 + self.onset_terms + np.arange(self.n_pieces)
            ye = y_eq[:, None]
            normal[:, 0, 0] += s["vv"].sum()
            cross = s["vy"][None, :] - ye * s["v"][None, :]
            normal[:, 0, col] += cross
            normal[:, col, 0] += cross
            normal[:, col, col] += s["yy"][None, :] - 2.0 * ye * s["y"][None, :] + ye * ye * s["n"][None, :]
            rhs[:, 0] += s["vf"].sum()
            rhs[:, col] += s["yf"][None, :] - ye * s["f"][None, :]
            ff += float(s["ff"].sum())
        return normal, rhs, ff

    def _sums(self) -> dict[str, FloatArray]:
        d, b = self.data, self.bulk
        w, y, v, f = self.weights[b], d.y_m[b], d.v_m_s[b], d.f_n[b]
        piece = d.piece[b]
        return {name: np.bincount(piece, weights=w * values, minlength=self.n_pieces).astype(np.float64)
                for name, values in (
            ("n", np.ones_like(y)), ("y", y), ("yy", y * y), ("v", v), ("vv", v * v), ("vy", v * y), ("f", f),
            ("vf", v * f), ("yf", y * f), ("ff", f * f))}

    def predict(self, y_eq: float, coef: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Predicted force (n,) and ∂f/∂y_eq (n,) at one trial rest position."""
        d = self.data
        u = d.y_m - y_eq
        contact = u > 0
        u = np.where(contact, u, 0.0)
        k_t = np.zeros(len(u))
        onset = d.piece == -1
        for k in range(self.onset_terms):
            k_t[onset] += coef[1 + k] * d.tau_s[onset] ** k
        steady = d.piece >= 0
        k_t[steady] = coef[1 + self.onset_terms + d.piece[steady]]
        k_t = np.where(contact, k_t, 0.0)
        return k_t * u + np.where(contact, coef[0] * d.v_m_s, 0.0), -k_t


def _solve(normal: FloatArray, rhs: FloatArray, ff: float) -> tuple[FloatArray, FloatArray]:
    """Least squares from normal equations per trial with D (parameter 0) >= 0: coefficients (G, P), RSS (G,)."""
    scale = np.sqrt(np.maximum(np.einsum("gii->gi", normal), 1e-300))
    a = normal / (scale[:, :, None] * scale[:, None, :]) + 1e-12 * np.eye(normal.shape[1])[None]
    coef = np.linalg.solve(a, (rhs / scale)[..., None])[..., 0] / scale
    negative = coef[:, 0] < 0
    if negative.any():  # D_e >= 0: the best fit without the damping term
        rows = np.flatnonzero(negative)
        keep = np.arange(1, normal.shape[1])
        sub = a[np.ix_(rows, keep, keep)]
        fixed = np.zeros((len(rows), normal.shape[1]))
        fixed[:, keep] = np.linalg.solve(sub, (rhs[rows][:, keep] / scale[rows][:, keep])[..., None])[..., 0] \
            / scale[rows][:, keep]
        coef[rows] = fixed
    rss = ff - 2.0 * np.einsum("gi,gi->g", coef, rhs) + np.einsum("gi,gij,gj->g", coef, normal, coef)
    return coef, rss


def _profile(layout: _Layout, y_lo: float, y_hi: float, open_lo: bool, open_hi: bool) -> _Solution | None:
    """Grid search of y_eq for one model of K(t), then Huber weights from its residuals and again."""
    coarse = np.arange(y_lo, y_hi + 0.5 * COARSE_STEP_M, COARSE_STEP_M)
    if len(coarse) < 3:
        coarse = np.linspace(y_lo, y_hi, 3)
    d = layout.data
    y_best, rss_best = 0.0, np.inf
    coef_best: FloatArray = np.zeros(layout.n_params)
    # trial rest positions in blocks: the explicit design is (trials, samples, parameters)
    block = max(1, int(2e6 // max(1, int(layout.explicit.sum()) * layout.n_params)))
    for _ in range(2):
        rss = np.concatenate([_solve(*layout.normal_equations(part))[1]
                              for part in np.array_split(coarse, max(1, -(-len(coarse) // block)))])
        start = float(coarse[int(np.nanargmin(rss))])
        fine = np.clip(start + np.arange(-COARSE_STEP_M, COARSE_STEP_M + 0.5 * FINE_STEP_M, FINE_STEP_M), y_lo, y_hi)
        coef, rss_fine = _solve(*layout.normal_equations(fine))
        i = int(np.nanargmin(rss_fine))
        y_best, coef_best, rss_best = float(fine[i]), coef[i], float(rss_fine[i])
        # Huber weights (1.5 robust sigmas): a few wild samples must not pull the kink
        prediction, _ = layout.predict(y_best, coef_best)
        residual = d.f_n - prediction
        sigma = 1.4826 * float(np.median(np.abs(residual - np.median(residual))))
        if not sigma > 0:
            break
        layout.weights = np.minimum(1.0, 1.5 * sigma / np.maximum(np.abs(residual), 1e-300))
    if not np.isfinite(rss_best):
        return None
    stiffness = coef_best[1:]
    onset_terms = layout.onset_terms
    k_at = np.concatenate([stiffness[:1] if onset_terms else [], stiffness[onset_terms:]])
    if not len(k_at) or not (k_at > 0).all():
        return None
    on_edge = (open_lo and y_best <= y_lo + COARSE_STEP_M) or (open_hi and y_best >= y_hi - COARSE_STEP_M)
    cov, residual_rms = _covariance(layout, y_best, coef_best)
    y_std = float(np.sqrt(max(cov[-1, -1], 0.0)))
    k_var = np.diag(cov)[1:-1]
    k_std = np.sqrt(np.maximum(np.concatenate([k_var[:1] if onset_terms else [], k_var[onset_terms:]]), 0.0))
    return _Solution(y_best, y_std, rss_best, layout.n_params + 1, tuple(float(v) for v in k_at),
                     tuple(float(v) for v in k_std), float(coef_best[0]), on_edge, residual_rms)


def _covariance(layout: _Layout, y_eq: float, coef: FloatArray) -> tuple[FloatArray, float]:
    """Covariance (P + 1, P + 1) of [parameters, y_eq] (Gauss-Newton, Huber weights, residual autocorrelation
    inflation) and the weighted residual RMS [N]."""
    d, w = layout.data, layout.weights
    prediction, d_dy = layout.predict(y_eq, coef)
    residual = d.f_n - prediction
    normal, _, _ = layout.normal_equations(np.array([y_eq]))
    p = layout.n_params
    info = np.zeros((p + 1, p + 1))
    info[:p, :p] = normal[0]
    # the y_eq column of the Jacobian is -K(t) in contact: its products with the others and itself
    x_explicit = layout.design(np.array([y_eq]))[0]
    we = w[layout.explicit]
    info[:p, p] = x_explicit.T @ (we * d_dy[layout.explicit])
    if layout.bulk.any():
        b = layout.bulk
        k_b = -d_dy[b]
        col = 1 + layout.onset_terms + d.piece[b]
        info[0, p] += float(np.sum(w[b] * d.v_m_s[b] * d_dy[b]))
        np.add.at(info[:, p], col, w[b] * (d.y_m[b] - y_eq) * d_dy[b])
        del k_b
    info[p, :p] = info[:p, p]
    info[p, p] = float(np.sum(w * d_dy * d_dy))
    if coef[0] == 0.0:  # D on its bound: not a free parameter
        info[0, :] = info[:, 0] = 0.0
        info[0, 0] = 1.0
    weighted = residual * np.sqrt(w)
    dof = max(len(residual) - (p + 1), 1)
    s2 = float(weighted @ weighted) / dof
    rho = 0.0
    if len(weighted) > 3:
        rho = float(np.clip(np.dot(weighted[:-1], weighted[1:]) / max(float(weighted @ weighted), 1e-300), 0.0, 0.95))
    # correlated residuals (a filtered sensor, the smoothed pose) carry fewer independent samples
    cov = np.linalg.pinv(info) * s2 * (1.0 + rho) / (1.0 - rho)
    if coef[0] == 0.0:
        cov[0, 0] = 0.0
    return cov, float(np.sqrt(s2))
