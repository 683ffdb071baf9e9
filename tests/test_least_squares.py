"""The least-squares Kelvin-Voigt fit (observer/least_squares.py) on synthetic stretches with known K, D."""

from __future__ import annotations

import math

import numpy as np
import pytest

from deftrack_cli.observer.least_squares import KelvinVoigtFit, fit_kelvin_voigt, window_means

K_TRUE, D_TRUE = 2000.0, 30.0


def _stretch(seed: int, *, rest_error_m: float = 4e-4, samples: int = 4000, position_noise_m: float = 1e-5,
             force_noise_n: float = 0.15, force_noise_correlation: float = 0.0,
             rate_hz: float = 1000.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A pressed stretch: δ oscillating around 3 mm, f = K δ + D δ̇ + noise, δ measured from a rest
    position ``rest_error_m`` too shallow (so the measured δ is that much larger)."""
    rng = np.random.default_rng(seed)
    t = np.arange(samples) / rate_hz
    w1, w2 = 2 * np.pi * 0.7, 2 * np.pi * 3.1
    depth = 0.003 + 0.001 * np.sin(w1 * t) + 0.0004 * np.sin(w2 * t + 1.0)
    rate = 0.001 * w1 * np.cos(w1 * t) + 0.0004 * w2 * np.cos(w2 * t + 1.0)
    noise = rng.normal(0.0, force_noise_n, samples)
    if force_noise_correlation:  # AR(1) force noise of the same variance
        innovations = noise * math.sqrt(1.0 - force_noise_correlation ** 2)
        noise = np.empty(samples)
        noise[0] = rng.normal(0.0, force_noise_n)
        for i in range(1, samples):
            noise[i] = force_noise_correlation * noise[i - 1] + innovations[i]
    force = K_TRUE * depth + D_TRUE * rate + noise
    measured = depth + rest_error_m + rng.normal(0.0, position_noise_m, samples)
    return (t * 1e9).astype(np.int64), measured, force


def test_recovers_stiffness_damping_and_rest_error() -> None:
    fit = fit_kelvin_voigt(*_stretch(0))
    assert isinstance(fit, KelvinVoigtFit)
    assert fit.stiffness_n_per_m == pytest.approx(K_TRUE, rel=0.01)
    assert fit.damping_ns_per_m == pytest.approx(D_TRUE, rel=0.05)
    assert fit.offset_n == pytest.approx(-K_TRUE * 4e-4, rel=0.05)   # c = -K e
    assert fit.rest_shift_m == pytest.approx(4e-4, rel=0.05)
    assert fit.samples == 4000 and fit.windows == 200 and fit.window_s == pytest.approx(0.02)
    assert fit.residual_rms_n == pytest.approx(math.hypot(0.15, K_TRUE * 1e-5), rel=0.1)
    assert fit.window_residual_rms_n < fit.residual_rms_n
    assert 0 < fit.stiffness_std_n_per_m < 20 and 0 < fit.damping_std_ns_per_m < 2


def test_without_offset_a_rest_error_biases_the_stiffness() -> None:
    t, y, f = _stretch(1)
    plain = fit_kelvin_voigt(t, y, f, offset=False)
    assert math.isnan(plain.offset_n) and math.isnan(plain.rest_shift_m)
    assert plain.stiffness_n_per_m < 0.92 * K_TRUE   # K explains the mean force through a wrong δ
    exact = fit_kelvin_voigt(t, y - 4e-4, f, offset=False)
    assert exact.stiffness_n_per_m == pytest.approx(K_TRUE, rel=0.01)


@pytest.mark.parametrize("correlation", [0.0, 0.97])
def test_standard_errors_are_honest(correlation: float) -> None:
    """Across seeds the errors divided by the reported standard errors have a spread near 1, also
    with strongly coloured force noise (correlation time 33 ms, longer than a window)."""
    z_k, z_d, naive = [], [], []
    for seed in range(120):
        t, y, f = _stretch(100 + seed, force_noise_correlation=correlation)
        fit = fit_kelvin_voigt(t, y, f)
        z_k.append((fit.stiffness_n_per_m - K_TRUE) / fit.stiffness_std_n_per_m)
        z_d.append((fit.damping_ns_per_m - D_TRUE) / fit.damping_std_ns_per_m)
        # the textbook standard error of a per-sample fit assumes independent residuals
        rate = np.gradient(y, t * 1e-9)
        design = np.column_stack([y, rate, np.ones_like(y)])
        coef, rss, *_ = np.linalg.lstsq(design, f, rcond=None)
        cov = np.linalg.inv(design.T @ design) * float(rss[0]) / (len(f) - 3)
        naive.append((coef[0] - K_TRUE) / math.sqrt(cov[0, 0]))
    assert abs(np.mean(z_k)) < 0.35 and abs(np.mean(z_d)) < 0.35
    assert 0.75 < np.std(z_k) < 1.45
    assert 0.75 < np.std(z_d) < 1.45
    if correlation:  # the textbook errors of a per-sample fit are far too small for coloured noise
        assert np.std(naive) > 2.5


def test_position_noise_does_not_attenuate_the_damping() -> None:
    """With 0.3 mm of position noise the rate's noise dominates 20 ms windows: the windows grow until
    the noise can be removed from the normal equations, and D stays unbiased."""
    fits = [fit_kelvin_voigt(*_stretch(200 + seed, position_noise_m=3e-4)) for seed in range(30)]
    damping = np.array([f.damping_ns_per_m for f in fits])
    assert all(f.noise_corrected and f.window_s > 0.02 for f in fits)
    assert abs(damping.mean() - D_TRUE) < 3 * damping.std() / math.sqrt(len(fits)) + 1.0
    assert np.mean([f.stiffness_n_per_m for f in fits]) == pytest.approx(K_TRUE, rel=0.01)


def test_non_finite_samples_are_ignored() -> None:
    t, y, f = _stretch(3)
    y[::7] = np.nan
    f[5::11] = np.inf
    fit = fit_kelvin_voigt(t, y, f)
    assert fit.samples == int(np.count_nonzero(np.isfinite(y) & np.isfinite(f)))
    assert fit.stiffness_n_per_m == pytest.approx(K_TRUE, rel=0.01)


@pytest.mark.parametrize("case", ["few", "constant", "all_nan", "empty"])
def test_no_fit_gives_nan_not_an_exception(case: str) -> None:
    t, y, f = _stretch(4)
    if case == "few":
        t, y, f = t[:60], y[:60], f[:60]
    elif case == "constant":   # one depth: K and the offset cannot be told apart
        y = np.full_like(y, 0.003)
    elif case == "all_nan":
        f = np.full_like(f, np.nan)
    else:
        t, y, f = t[:0], y[:0], f[:0]
    fit = fit_kelvin_voigt(t, y, f)
    assert math.isnan(fit.stiffness_n_per_m) and math.isnan(fit.stiffness_std_n_per_m)
    assert math.isnan(fit.damping_ns_per_m) and math.isnan(fit.residual_rms_n)


def test_window_means_of_a_line() -> None:
    t = np.arange(0, 1_000_000_000, 1_000_000, dtype=np.int64)
    y = 0.002 + 0.01 * t * 1e-9
    means = window_means(t, y, 3.0 * np.ones(len(t)), window_s=0.05)
    assert len(means.force_n) == 20 and np.all(means.count == 50)
    np.testing.assert_allclose(means.rate_m_per_s, 0.01, rtol=1e-9)
    np.testing.assert_allclose(means.force_n, 3.0)
    np.testing.assert_allclose(means.deformation_m, 0.002 + 0.01 * (means.centre_ns * 1e-9 - 0.0005), rtol=1e-9)
    assert np.all(means.deformation_noise_var_m2 < 1e-20)
    assert np.all(means.sample_window == np.arange(len(t)) // 50)


def test_lengths_must_match() -> None:
    with pytest.raises(ValueError, match="same length"):
        fit_kelvin_voigt(np.zeros(3, dtype=np.int64), np.zeros(4), np.zeros(3))
