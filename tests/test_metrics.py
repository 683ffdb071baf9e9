from __future__ import annotations

import numpy as np

from deftrack_cli.metrics import (
    constant_segments,
    lag_s,
    nis_statistics,
    repeat_period_samples,
    segment_metrics,
    tracking_error,
)


def test_segments_settling_and_overshoot() -> None:
    t = np.arange(0, 4, 0.001)
    truth = np.where(t < 2, 1000.0, 3000.0)
    # first-order response with 0.1 s time constant after the step, 1 % bias at the end
    est = np.where(t < 2, 1010.0, 3030.0 - 2030.0 * np.exp(-(t - 2) / 0.1))
    segs = segment_metrics(t, est, truth)
    assert len(segs) == 2
    assert segs[0].settling_time_s is None
    assert abs(segs[0].steady_state_error - 0.01) < 1e-9
    # within ±5 % of 3000 once 2030 e^{-t/0.1} <= 180: t = 0.1 ln(2030/180)
    assert abs(segs[1].settling_time_s - 0.1 * np.log(2030 / 180)) < 0.002
    assert abs(segs[1].overshoot - 30 / 2000) < 1e-6


def test_constant_segments_skip_ramps() -> None:
    t = np.arange(0, 3, 0.01)
    truth = np.interp(t, [0, 1, 2, 3], [500, 500, 1500, 1500])
    assert len(constant_segments(t, truth)) == 2


def test_lag_by_cross_correlation() -> None:
    t = np.arange(0, 10, 0.001)
    truth = 1000 + 500 * np.sin(2 * np.pi * 0.3 * t)
    est = 1000 + 500 * np.sin(2 * np.pi * 0.3 * (t - 0.25))
    assert abs(lag_s(t, est, truth) - 0.25) < 0.005


def test_lag_on_a_periodic_truth_is_not_a_whole_period() -> None:
    """A 0.5 Hz sine repeats every 2 s (the default max_lag_s): a shift of one period correlates as
    well as none and leaves the filter's settling start out of the overlap, so it used to win (2.0 s)."""
    t = np.arange(0, 10, 0.001)
    truth = 2000 + 500 * np.sin(2 * np.pi * 0.5 * t)
    est = 2000 + 500 * np.sin(2 * np.pi * 0.5 * (t - 0.1))
    start = t < 1.5
    est[start] = 2000 + 1500 * np.exp(-t[start] / 0.3)  # the filter settles from its prior after onset
    assert abs(lag_s(t, est, truth) - 0.1) < 0.05
    # without the start the lag is exact, with noise too
    rng = np.random.default_rng(3)
    clean = 2000 + 500 * np.sin(2 * np.pi * 0.5 * (t - 0.1)) + rng.normal(0, 50, len(t))
    assert abs(lag_s(t, clean, truth) - 0.1) < 0.01


def test_repeat_period_from_the_autocorrelation() -> None:
    n = 2000  # 10 s at 200 Hz
    x = np.sin(2 * np.pi * 0.5 * np.arange(n) / 200.0)
    acf = np.correlate(x, x, "full")[n - 1:]
    assert abs(repeat_period_samples(acf) - 400) <= 1  # 2 s
    step = np.where(np.arange(n) < n // 2, -1.0, 1.0)
    assert repeat_period_samples(np.correlate(step, step, "full")[n - 1:]) is None


def test_lag_beyond_the_searched_range_is_nan() -> None:
    t = np.arange(0, 20, 0.001)
    truth = np.where(t < 5, 1500.0, 3000.0)
    assert np.isnan(lag_s(t, np.where(t < 8, 1500.0, 3000.0), truth))  # 3 s behind, 2 s searched
    assert abs(lag_s(t, np.where(t < 8, 1500.0, 3000.0), truth, max_lag_s=4.0) - 3.0) < 0.01


def test_nis_and_tracking() -> None:
    rng = np.random.default_rng(0)
    stats = nis_statistics(rng.normal(size=20000) ** 2)
    assert abs(stats["mean"] - 1) < 0.05 and abs(stats["fraction_in_95"] - 0.95) < 0.01
    err = tracking_error(np.full(100, 0.0019), np.full(100, 0.002))
    assert abs(err["rms_m"] - 1e-4) < 1e-12
