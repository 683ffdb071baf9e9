"""Linear passes over sorted int64 timelines (numba), for hour-long 1 kHz logs.

``np.searchsorted`` costs a binary search per key; when the keys are sorted too (window ends
around every stamp, one stream's stamps in another's), a two-pointer merge gives the same indices
in one linear pass.  Unsorted keys fall back to ``np.searchsorted``.

The other kernels replace chains of whole-array numpy passes (masks, ``np.where``, temporaries)
by one loop each, with the same floating-point operations in the same order: their results are
bit-identical to the numpy forms they replace (tests/test_timeline.py compares them).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from deftrack_cli.model import FloatArray, IntArray


@njit(cache=True, nogil=True)
def _sorted_keys(keys: Any) -> bool:  # pragma: no cover - compiled
    ordered = True
    for i in range(1, keys.shape[0]):
        if not keys[i] >= keys[i - 1]:  # also False for NaN (np.searchsorted sorts NaN last)
            ordered = False
            break
    if ordered and keys.shape[0] == 1 and keys[0] != keys[0]:
        ordered = False
    return ordered


@njit(cache=True, nogil=True)
def _merge_search(stamps: Any, keys: Any, offset: Any, right: bool, out: Any) -> None:  # pragma: no cover
    """out[i] = np.searchsorted(stamps, keys[i] + offset, side); keys sorted."""
    j = 0
    n = stamps.shape[0]
    for i in range(keys.shape[0]):
        key = keys[i] + offset
        if right:
            while j < n and stamps[j] <= key:
                j += 1
        else:
            while j < n and stamps[j] < key:
                j += 1
        out[i] = j


def search_sorted(stamps_ns: IntArray, keys_ns: IntArray, side: str = "left", offset_ns: int = 0) -> IntArray:
    """``np.searchsorted(stamps_ns, keys_ns + offset_ns, side)`` for sorted int64 ``stamps_ns``; (M,) int64.

    ``offset_ns`` shifts every key (window ends ``t ± half``) without an (M,) temporary.
    """
    stamps = np.ascontiguousarray(stamps_ns, dtype=np.int64)
    keys = np.ascontiguousarray(keys_ns, dtype=np.int64)
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    if not _sorted_keys(keys):
        out: IntArray = np.searchsorted(stamps, keys + offset_ns, side=side)  # type: ignore[call-overload]
        return out
    result = np.empty(len(keys), dtype=np.int64)
    _merge_search(stamps, keys, int(offset_ns), side == "right", result)
    return result


def is_sorted(values: Any) -> bool:
    """Whether (N,) ``values`` never decrease (no NaN): one compiled pass."""
    return bool(_sorted_keys(np.ascontiguousarray(values)))


def search_sorted_float(stamps: FloatArray, keys: FloatArray, side: str = "left") -> IntArray:
    """``np.searchsorted(stamps, keys, side)`` for sorted float64 ``stamps`` without NaN; (M,) int64.

    Keys that are not sorted (or hold NaN) take numpy's binary search.
    """
    edges = np.ascontiguousarray(stamps, dtype=np.float64)
    values = np.ascontiguousarray(keys, dtype=np.float64)
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    if not _sorted_keys(values):
        out: IntArray = np.searchsorted(edges, values, side=side)  # type: ignore[call-overload]
        return out
    result = np.empty(len(values), dtype=np.int64)
    _merge_search(edges, values, 0.0, side == "right", result)
    return result


def true_runs(mask: Any) -> tuple[IntArray, IntArray]:
    """Start and stop (exclusive) indices of the runs of True in the (N,) bool ``mask``, in order."""
    padded = np.concatenate([[False], np.asarray(mask, dtype=np.bool_), [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return edges[0::2], edges[1::2]


def sorted_range(t_ns: IntArray, start_ns: int | None, stop_ns: int | None, *, inclusive: bool = False) -> slice:
    """The rows of sorted ``t_ns`` with ``start_ns <= t < stop_ns`` (``<=`` with ``inclusive``) as a slice.

    The same rows as the mask ``(t_ns >= start_ns) & (t_ns < stop_ns)``, without an (N,) mask or
    a gathered copy; None leaves that side open.
    """
    lo = 0 if start_ns is None else int(np.searchsorted(t_ns, start_ns, side="left"))
    hi = len(t_ns) if stop_ns is None else int(np.searchsorted(t_ns, stop_ns, side="right" if inclusive else "left"))
    return slice(lo, max(lo, hi))


def interp_at(x: float, xp: Any, fp: Any) -> float:
    """``np.interp(x, xp.astype(float), fp)`` for one point: numpy on the few samples around it (same result).

    np.interp reads only the bracketing pair of samples (and the ends, for ``x`` outside): an
    hour-long ``xp`` costs a binary search here instead of a float copy and a pass.  Integer
    ``xp`` (ns stamps) is searched as integers; their rounding to float64 can move the bracket by
    one sample at most, which the margin of the slice covers.
    """
    n = len(xp)
    if n <= 8 or not math.isfinite(x):
        return float(np.interp(x, np.asarray(xp, dtype=np.float64), fp))
    key: Any = math.floor(x) if np.asarray(xp).dtype.kind in "iu" else x
    j = int(np.searchsorted(xp, key, side="right"))
    lo, hi = max(0, j - 3), min(n, j + 3)
    return float(np.interp(x, np.asarray(xp[lo:hi], dtype=np.float64), fp[lo:hi]))


@njit(cache=True, nogil=True)
def _all_finite(values: Any) -> bool:  # pragma: no cover - compiled
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            v = values[i, j]
            if v - v != 0.0:  # NaN and ±inf give NaN
                return False
    return True


def all_finite(values: FloatArray) -> bool:
    """``np.isfinite(values).all()`` for (N, C) float64 values (views too), without an (N, C) mask."""
    block = np.asarray(values, dtype=np.float64)
    if block.ndim == 1:
        block = block.reshape(-1, 1)
    if block.ndim != 2 or block.shape[0] == 0:
        return bool(np.isfinite(block).all())
    return bool(_all_finite(block))


@njit(cache=True, nogil=True)
def _column_ranges(values: Any, lo: Any, hi: Any) -> bool:  # pragma: no cover - compiled
    """Per-column min and max into lo, hi; False when a NaN was met (then lo/hi are not used)."""
    for j in range(values.shape[1]):
        lo[j] = values[0, j]
        hi[j] = values[0, j]
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            v = values[i, j]
            if v != v:
                return False
            if v < lo[j]:
                lo[j] = v
            elif v > hi[j]:
                hi[j] = v
    return True


def column_ptp(values: FloatArray) -> FloatArray:
    """``np.ptp(values, axis=0)`` for (N, C) float64 values, N >= 1: one pass, no temporaries (C,)."""
    block = np.asarray(values, dtype=np.float64)
    lo = np.empty(block.shape[1])
    hi = np.empty(block.shape[1])
    if not _column_ranges(block, lo, hi):
        out: FloatArray = np.ptp(block, axis=0)  # NaN somewhere: numpy's propagation rules
        return out
    spread: FloatArray = hi - lo
    return spread


@njit(cache=True, nogil=True)
def _window_bounds(t: Any, half: int, lo: Any, hi: Any) -> None:  # pragma: no cover - compiled
    """lo[i] = searchsorted(t, t[i] - half, left), hi[i] = searchsorted(t, t[i] + half, right)."""
    n = t.shape[0]
    j = 0
    k = 0
    for i in range(n):
        low = t[i] - half
        while j < n and t[j] < low:
            j += 1
        lo[i] = j
        high = t[i] + half
        while k < n and t[k] <= high:
            k += 1
        hi[i] = k


def window_bounds(t_ns: IntArray, half_ns: int) -> tuple[IntArray, IntArray]:
    """First index at or after ``t - half_ns`` and first index after ``t + half_ns`` per stamp of sorted
    ``t_ns`` (N,): ``np.searchsorted(t_ns, t_ns ∓ half_ns, side=left / right)`` in one pass."""
    t = np.ascontiguousarray(t_ns, dtype=np.int64)
    lo = np.empty(len(t), dtype=np.int64)
    hi = np.empty(len(t), dtype=np.int64)
    if len(t) and not _sorted_keys(t):
        return np.searchsorted(t, t - half_ns, side="left"), np.searchsorted(t, t + half_ns, side="right")
    _window_bounds(t, int(half_ns), lo, hi)
    return lo, hi


@njit(cache=True, nogil=True)
def _moving_average(values: Any, lo: Any, hi: Any, out: Any) -> None:  # pragma: no cover - compiled
    """out[i] = (csum[hi[i]] - csum[lo[i]]) / max(hi[i] - lo[i], 1), csum the prefix sums of values."""
    n = values.shape[0]
    csum = np.empty(n + 1)
    csum[0] = 0.0
    acc = 0.0
    for i in range(n):
        acc = values[i] if i == 0 else acc + values[i]  # as np.cumsum: starts at the first value (-0.0 stays)
        csum[i + 1] = acc
    for i in range(lo.shape[0]):
        count = hi[i] - lo[i]
        if count < 1:
            count = 1
        out[i] = (csum[hi[i]] - csum[lo[i]]) / count


def moving_sums_mean(values: FloatArray, lo: IntArray, hi: IntArray) -> FloatArray:
    """Means of ``values`` over the index windows ``[lo, hi)`` from prefix sums; (N,) float64.

    Same arithmetic as ``(csum[hi] - csum[lo]) / np.maximum(hi - lo, 1)`` with
    ``csum = [0, cumsum(values)]`` (sequential sums, as np.cumsum).
    """
    out = np.empty(len(lo))
    _moving_average(np.asarray(values, dtype=np.float64), np.ascontiguousarray(lo, dtype=np.int64),
                    np.ascontiguousarray(hi, dtype=np.int64), out)
    return out


@njit(cache=True, nogil=True)
def _linear_speed(t: Any, p: Any, lo_s: Any, hi_s: Any, lo_w: Any, hi_w: Any, out: Any) -> None:  # pragma: no cover
    """Speed of the smoothed position between the window ends (see phases.linear_speed_m_s)."""
    n = t.shape[0]
    last = n - 1
    smooth = np.empty(n)
    csum = np.empty(n + 1)
    out[:] = 0.0
    for a in range(p.shape[1]):
        csum[0] = 0.0
        acc = 0.0
        for i in range(n):
            acc = p[i, a] if i == 0 else acc + p[i, a]
            csum[i + 1] = acc
        for i in range(n):
            count = hi_s[i] - lo_s[i]
            if count < 1:
                count = 1
            smooth[i] = (csum[hi_s[i]] - csum[lo_s[i]]) / count
        for i in range(n):
            lo = min(max(lo_w[i], 0), last)
            hi = min(max(hi_w[i] - 1, 0), last)
            step = smooth[hi] - smooth[lo]
            out[i] += step * step
    for i in range(n):
        lo = min(max(lo_w[i], 0), last)
        hi = min(max(hi_w[i] - 1, 0), last)
        span = (t[hi] - t[lo]) * 1e-9
        if span < 1e-9:
            span = 1e-9
        out[i] = np.sqrt(out[i]) / span


def linear_speed(t_ns: IntArray, position_m: FloatArray, smooth_half_ns: int, window_half_ns: int) -> FloatArray:
    """Speed [m/s] (N,) between the positions averaged over ``± smooth_half_ns`` at the ends of the window
    ``± window_half_ns`` around each stamp of sorted ``t_ns`` (N,); position (N, C) [m]."""
    t = np.ascontiguousarray(t_ns, dtype=np.int64)
    lo_s, hi_s = window_bounds(t, smooth_half_ns)
    lo_w, hi_w = window_bounds(t, window_half_ns)
    out = np.empty(len(t))
    _linear_speed(t, np.asarray(position_m, dtype=np.float64), lo_s, hi_s, lo_w, hi_w, out)
    return out


@njit(cache=True, nogil=True)
def first_finite_row(values: Any) -> int:  # pragma: no cover - compiled
    """Index of the first row of (N, C) ``values`` with a finite entry, -1 when there is none."""
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            v = values[i, j]
            if v - v == 0.0:
                return i
    return -1


@njit(cache=True, nogil=True)
def _pick_axis(k_x: Any, k_y: Any, k_z: Any, f_x: Any, f_y: Any, f_z: Any, x_x: Any, x_y: Any, x_z: Any,
               picked_k: Any, picked_x: Any) -> None:  # pragma: no cover - compiled
    for i in range(picked_k.shape[0]):
        best = -np.inf
        k_best = np.nan
        x_best = np.nan
        for a in range(3):
            k = k_x[i] if a == 0 else (k_y[i] if a == 1 else k_z[i])
            f = abs(f_x[i] if a == 0 else (f_y[i] if a == 1 else f_z[i]))
            if k - k == 0.0 and f - f == 0.0 and f > best:
                best = f
                k_best = k
                x_best = x_x[i] if a == 0 else (x_y[i] if a == 1 else x_z[i])
        picked_k[i] = k_best
        picked_x[i] = x_best


def pick_strongest_axis(stiffness: tuple[FloatArray, ...], force: tuple[FloatArray, ...],
                        deformation: tuple[FloatArray, ...]) -> tuple[FloatArray, FloatArray]:
    """Per sample, the stiffness and deformation of the axis (x, y, z order, first on ties) whose force
    has the largest magnitude among the axes with a finite stiffness and force; NaN when there is none.

    Each argument: three (N,) arrays, one per axis.  Returns (deformation (N,), stiffness (N,)).
    """
    cols = [np.asarray(c, dtype=np.float64) for c in (*stiffness, *force, *deformation)]
    n = len(cols[0])
    picked_k = np.empty(n)
    picked_x = np.empty(n)
    _pick_axis(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[6], cols[7], cols[8], picked_k, picked_x)
    return picked_x, picked_k


@njit(cache=True, nogil=True)
def _first_quiet(t: Any, active: Any, start: int, stop: int, window_ns: int) -> int:  # pragma: no cover
    """First index of a run of inactive samples in [start, stop) lasting >= window_ns, -1 if none.

    A run's duration reaches from its first sample to the next active sample, or to the last
    sample before ``stop`` (phases._first_steady).
    """
    run = -1
    for i in range(start, stop):
        if active[i]:
            if run >= 0 and t[i] - t[run] >= window_ns:
                return run
            run = -1
        elif run < 0:
            run = i
    if run >= 0 and t[stop - 1] - t[run] >= window_ns:
        return run
    return -1


def first_quiet(t_ns: IntArray, active: Any, start: int, stop: int, window_ns: int) -> int | None:
    """Index of the first sample in ``[start, stop)`` from which ``active`` (N,) bool stays False for
    ``window_ns`` (see :func:`deftrack_cli.phases._first_steady`), None when no stretch does."""
    stop = min(stop, len(active))
    if stop <= start:
        return None
    found = _first_quiet(np.asarray(t_ns, dtype=np.int64), np.asarray(active, dtype=np.bool_), int(start), int(stop),
                         int(window_ns))
    return None if found < 0 else int(found)


@njit(cache=True, nogil=True)
def _off_band(t: Any, deformation: Any, half: int, desired: float, band: float,
              out: Any) -> None:  # pragma: no cover - compiled
    n = deformation.shape[0]
    sums = np.empty(n + 1)
    counts = np.empty(n + 1)
    sums[0] = 0.0
    counts[0] = 0.0
    acc = 0.0
    seen = 0.0
    for i in range(n):
        d = deformation[i]
        finite = d - d == 0.0
        v = d if finite else 0.0  # np.where(finite, d, 0.0), summed as np.cumsum does
        acc = v if i == 0 else acc + v
        seen += 1.0 if finite else 0.0
        sums[i + 1] = acc
        counts[i + 1] = seen
    lo = 0
    hi = 0
    for i in range(n):
        # the window [t - half, t + half] as window_bounds gives it (two pointers, no index arrays)
        while lo < n and t[lo] < t[i] - half:
            lo += 1
        while hi < n and t[hi] <= t[i] + half:
            hi += 1
        d = deformation[i]
        if d - d != 0.0:
            out[i] = True  # NaN is off the band
            continue
        width = hi - lo
        if width < 1:
            width = 1
        mean = (sums[hi] - sums[lo]) / width
        share = (counts[hi] - counts[lo]) / width
        if share < 1e-12:
            share = 1e-12
        mean /= share
        out[i] = not (abs(mean - desired) <= band)


def off_band(t_ns: IntArray, deformation_m: FloatArray, half_ns: int, desired_m: float, band_m: float) -> Any:
    """(N,) bool: the deformation averaged over its finite samples within ``± half_ns`` (moving averages
    of the zero-filled values and of the finite mask, divided) is farther than ``band_m`` from
    ``desired_m``, or the sample is NaN.  Same arithmetic as the numpy form in phases.segment_phases."""
    t = np.ascontiguousarray(t_ns, dtype=np.int64)
    if len(t) and not _sorted_keys(t):
        raise ValueError("off_band needs sorted stamps")
    out = np.empty(len(t), dtype=np.bool_)
    _off_band(t, np.asarray(deformation_m, dtype=np.float64), int(half_ns), float(desired_m), float(band_m), out)
    return out


@njit(cache=True, nogil=True)
def last_finite(values: Any) -> int:  # pragma: no cover - compiled
    """Index of the last finite entry of (N,) ``values``, -1 when there is none."""
    for i in range(values.shape[0] - 1, -1, -1):
        v = values[i]
        if v - v == 0.0:
            return i
    return -1



@njit(cache=True, nogil=True)
def _constant_runs(t_s: Any, truth: Any, min_duration_s: float, rel_tol: float, starts: Any,
                   stops: Any) -> int:  # pragma: no cover - compiled
    count = 0
    run = -1
    n = truth.shape[0]
    for i in range(n):
        same = False
        if i < n - 1:
            scale = abs(truth[i + 1])
            if not scale >= 1e-12 and scale == scale:  # np.maximum(|x|, 1e-12), NaN kept
                scale = 1e-12
            same = abs(truth[i + 1] - truth[i]) <= rel_tol * scale
        if same:
            if run < 0:
                run = i
        elif run >= 0:
            if t_s[i] - t_s[run] >= min_duration_s:
                if starts.shape[0]:
                    starts[count] = run
                    stops[count] = i + 1
                count += 1
            run = -1
    return count


def constant_runs(t_s: FloatArray, truth: FloatArray, min_duration_s: float, rel_tol: float) -> list[tuple[int, int]]:
    """Index ranges [i0, i1) of (N,) ``truth`` whose neighbours differ by at most ``rel_tol`` of the later
    one (at least 1e-12) and that last ``min_duration_s`` in (N,) ``t_s``: metrics.constant_segments."""
    values = np.asarray(truth, dtype=np.float64)
    times = np.asarray(t_s, dtype=np.float64)
    room = _constant_runs(times, values, float(min_duration_s), float(rel_tol), np.empty(0, np.int64),
                          np.empty(0, np.int64))  # counting pass: exact arrays, not N/2 of them
    starts = np.empty(room, dtype=np.int64)
    stops = np.empty(room, dtype=np.int64)
    count = _constant_runs(times, values, float(min_duration_s), float(rel_tol), starts, stops)
    return [(int(i), int(j)) for i, j in zip(starts[:count], stops[:count], strict=True)]


@njit(cache=True, nogil=True)
def _relative_errors(estimate: Any, truth: Any, excluded: Any, out: Any) -> int:  # pragma: no cover - compiled
    count = 0
    r = 0
    for i in range(estimate.shape[0]):
        while r < excluded.shape[0] and excluded[r, 1] <= i:
            r += 1
        if r < excluded.shape[0] and excluded[r, 0] <= i:
            continue
        e = estimate[i]
        g = truth[i]
        if e - e == 0.0 and g - g == 0.0 and g > 0:
            if out.shape[0]:
                out[count] = abs(e - g) / g
            count += 1
    return count


def relative_errors(estimate: FloatArray, truth: FloatArray, excluded: Any = ()) -> FloatArray:
    """``|estimate - truth| / truth`` (M,) at the samples where both are finite and truth > 0, outside the
    index ranges ``excluded`` ((start, stop) pairs, in any order): the numpy form
    ``np.abs(e[ok] - g[ok]) / g[ok]`` in one pass and one array."""
    e = np.asarray(estimate, dtype=np.float64)
    merged: list[list[int]] = []
    for lo, hi in sorted((int(lo), int(hi)) for lo, hi in excluded):
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        elif hi > lo:
            merged.append([lo, hi])
    ranges = np.asarray(merged, dtype=np.int64).reshape(-1, 2)
    g = np.asarray(truth, dtype=np.float64)
    out = np.empty(_relative_errors(e, g, ranges, np.empty(0)))  # counting pass: an exact array
    _relative_errors(e, g, ranges, out)
    return out


@njit(cache=True, nogil=True)
def _held_column(rows: Any, values: Any, axis: int, out: Any) -> None:  # pragma: no cover - compiled
    for i in range(rows.shape[0]):
        r = rows[i]
        out[i] = values[r, axis] if r >= 0 else np.nan


def held_column(rows: IntArray, values: FloatArray, axis: int) -> FloatArray:
    """``np.where(rows >= 0, values[max(rows, 0), axis], nan)`` (N,): a zero-order hold through the
    rows of :func:`search_sorted` (``side="right"`` minus one)."""
    out = np.empty(len(rows))
    _held_column(np.asarray(rows, dtype=np.int64), np.asarray(values, dtype=np.float64), int(axis), out)
    return out


@njit(cache=True, nogil=True)
def _finite_differences(values: Any, reference: Any, out: Any) -> int:  # pragma: no cover - compiled
    count = 0
    for i in range(values.shape[0]):
        v = values[i]
        if v - v == 0.0:
            if out.shape[0]:
                out[count] = reference[i] - v
            count += 1
    return count


def finite_differences(values: FloatArray, reference: FloatArray) -> FloatArray:
    """``reference[ok] - values[ok]`` with ``ok = np.isfinite(values)``, (M,), in one pass."""
    v = np.asarray(values, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    out = np.empty(_finite_differences(v, r, np.empty(0)))  # counting pass: an exact array
    _finite_differences(v, r, out)
    return out


@njit(cache=True, nogil=True)
def _finite_pair_span(a: Any, b: Any) -> Any:  # pragma: no cover - compiled
    """(first, stop, count) of the rows where both a and b are finite."""
    first = -1
    last = -1
    count = 0
    for i in range(a.shape[0]):
        x = a[i]
        y = b[i]
        if x - x == 0.0 and y - y == 0.0:
            if first < 0:
                first = i
            last = i
            count += 1
    return first, last + 1, count


def finite_pair_rows(a: FloatArray, b: FloatArray) -> Any:
    """The rows where (N,) ``a`` and ``b`` are both finite: a slice when they are consecutive (the usual
    estimate inside one contact: views instead of gathered copies), the boolean mask otherwise."""
    first, stop, count = _finite_pair_span(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    if count == stop - first:
        return slice(max(first, 0), max(stop, 0))
    return np.isfinite(a) & np.isfinite(b)



@njit(cache=True, nogil=True)
def _window_sums(edges: Any, t: Any, f: Any, y: Any, counts: Any, f_sum: Any, y_sum: Any) -> None:  # pragma: no cover
    j = 0
    n = edges.shape[0]
    for i in range(t.shape[0]):
        while j < n and edges[j] <= t[i]:
            j += 1
        b = j - 1  # np.searchsorted(edges, t, "right") - 1
        counts[b] += 1
        f_sum[b] += f[i]
        y_sum[b] += y[i]


def window_sums(edges: FloatArray, t: FloatArray, f: FloatArray, y: FloatArray) -> tuple[IntArray, FloatArray,
                                                                                        FloatArray]:
    """Per window ``[edges[b], edges[b + 1])`` (sorted float64 edges, ``edges[0] <= t[0]``, sorted ``t``):
    the sample count and the sums of ``f`` and ``y`` (M,) in sample order, i.e. ``np.bincount(which)``,
    ``np.bincount(which, f)``, ``np.bincount(which, y)`` with ``which = searchsorted(edges, t, "right") - 1``
    (length ``len(edges)``; windows past the last sample are empty) in one pass."""
    e = np.ascontiguousarray(edges, dtype=np.float64)
    times = np.ascontiguousarray(t, dtype=np.float64)
    if len(times) and (not _sorted_keys(times) or not _sorted_keys(e) or not len(e) or e[0] > times[0]):
        raise ValueError("window_sums needs sorted stamps and edges that start at or before the first stamp")
    counts = np.zeros(len(e), dtype=np.int64)
    f_sum = np.zeros(len(e))
    y_sum = np.zeros(len(e))
    _window_sums(e, times, np.asarray(f, dtype=np.float64), np.asarray(y, dtype=np.float64), counts, f_sum, y_sum)
    return counts, f_sum, y_sum

def warm_up_kernels() -> None:
    """Call every kernel above once on a few samples laid out as a log's streams are (read-only stamps,
    read-only column views of (N, 7) pose and (N, 6) wrench values, writable contiguous (N, 3)
    estimates), so that numba loads the machine code of exactly those signatures from its cache now
    (a background thread while the log is read) instead of at first use."""
    t = np.arange(0, 40_000_000, 1_000_000, dtype=np.int64)
    pose = np.linspace(0.0, 1.0, len(t) * 7).reshape(-1, 7)
    wrench = np.linspace(0.0, 1.0, len(t) * 6).reshape(-1, 6)
    truth = np.linspace(0.0, 1.0, len(t) * 3).reshape(-1, 3)
    for frozen in (t, pose, wrench, truth):  # a Stream's arrays are read-only (a numba type of their own)
        frozen.setflags(write=False)
    estimate = np.linspace(0.0, 1.0, len(t) * 3).reshape(-1, 3)
    search_sorted(t, t, "left", 0)
    search_sorted_float(t.astype(np.float64), t.astype(np.float64), "right")
    all_finite(pose[:, :3])
    all_finite(wrench[:, :3])
    all_finite(np.ones(3))
    column_ptp(pose[:, 3:])
    moving_sums_mean(pose[:, 0], *window_bounds(t, 2_000_000))
    linear_speed(t, pose[:, :3], 1_000_000, 2_000_000)
    first_finite_row(estimate)
    columns = tuple(estimate[:, a] for a in range(3))
    pick_strongest_axis(columns, columns, columns)
    first_quiet(t, estimate[:, 0] > 0.5, 0, len(t), 2_000_000)
    contiguous = np.ones(len(t))  # a truth column, a picked deformation: contiguous (N,)
    off_band(t, contiguous, 2_000_000, 0.5, 0.1)
    last_finite(estimate[:, 0])
    constant_runs(t.astype(np.float64), contiguous, 0.2, 1e-6)
    relative_errors(estimate[:, 0], contiguous, [(0, 2)])
    held_column(np.arange(len(t)) - 1, truth, 0)
    finite_differences(estimate[:, 0], np.broadcast_to(0.002, len(t)))
    finite_pair_rows(estimate[:, 0], contiguous)
    window_sums(np.zeros(2), contiguous, contiguous, contiguous)
