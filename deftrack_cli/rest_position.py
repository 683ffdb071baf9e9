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
constant, linear or quadratic in time (chosen by BIC), or one step at the time that explains the
force best (a stiffness jumping right after a touch; taken only when it halves the residual
variance).  The damping is shared and kept >= 0.

Pure numpy; no I/O.  Coordinates along one axis: ``y = sign (x - guess)``, positive into the
environment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from deftrack_cli.model import FloatArray, IntArray, median_period
from deftrack_cli.timeline import sorted_range, true_runs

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
    shared D_e [N·s/m]; onset_model : how K was modelled at the onset (onset_degree: its degree in time,
    -1 when the onset shares the first steady stretch's K; onset_step_s: when K steps from one constant to
    another within the onset stretch, the time of the step after the onset [s]); samples : force samples used;
    on_edge : the best trial rest position is on the edge of the ±``SEARCH_M`` search range (not located);
    on_bound : it is on a physical bound (the tool's position at the onset, or ``FREE_SPACE_S`` before it): the fit
        is returned and its callers judge it (:func:`deftrack_cli.contact.locate_environment` refuses one where the
        tool already pressed, :func:`deftrack_cli.contact.refine_rest_position` any whole-contact fit there).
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
    onset_degree: int = -1
    on_bound: bool = False
    onset_step_s: float | None = None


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
    for s, e in zip(*true_runs(~changing), strict=True):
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
             free_from_ns: int | None, onset_apart: bool = False) -> _Samples | None:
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
    dt = median_period(tp)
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
    for j, (s, e) in enumerate(pieces):  # sorted stamps: a slice per stretch (a long contact has hundreds)
        rows = sorted_range(stamps, s, e, inclusive=True)
        piece[rows] = np.where(piece[rows] == -2, j, piece[rows])
    if pieces and pieces[0][0] <= onset_ns + int(ONSET_S * 1e9) and not onset_apart:
        # the first steady stretch reaches back into the onset stretch: one K for both (unless K steps there)
        piece[piece == -1] = 0
    keep = np.isfinite(y) & np.isfinite(v) & np.isfinite(f) & (piece > -2)
    if keep.sum() < 20:
        return None
    return _Samples(tw[keep], y[keep], v[keep], f[keep], piece[keep])


def fit_rest_position(pose_t_ns: IntArray, x_m: FloatArray, wrench_t_ns: IntArray, f_env_n: FloatArray,
                      sign: float, onset_ns: int, end_ns: int | None, guess_m: float,
                      pieces: Sequence[tuple[int, int]] = (), *, bounds_m: tuple[float, float] | None = None,
                      onset_degree: int | None = None, free_from_ns: int | None = None,
                      onset_step_s: float | None = None) -> RestFit | None:
    """Rest position along one axis, jointly with the stiffness of every steady stretch (eq. 6).

    Fits ``f = [y > y_eq] (K(t) (y - y_eq) + D ẏ)`` (``y`` the position into the environment, ``ẏ``
    its rate, both from a Savitzky-Golay fit to the pose samples, at the force stamps; the force
    bias already removed) to the force samples from ``FREE_SPACE_S`` before the onset to the end of
    the last steady stretch.  K(t) is one constant per steady stretch in ``pieces``; the onset
    stretch (``ONSET_S`` after the threshold crossing) shares the first stretch's K when that
    stretch reaches back into it, else has its own K(t) of degree ``onset_degree`` in time, or one
    step at ``onset_step_s`` after the onset (both None: 0, 1 or 2 by BIC, against a step at the time
    that explains the force best, :func:`_step_time`).  For each trial ``y_eq`` the rest is linear
    least squares (D >= 0), with Huber weights from a first solution so that a few wild samples cannot
    pull the kink; ``y_eq`` minimises the residual on a 5 µm and then a 0.25 µm grid.  Samples deep in contact for every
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
    data = _samples(pose_t_ns, x_m, wrench_t_ns, f_env_n, sign, onset_ns, end_ns, guess_m, pieces, free_from_ns,
                    onset_apart=onset_step_s is not None)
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
    top = y_hi + COARSE_STEP_M

    def fitted(degree: int, step_s: float | None = None) -> tuple[RestFit, float] | None:
        layout = _Layout(data, len(pieces), degree if own_onset else -1, top, step_s)
        model = "shared with the first steady stretch" if not own_onset else \
            f"stepping {step_s:.3f} s after the onset" if step_s is not None else \
            ("constant", "linear in time", "quadratic in time")[degree]
        found = _profile(layout, y_lo, y_hi, open_lo, open_hi, guess_m, sign, model)
        if found is None or step_s is None:
            return found
        # the step's time is one more parameter of the model; K is constant on either side of it (degree 0)
        return replace(found[0], onset_step_s=step_s, onset_degree=0), found[1] + float(np.log(found[0].samples))

    if own_onset and (onset_step_s is not None or onset_degree is not None):  # the model is given
        given = fitted(0, onset_step_s) if onset_step_s is not None else fitted(onset_degree or 0)
        return None if given is None else given[0]
    best: tuple[RestFit, float] | None = None
    for degree in ([0, 1, 2] if own_onset else [0]):
        found = fitted(degree)
        if found is not None and (best is None or found[1] < best[1]):
            best = found
    if own_onset and best is not None:
        # a stiffness that jumps soon after the touch (the tool lifted and set down as the environment
        # changes) bends no polynomial: a step at the time that explains the force best competes too,
        # its time picked at the polynomial's rest position and, if it does better, again at its own
        step: tuple[RestFit, float] | None = None
        for _ in range(2):
            step_s = _step_time(data, sign * ((step or best)[0].rest_m - guess_m))
            if step_s is None or (step is not None and step_s == step[0].onset_step_s):
                break
            found = fitted(0, step_s)
            if found is None or found[1] >= (step or best)[1]:
                break
            step = found
        # a step time found by searching fits noise too: it must halve the residual variance (BIC lower by
        # n ln 2), which a jump of K does many times over and no smooth K(t) came near on simulated presses
        if step is not None and step[1] < best[1] - step[0].samples * np.log(2.0):
            best = step
    return None if best is None else best[0]


def _step_time(data: _Samples, y_eq: float, min_side_s: float = 0.02) -> float | None:
    """The time after the onset [s] at which one step of K over the onset stretch (D shared, y_eq fixed)
    explains the force best; None when fewer than ``min_side_s`` of contact lie on either side.

    For a fixed rest position the model ``f = D ẏ + K1 u [τ < τ_s] + K2 u [τ >= τ_s]`` (u = y - y_eq > 0)
    is linear: the residual of every split of the time-ordered samples comes from running sums, one pass.
    """
    on = (data.piece == -1) & (data.y_m > y_eq)
    if on.sum() < 10:
        return None
    order = np.argsort(data.tau_s[on], kind="stable")
    tau, u, v, f = data.tau_s[on][order], data.y_m[on][order] - y_eq, data.v_m_s[on][order], data.f_n[on][order]
    # running sums before each split (samples [0, i)); after = total - before
    uu, uf, uv = (np.concatenate([[0.0], np.cumsum(x)]) for x in (u * u, u * f, u * v))
    vv, vf = float(v @ v), float(v @ f)
    i = np.arange(1, len(tau))
    before = (uu[i], uf[i], uv[i])
    after = (uu[-1] - uu[i], uf[-1] - uf[i], uv[-1] - uv[i])
    ok = (tau[i] - tau[0] >= min_side_s) & (tau[-1] - tau[i - 1] >= min_side_s) & (before[0] > 0) & (after[0] > 0)
    if not ok.any():
        return None
    i, before, after = i[ok], tuple(x[ok] for x in before), tuple(x[ok] for x in after)
    # K1, K2 eliminated: the reduced system in D, then the explained sum of squares (larger: smaller residual)
    reduced_vv = vv - before[2] ** 2 / before[0] - after[2] ** 2 / after[0]
    reduced_vf = vf - before[2] * before[1] / before[0] - after[2] * after[1] / after[0]
    damping = np.where(reduced_vv > 0, reduced_vf / np.where(reduced_vv > 0, reduced_vv, 1.0), 0.0)
    damping = np.maximum(damping, 0.0)  # D_e >= 0, as in the fit
    k1 = (before[1] - before[2] * damping) / before[0]
    k2 = (after[1] - after[2] * damping) / after[0]
    explained = damping * vf + k1 * before[1] + k2 * after[1]
    best = int(np.argmax(explained))
    return float(0.5 * (tau[i[best] - 1] + tau[i[best]]))


@dataclass(frozen=True, eq=False)
class _Normal:
    """The normal equations of G trial rest positions, in the arrow form of :class:`_Layout`.

    head (G, H, H): D and the onset terms; cross (G, J): D with each stretch's K; diag (G, J): each
    stretch's K with itself (the stretches share no sample, so they couple only through D);
    rhs_head (G, H), rhs_k (G, J): X'Wf; ff: f'Wf, the same for every trial.
    """

    head: FloatArray
    cross: FloatArray
    diag: FloatArray
    rhs_head: FloatArray
    rhs_k: FloatArray
    ff: float

    def dense(self, g: int) -> tuple[FloatArray, FloatArray]:
        """X'WX (P, P) and X'Wf (P,) of trial ``g`` as plain matrices."""
        h, j = self.head.shape[1], self.diag.shape[1]
        normal = np.zeros((h + j, h + j))
        normal[:h, :h] = self.head[g]
        normal[0, h:] = normal[h:, 0] = self.cross[g]
        normal[np.arange(h, h + j), np.arange(h, h + j)] = self.diag[g]
        return normal, np.concatenate([self.rhs_head[g], self.rhs_k[g]])


class _Layout:
    """The least-squares problem of one model of K(t): parameters [D, onset K(t) terms..., K per stretch].

    A sample in contact (y > y_eq) has the force D ẏ + K(t) (y - y_eq), one out of contact none: every
    entry of the normal equations is a sum, over the samples in contact, of terms quadratic in y_eq.
    Most samples of a contact are deeper than any trial y_eq (``top_m``): their sums, one per stretch,
    are the same for every trial and are kept until the weights change.  A shallower sample is in
    contact for the trials below its y, so the sums of all trials come from one pass over those
    samples (binned by how many trials they are in contact for, then summed from the deepest down):
    the cost is samples + trials x stretches, not their product, however long the contact.
    """

    def __init__(self, data: _Samples, n_pieces: int, onset_degree: int, top_m: float,
                 step_s: float | None = None) -> None:
        self.data = data
        self.n_pieces = n_pieces
        self.onset_terms = (2 if step_s is not None else onset_degree + 1) if onset_degree >= 0 else 0
        self.n_params = 1 + self.onset_terms + n_pieces
        self.onset = data.piece == -1 if self.onset_terms else np.zeros(len(data.f_n), dtype=np.bool_)
        # K(t) over the onset stretch = basis @ its terms: powers of τ, or a constant and a step at step_s
        tau = data.tau_s[self.onset]
        self.basis = np.column_stack([np.ones(len(tau)), tau >= step_s]).astype(np.float64) if step_s is not None \
            else np.column_stack([tau ** k for k in range(self.onset_terms)]) if self.onset_terms \
            else np.zeros((len(tau), 0))
        self.steady = data.piece >= 0
        self.deep = self.steady & (data.y_m > top_m)
        self.shallow_steady = self.steady & ~self.deep
        self.reweight(np.ones(len(data.f_n)))

    def reweight(self, weights: FloatArray) -> None:
        """Set the samples' weights (n,) and the deep samples' sums that depend on them."""
        self.weights = weights
        deep = self.deep
        self._deep_d = np.array([np.sum(m) for m in self._d_moments(deep)])
        piece = self.data.piece[deep]
        self._deep_k = np.array([np.bincount(piece, weights=m, minlength=self.n_pieces)
                                 for m in self._k_moments(deep)])

    def _d_moments(self, sel: Any) -> list[FloatArray]:
        """w ẏ², w ẏ f of the samples ``sel``: D with itself and with the force."""
        d, w = self.data, self.weights[sel]
        v = d.v_m_s[sel]
        return [w * v * v, w * v * d.f_n[sel]]

    def _k_moments(self, sel: Any) -> list[FloatArray]:
        """w y², w y, w, w ẏ y, w ẏ, w y f, w f of the samples ``sel``: the terms of a stretch's K in y_eq."""
        d, w = self.data, self.weights[sel]
        y, v, f = d.y_m[sel], d.v_m_s[sel], d.f_n[sel]
        return [w * y * y, w * y, w, w * v * y, w * v, w * y * f, w * f]

    def normal_equations(self, y_eq: FloatArray) -> _Normal:
        """The normal equations for trial rest positions ``y_eq`` (G,), ascending, none above ``top_m``."""
        d, w = self.data, self.weights
        trials = len(y_eq)
        # sample n is in contact for the first until[n] trials (those below its y)
        until = np.searchsorted(y_eq, d.y_m, side="left")

        def in_contact(sel: Any, moments: list[FloatArray], group: IntArray | None = None,
                       groups: int = 1) -> FloatArray:
            """(M, G, groups) sums of each of the M ``moments`` of the samples ``sel`` over those in
            contact at each trial: binned by until (and group), then summed from the deepest bin down."""
            bins = until[sel] if group is None else until[sel] * groups + group
            size = (trials + 1) * groups
            keys = (bins[None, :] + size * np.arange(len(moments))[:, None]).ravel()
            # weighted counts are float64 already (numpy's stubs type bincount as int)
            binned = np.asarray(np.bincount(keys, weights=np.concatenate(moments), minlength=size * len(moments)),
                                dtype=np.float64).reshape(len(moments), trials + 1, groups)
            sums: FloatArray = np.cumsum(binned[:, ::-1], axis=1)[:, ::-1][:, 1:]
            return sums

        ye = y_eq[:, None]
        h, j = 1 + self.onset_terms, self.n_pieces
        head = np.zeros((trials, h, h))
        rhs_head = np.zeros((trials, h))
        shallow = ~self.deep
        vv, vf = in_contact(shallow, self._d_moments(shallow))[:, :, 0] + self._deep_d[:, None]
        head[:, 0, 0], rhs_head[:, 0] = vv, vf
        if self.onset_terms:
            on = self.onset
            wo, yo, vo, fo = w[on], d.y_m[on], d.v_m_s[on], d.f_n[on]
            # (y - y_eq)² φ_k φ_l for K(t)'s basis functions k <= l; D ẏ with (y - y_eq) φ_k; (y - y_eq) φ_k f
            wb = wo[:, None] * self.basis
            pairs = [(k, m) for k in range(self.onset_terms) for m in range(k, self.onset_terms)]
            squares = in_contact(on, [x for k, m in pairs for x in (wb[:, k] * self.basis[:, m] * yo * yo,
                                                                     wb[:, k] * self.basis[:, m] * yo,
                                                                     wb[:, k] * self.basis[:, m])])[:, :, 0]
            for i, (k, m) in enumerate(pairs):
                moment = squares[3 * i] - 2.0 * y_eq * squares[3 * i + 1] + y_eq * y_eq * squares[3 * i + 2]
                head[:, 1 + k, 1 + m] = head[:, 1 + m, 1 + k] = moment
            cross = [x for k in range(self.onset_terms)
                     for x in (wb[:, k] * vo * yo, wb[:, k] * vo, wb[:, k] * yo * fo, wb[:, k] * fo)]
            terms = in_contact(on, cross)[:, :, 0]
            for k in range(self.onset_terms):
                head[:, 0, 1 + k] = head[:, 1 + k, 0] = terms[4 * k] - y_eq * terms[4 * k + 1]
                rhs_head[:, 1 + k] = terms[4 * k + 2] - y_eq * terms[4 * k + 3]
        st = self.shallow_steady
        yy, y, n, vy, v, yf, f = in_contact(st, self._k_moments(st), d.piece[st], j) + self._deep_k[:, None, :]
        return _Normal(head, vy - ye * v, yy - 2.0 * ye * y + ye * ye * n, rhs_head, yf - ye * f,
                       float(np.sum(w * d.f_n * d.f_n)))

    def predict(self, y_eq: float, coef: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Predicted force (n,) and ∂f/∂y_eq (n,) at one trial rest position."""
        d = self.data
        u = d.y_m - y_eq
        contact = u > 0
        u = np.where(contact, u, 0.0)
        k_t = np.zeros(len(u))
        onset = self.onset
        if self.onset_terms:
            k_t[onset] = self.basis @ coef[1:1 + self.onset_terms]
        steady = self.steady
        k_t[steady] = coef[1 + self.onset_terms + d.piece[steady]]
        k_t = np.where(contact, k_t, 0.0)
        return k_t * u + np.where(contact, coef[0] * d.v_m_s, 0.0), -k_t


def _scaled_solve(normal: FloatArray, rhs: FloatArray) -> FloatArray:
    """Solutions (G, H) of the systems normal (G, H, H) x = rhs (G, H), scaled to a unit diagonal first."""
    scale = np.sqrt(np.maximum(np.einsum("gii->gi", normal), 1e-300))
    a = normal / (scale[:, :, None] * scale[:, None, :]) + 1e-12 * np.eye(normal.shape[1])[None]
    out: FloatArray = np.linalg.solve(a, (rhs / scale)[..., None])[..., 0] / scale
    return out


def _solve(ne: _Normal) -> tuple[FloatArray, FloatArray]:
    """Least squares from the normal equations of each trial with D (parameter 0) >= 0: coefficients (G, P), RSS (G,).

    Each stretch's K is eliminated first (K_j = (rhs_j - cross_j D) / diag_j); what is left is the
    small system of D and the onset terms.
    """
    inverse = np.where(ne.diag > 0, 1.0 / np.where(ne.diag > 0, ne.diag, 1.0), 0.0)  # no sample in contact: K = 0
    head, rhs = ne.head.copy(), ne.rhs_head.copy()
    head[:, 0, 0] -= np.sum(ne.cross * ne.cross * inverse, axis=1)
    rhs[:, 0] -= np.sum(ne.cross * ne.rhs_k * inverse, axis=1)
    top = _scaled_solve(head, rhs)
    negative = top[:, 0] < 0
    if negative.any():  # D_e >= 0: the best fit without the damping term
        rows = np.flatnonzero(negative)
        top[rows] = 0.0
        if head.shape[1] > 1:
            top[rows, 1:] = _scaled_solve(ne.head[rows][:, 1:, 1:], ne.rhs_head[rows][:, 1:])
    k = (ne.rhs_k - ne.cross * top[:, :1]) * inverse
    coef = np.concatenate([top, k], axis=1)
    quadratic = (np.einsum("gi,gij,gj->g", top, ne.head, top) + 2.0 * top[:, 0] * np.sum(ne.cross * k, axis=1)
                 + np.sum(ne.diag * k * k, axis=1))
    rss = ne.ff - 2.0 * (np.sum(top * ne.rhs_head, axis=1) + np.sum(k * ne.rhs_k, axis=1)) + quadratic
    return coef, rss


def _profile(layout: _Layout, y_lo: float, y_hi: float, open_lo: bool, open_hi: bool, guess_m: float, sign: float,
             model: str) -> tuple[RestFit, float] | None:
    """Grid search of y_eq for one model of K(t), then Huber weights from its residuals and again.

    Returns the fit (x_eq = ``guess_m + sign * y_eq`` in the base frame, ``model`` naming K(t) at the
    onset) and its BIC, which :func:`fit_rest_position` compares across models."""
    coarse = np.arange(y_lo, y_hi + 0.5 * COARSE_STEP_M, COARSE_STEP_M)
    if len(coarse) < 3:
        coarse = np.linspace(y_lo, y_hi, 3)
    d = layout.data
    y_best, rss_best = 0.0, np.inf
    coef_best: FloatArray = np.zeros(layout.n_params)
    for _ in range(2):
        rss = _solve(layout.normal_equations(coarse))[1]
        start = float(coarse[int(np.nanargmin(rss))])
        fine = np.clip(start + np.arange(-COARSE_STEP_M, COARSE_STEP_M + 0.5 * FINE_STEP_M, FINE_STEP_M), y_lo, y_hi)
        coef, rss_fine = _solve(layout.normal_equations(fine))
        i = int(np.nanargmin(rss_fine))
        y_best, coef_best, rss_best = float(fine[i]), coef[i], float(rss_fine[i])
        # Huber weights (1.5 robust sigmas): a few wild samples must not pull the kink
        prediction, _ = layout.predict(y_best, coef_best)
        residual = d.f_n - prediction
        sigma = 1.4826 * float(np.median(np.abs(residual - np.median(residual))))
        if not sigma > 0:
            break
        layout.reweight(np.minimum(1.0, 1.5 * sigma / np.maximum(np.abs(residual), 1e-300)))
    if not np.isfinite(rss_best):
        return None
    stiffness = coef_best[1:]
    onset_terms = layout.onset_terms
    k_at = np.concatenate([stiffness[:1] if onset_terms else [], stiffness[onset_terms:]])
    if not len(k_at) or not (k_at > 0).all():
        return None
    on_edge = (open_lo and y_best <= y_lo + COARSE_STEP_M) or (open_hi and y_best >= y_hi - COARSE_STEP_M)
    on_bound = (not open_lo and y_best <= y_lo + FINE_STEP_M) or (not open_hi and y_best >= y_hi - FINE_STEP_M)
    cov, residual_rms = _covariance(layout, y_best, coef_best)
    y_std = float(np.sqrt(max(cov[-1, -1], 0.0)))
    k_var = np.diag(cov)[1:-1]
    k_std = np.sqrt(np.maximum(np.concatenate([k_var[:1] if onset_terms else [], k_var[onset_terms:]]), 0.0))
    n = len(d.f_n)
    bic = n * np.log(max(rss_best, 1e-300) / n) + (layout.n_params + 1) * np.log(n)
    fit = RestFit(guess_m + sign * y_best, y_std, tuple(float(v) for v in k_at), tuple(float(v) for v in k_std),
                  float(coef_best[0]), model, n, on_edge, residual_rms, onset_terms - 1, on_bound)
    return fit, float(bic)


def _covariance(layout: _Layout, y_eq: float, coef: FloatArray) -> tuple[FloatArray, float]:
    """Covariance (P + 1, P + 1) of [parameters, y_eq] (Gauss-Newton, Huber weights, residual autocorrelation
    inflation) and the weighted residual RMS [N]."""
    d, w = layout.data, layout.weights
    prediction, d_dy = layout.predict(y_eq, coef)
    residual = d.f_n - prediction
    p = layout.n_params
    info = np.zeros((p + 1, p + 1))
    info[:p, :p], _ = layout.normal_equations(np.array([y_eq])).dense(0)
    # the y_eq column of the Jacobian is -K(t) in contact: its products with the others and itself
    contact = d.y_m > y_eq
    u = np.where(contact, d.y_m - y_eq, 0.0)
    wd = w * d_dy
    info[0, p] = float(np.sum(np.where(contact, d.v_m_s, 0.0) * wd))
    onset = layout.onset
    for k in range(layout.onset_terms):
        info[1 + k, p] = float(np.sum(u[onset] * layout.basis[:, k] * wd[onset]))
    steady = layout.steady
    info[1 + layout.onset_terms:p, p] = np.bincount(d.piece[steady], weights=u[steady] * wd[steady],
                                                    minlength=layout.n_pieces)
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
