from __future__ import annotations

import numpy as np
import pytest

from deftrack_cli.metrics import constant_segments, truth_at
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
