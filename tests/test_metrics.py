from __future__ import annotations

import numpy as np

from deftrack_cli.metrics import constant_segments, lag_s, nis_statistics, segment_metrics, tracking_error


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


def test_nis_and_tracking() -> None:
    rng = np.random.default_rng(0)
    stats = nis_statistics(rng.normal(size=20000) ** 2)
    assert abs(stats["mean"] - 1) < 0.05 and abs(stats["fraction_in_95"] - 0.95) < 0.01
    err = tracking_error(np.full(100, 0.0019), np.full(100, 0.002))
    assert abs(err["rms_m"] - 1e-4) < 1e-12
