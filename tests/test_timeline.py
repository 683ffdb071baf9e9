from __future__ import annotations

import numpy as np
import pytest

from deftrack_cli.metrics import constant_segments, truth_at
from deftrack_cli.model import median_period
from deftrack_cli.phases import linear_speed_m_s, moving_average, window_bounds
from deftrack_cli.timeline import search_sorted


@pytest.mark.parametrize("side", ["left", "right"])
def test_search_sorted_equals_numpy(side: str) -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        stamps = np.sort(rng.integers(0, 40, rng.integers(0, 25)))
        keys = np.sort(rng.integers(-5, 50, rng.integers(0, 25)))
        for offset in (-7, 0, 4):
            np.testing.assert_array_equal(search_sorted(stamps, keys, side, offset),
                                          np.searchsorted(stamps, keys + offset, side=side))
        shuffled = rng.integers(-5, 50, 12)  # unsorted keys take numpy's binary search
        np.testing.assert_array_equal(search_sorted(stamps, shuffled, side),
                                      np.searchsorted(stamps, shuffled, side=side))
    with pytest.raises(ValueError):
        search_sorted(np.arange(3), np.arange(3), "middle")


def test_window_helpers_equal_the_binary_search_forms() -> None:
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.integers(1, 3_000_000, 2000)).astype(np.int64)  # irregular, with repeats of gaps
    t[500:510] = t[500]  # duplicated stamps
    t[510:] += 1
    values = rng.standard_normal(2000)
    half = int(0.05 * 0.5e9)
    lo, hi = window_bounds(t, 0.05)
    np.testing.assert_array_equal(lo, np.searchsorted(t, t - half, side="left"))
    np.testing.assert_array_equal(hi, np.searchsorted(t, t + half, side="right"))
    csum = np.concatenate([[0.0], np.cumsum(values)])
    np.testing.assert_array_equal(moving_average(t, values, 0.05), (csum[hi] - csum[lo]) / np.maximum(hi - lo, 1))
    position = np.cumsum(rng.standard_normal((2000, 3)) * 1e-4, axis=0)
    speed = linear_speed_m_s(t, position, 0.05)
    assert speed.shape == (2000,) and np.isfinite(speed).all() and (speed >= 0).all()


def _constant_segments_loop(t_s, truth, min_duration_s=0.2, rel_tol=1e-6):  # type: ignore[no-untyped-def]
    same = np.abs(np.diff(truth)) <= rel_tol * np.maximum(np.abs(truth[1:]), 1e-12)
    out, i, n = [], 0, len(truth)
    while i < n - 1:
        if not same[i]:
            i += 1
            continue
        j = i
        while j < n - 1 and same[j]:
            j += 1
        if t_s[j] - t_s[i] >= min_duration_s:
            out.append((i, j + 1))
        i = j + 1
    return out


def test_constant_segments_equal_the_sample_loop() -> None:
    rng = np.random.default_rng(5)
    for _ in range(300):
        n = int(rng.integers(0, 60))
        truth = rng.integers(0, 3, n).astype(float)
        truth[rng.random(n) < 0.1] = np.nan
        t_s = np.cumsum(rng.random(n) * 0.1)
        assert constant_segments(t_s, truth) == _constant_segments_loop(t_s, truth)


def test_truth_at_holds_the_last_value() -> None:
    truth_t = np.array([10, 20, 30], dtype=np.int64)
    values = np.array([[1.0], [2.0], [3.0]])
    out = truth_at(np.array([5, 10, 15, 20, 35], dtype=np.int64), truth_t, values)[:, 0]
    np.testing.assert_array_equal(out, [np.nan, 1.0, 1.0, 2.0, 3.0])


# ---------------------------------------------------------------------------------------------
# The compiled single passes against the numpy forms they replaced: the same numbers bit for bit
# (np.array_equal plus the sign of zeros, via the bytes), NaN and inf included.

def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _stamps(rng: np.random.Generator, n: int) -> np.ndarray:
    t = 1_700_000_000_000_000_000 + np.cumsum(rng.integers(1, 30_000_000, n)).astype(np.int64)
    if n > 6:
        t[n // 3:n // 3 + 3] = t[n // 3]  # repeated stamps
        t[n // 3 + 3:] += 1
    return t


def _old_moving_average(t: np.ndarray, values: np.ndarray, window_s: float) -> np.ndarray:
    half = int(window_s * 0.5e9)
    lo, hi = np.searchsorted(t, t - half, side="left"), np.searchsorted(t, t + half, side="right")
    csum = np.concatenate([[0.0], np.cumsum(values)])
    return (csum[hi] - csum[lo]) / np.maximum(hi - lo, 1)


def _old_linear_speed(t: np.ndarray, p: np.ndarray, window_s: float) -> np.ndarray:
    half = int(window_s * 0.5e9)
    lo = np.clip(np.searchsorted(t, t - half, side="left"), 0, len(t) - 1)
    hi = np.clip(np.searchsorted(t, t + half, side="right") - 1, 0, len(t) - 1)
    span_s = np.maximum((t[hi] - t[lo]).astype(np.float64) * 1e-9, 1e-9)
    squared = np.zeros(len(t))
    for a in range(p.shape[1]):
        smooth = _old_moving_average(t, p[:, a], window_s / 2)
        step = smooth[hi] - smooth[lo]
        squared += step * step
    return np.sqrt(squared) / span_s


def test_moving_average_and_speed_equal_the_numpy_forms_bit_for_bit() -> None:
    rng = np.random.default_rng(11)
    for k in range(200):
        n = int(rng.integers(2, 300))
        t = _stamps(rng, n)
        pose = rng.standard_normal((n, 7)) * 1e-3 + 0.4
        if k % 5 == 0:
            pose[0, 0] = -0.0  # np.cumsum keeps the sign of a leading -0.0
            pose[:, 1] = 0.0
        if k % 7 == 0:
            pose[n // 2, 2] = np.nan
        position = pose[:, :3]  # a column view, as a stream's position is
        for window_s in (0.05, 0.01, 0.3):
            assert _same_bits(moving_average(t, position[:, 0], window_s), _old_moving_average(t, position[:, 0],
                                                                                              window_s))
            assert _same_bits(linear_speed_m_s(t, position, window_s), _old_linear_speed(t, position, window_s))


def test_small_helpers_equal_numpy() -> None:
    from deftrack_cli.timeline import (
        all_finite,
        column_ptp,
        first_finite_row,
        held_column,
        interp_at,
        is_sorted,
        last_finite,
        search_sorted_float,
        sorted_range,
    )

    rng = np.random.default_rng(12)
    for k in range(300):
        n = int(rng.integers(1, 40))
        block = rng.standard_normal((n, 7))
        if k % 3 == 0:
            block[rng.integers(0, n), rng.integers(0, 7)] = rng.choice([np.nan, np.inf, -np.inf])
        if k % 4 == 0:
            block[:, 3:] = [0.0, 0.0, 0.0, 1.0]
        view = block[:, 3:]
        assert all_finite(view) == bool(np.isfinite(view).all())
        np.testing.assert_array_equal(column_ptp(view), np.ptp(view, axis=0))
        finite_rows = np.flatnonzero(np.isfinite(block[:, :3]).any(axis=1))
        assert first_finite_row(block[:, :3]) == (finite_rows[0] if len(finite_rows) else -1)
        finite = np.flatnonzero(np.isfinite(block[:, 0]))
        assert last_finite(block[:, 0]) == (finite[-1] if len(finite) else -1)
        t = _stamps(rng, n)
        assert is_sorted(t) and (n < 2 or not is_sorted(t[::-1]) or np.all(t == t[0]))
        for _ in range(5):
            x = float(t[rng.integers(0, n)] + rng.integers(-40_000_000, 40_000_000))
            assert interp_at(x, t, block[:, 0]) == np.interp(x, t.astype(np.float64), block[:, 0]) or \
                np.isnan(np.interp(x, t.astype(np.float64), block[:, 0]))
            lo, hi = int(x), int(x) + int(rng.integers(0, 60_000_000))
            np.testing.assert_array_equal(np.arange(n)[sorted_range(t, lo, hi)],
                                          np.flatnonzero((t >= lo) & (t < hi)))
            np.testing.assert_array_equal(np.arange(n)[sorted_range(t, lo, hi, inclusive=True)],
                                          np.flatnonzero((t >= lo) & (t <= hi)))
        edges, keys = np.sort(rng.random(n)), np.sort(rng.random(12) * 1.2 - 0.1)
        for side in ("left", "right"):
            np.testing.assert_array_equal(search_sorted_float(edges, keys, side), np.searchsorted(edges, keys, side))
            keys[3] = np.nan  # NaN keys take numpy's search
            np.testing.assert_array_equal(search_sorted_float(edges, keys, side), np.searchsorted(edges, keys, side))
            keys = np.sort(rng.random(12))
        rows = rng.integers(-1, n, 30)
        np.testing.assert_array_equal(held_column(rows, block, 2),
                                      np.where(rows >= 0, block[np.clip(rows, 0, None), 2], np.nan))


def test_phase_kernels_equal_the_numpy_forms() -> None:
    from deftrack_cli.phases import _first_steady
    from deftrack_cli.timeline import off_band, pick_strongest_axis

    def old_first_steady(t, active, start, stop, window_ns):  # type: ignore[no-untyped-def]
        quiet = ~np.asarray(active[start:stop], dtype=bool)
        if not quiet.any():
            return None
        ts = t[start:stop]
        change = np.diff(np.concatenate([[0], quiet.astype(np.int8), [0]]))
        run_start, run_stop = np.flatnonzero(change == 1), np.flatnonzero(change == -1)
        run_end_t = np.where(run_stop < len(ts), ts[np.minimum(run_stop, len(ts) - 1)], ts[-1])
        ok = np.flatnonzero(run_end_t - ts[run_start] >= window_ns)
        return int(start + run_start[ok[0]]) if len(ok) else None

    rng = np.random.default_rng(13)
    for k in range(300):
        n = int(rng.integers(1, 120))
        t = _stamps(rng, n)
        active = rng.random(n) < rng.random()
        start, stop = sorted(int(v) for v in rng.integers(0, n + 1, 2))
        for window_ns in (0, 20_000_000, 200_000_000):
            assert _first_steady(t, active, start, stop, window_ns) == old_first_steady(t, active, start, stop,
                                                                                      window_ns)
        deformation = rng.random(n) * 4e-3
        deformation[rng.random(n) < 0.2] = np.nan
        if k % 6 == 0:
            deformation[0] = -0.0
        half = int(0.05 * 0.5e9)
        lo, hi = np.searchsorted(t, t - half, side="left"), np.searchsorted(t, t + half, side="right")
        finite = np.isfinite(deformation)
        zeroed = np.concatenate([[0.0], np.cumsum(np.where(finite, deformation, 0.0))])
        count = np.concatenate([[0.0], np.cumsum(finite.astype(np.float64))])
        smooth = (zeroed[hi] - zeroed[lo]) / np.maximum(hi - lo, 1)
        smooth /= np.maximum((count[hi] - count[lo]) / np.maximum(hi - lo, 1), 1e-12)
        smooth[~finite] = np.nan
        np.testing.assert_array_equal(off_band(t, deformation, half, 2e-3, 0.1 * 2e-3),
                                      ~(np.abs(smooth - 2e-3) <= 0.1 * 2e-3))
        columns = rng.standard_normal((n, 9))
        columns[rng.random((n, 9)) < 0.25] = np.nan
        columns[rng.random((n, 9)) < 0.1] = np.inf
        k_cols, f_cols, x_cols = ([columns[:, 3 * g + a] for a in range(3)] for g in range(3))
        best, want_k, want_x = np.full(n, -np.inf), np.full(n, np.nan), np.full(n, np.nan)
        for a in range(3):
            force = np.abs(f_cols[a])
            better = np.isfinite(k_cols[a]) & np.isfinite(force) & (force > best)
            best[better], want_k[better], want_x[better] = force[better], k_cols[a][better], x_cols[a][better]
        got_x, got_k = pick_strongest_axis(tuple(k_cols), tuple(f_cols), tuple(x_cols))
        assert _same_bits(got_x, want_x) and _same_bits(got_k, want_k)


def test_metric_kernels_equal_the_numpy_forms() -> None:
    from deftrack_cli.metrics import lag_s, nis_statistics, tracking_error
    from deftrack_cli.timeline import finite_pair_rows, relative_errors

    rng = np.random.default_rng(14)
    for k in range(200):
        n = int(rng.integers(1, 200))
        estimate, truth = rng.random(n) * 3000, rng.choice([0.0, 1000.0, 2500.0, -5.0], n)
        estimate[rng.random(n) < 0.2] = np.nan
        truth[rng.random(n) < 0.1] = np.nan
        excluded = [tuple(sorted(int(v) for v in rng.integers(0, n + 1, 2))) for _ in range(int(rng.integers(0, 4)))]
        keep = np.isfinite(estimate) & np.isfinite(truth) & (truth > 0)
        for lo, hi in excluded:
            keep[lo:hi] = False
        assert _same_bits(relative_errors(estimate, truth, excluded),
                          np.abs(estimate[keep] - truth[keep]) / truth[keep])
        rows = finite_pair_rows(estimate, truth)
        both = np.isfinite(estimate) & np.isfinite(truth)
        np.testing.assert_array_equal(np.arange(n)[rows], np.flatnonzero(both))
        desired = np.full(n, 2e-3)
        ok = np.isfinite(estimate)
        err = desired[ok] - estimate[ok] * 1e-6
        want = ({"rms_m": float(np.sqrt(np.mean(err**2))), "final_m": float(abs(np.mean(err[int(0.6 * len(err)):])))}
                if ok.any() else None)
        got = tracking_error(estimate * 1e-6, np.broadcast_to(2e-3, n))
        assert got == want if want is not None else np.isnan(got["rms_m"])
        nis = rng.chisquare(1, n)
        if k % 2:
            nis[rng.random(n) < 0.1] = np.nan
        finite_nis = nis[np.isfinite(nis)]
        inside = (finite_nis >= 0.000982) & (finite_nis <= 5.0239)
        if len(finite_nis):
            assert nis_statistics(nis) == {"count": float(len(finite_nis)), "mean": float(np.mean(finite_nis)),
                                           "fraction_in_95": float(np.mean(inside))}
    # lag_s on the views of one finite stretch and on a gathered mask give the same lag
    t_s = np.arange(4000) * 1e-3
    truth = np.where(t_s < 2.0, 1000.0, 3000.0)
    estimate = np.full(4000, np.nan)
    estimate[500:] = np.where(t_s[500:] < 2.3, 1000.0, 3000.0)
    gapped = estimate.copy()
    gapped[1000] = np.nan
    assert lag_s(t_s, estimate, truth) == pytest.approx(0.3, abs=0.01)
    assert lag_s(t_s, gapped, truth) == pytest.approx(0.3, abs=0.01)


def test_window_sums_equal_bincount() -> None:
    from deftrack_cli.timeline import window_sums

    rng = np.random.default_rng(15)
    for _ in range(200):
        n = int(rng.integers(1, 300))
        t = np.sort(rng.random(n)) * rng.choice([0.1, 1.0, 5.0])
        t -= t[0]
        edges = np.arange(0.0, t[-1] + 1e-12, float(rng.choice([0.01, 0.05, 0.3])))
        f, y = rng.standard_normal(n), rng.standard_normal(n) * 1e-3
        which = np.searchsorted(edges, t, side="right") - 1
        counts, f_sum, y_sum = window_sums(edges, t, f, y)
        m = int(which.max()) + 1
        np.testing.assert_array_equal(counts[:m], np.bincount(which))
        assert f_sum[:m].tobytes() == np.bincount(which, f).tobytes()
        assert y_sum[:m].tobytes() == np.bincount(which, y).tobytes()
        assert not counts[m:].any()
    with pytest.raises(ValueError):
        window_sums(np.array([0.5, 1.0]), np.array([0.0, 0.7]), np.zeros(2), np.zeros(2))


def test_median_period_of_short_streams_is_the_median_spacing() -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.integers(900_000, 1_100_000, 5000)).astype(np.int64)
    assert median_period(t) == float(np.median(np.diff(t)))
    assert median_period(t * 1e-9) == pytest.approx(float(np.median(np.diff(t * 1e-9))), rel=1e-12)
    assert np.isnan(median_period(t[:1]))


def test_median_period_of_a_long_stream_from_stretches_of_it() -> None:
    regular = np.arange(3_600_000, dtype=np.int64) * 1_000_000  # an hour at 1 kHz
    assert median_period(regular) == 1_000_000.0
    rng = np.random.default_rng(4)
    jittered = regular + rng.integers(-50_000, 50_000, len(regular))
    full = float(np.median(np.diff(jittered)))
    assert median_period(jittered) == pytest.approx(full, rel=0.01)
    # a stream that changes rate half way (500 Hz, then 1 kHz): the period of most of its stretches
    two_rates = np.concatenate([np.arange(400_000) * 2_000_000, 800_000_000_000 + np.arange(600_000) * 1_000_000])
    assert median_period(two_rates) == 1_000_000.0
