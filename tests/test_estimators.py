"""RLS, sliding-window least squares and the Hunt-Crossley fit on synthetic stretches with known parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

from deftrack_cli.observer.hunt_crossley import equivalent_stiffness, fit_hunt_crossley, hunt_crossley_force
from deftrack_cli.observer.least_squares import fit_kelvin_voigt
from deftrack_cli.observer.recursive import local_rate, rls_kelvin_voigt, window_kelvin_voigt


def _press(seed: int, *, samples: int = 6000, rate_hz: float = 1000.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps [s], true depth [m] and its rate [m/s]: an approach to 3 mm and a slow oscillation."""
    del seed
    t = np.arange(samples) / rate_hz
    depth = 0.003 * (1.0 - np.exp(-t / 0.4)) + 0.0005 * np.sin(2 * np.pi * 0.8 * t)
    rate = 0.003 / 0.4 * np.exp(-t / 0.4) + 0.0005 * 2 * np.pi * 0.8 * np.cos(2 * np.pi * 0.8 * t)
    return t, depth, rate


def _kv_log(seed: int, stiffness: np.ndarray | float, damping: float = 25.0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    t, depth, rate = _press(seed)
    force = stiffness * depth + damping * rate + rng.normal(0.0, 0.15, len(t))
    measured = depth + rng.normal(0.0, 1e-5, len(t))
    return (t * 1e9).astype(np.int64), measured, force


def test_local_rate_of_a_parabola_on_irregular_stamps() -> None:
    rng = np.random.default_rng(0)
    t_s = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, 3000))
    y = 0.2 * t_s ** 2 - 0.01 * t_s
    rate = local_rate((t_s * 1e9).astype(np.int64), y, 0.01)
    inner = slice(20, -20)   # the ends see a one-sided window, still exact for a line, not a parabola
    np.testing.assert_allclose(rate[inner], 0.4 * t_s[inner] - 0.01, atol=2e-4)
    y[100] = np.nan
    assert np.isfinite(local_rate((t_s * 1e9).astype(np.int64), y, 0.01)[95:105]).all()


@pytest.mark.parametrize("estimator", ["rls", "window"])
def test_recursive_estimators_converge_to_kelvin_voigt(estimator: str) -> None:
    t, y, f = _kv_log(1, 1800.0)
    rate = local_rate(t, y, 0.02)
    fit = (rls_kelvin_voigt(t, y, rate, f, memory_s=0.5) if estimator == "rls"
           else window_kelvin_voigt(t, y, rate, f, window_s=0.5))
    tail = slice(2000, None)
    assert float(np.mean(fit.stiffness_n_per_m[tail])) == pytest.approx(1800.0, rel=0.005)
    # D rests on the small rate of the slow oscillation: a few memories' worth of noisy estimates
    assert float(np.mean(fit.damping_ns_per_m[tail])) == pytest.approx(25.0, rel=0.2)
    # the reported standard error is the scale of the estimate's scatter
    scatter = float(np.std(fit.stiffness_n_per_m[tail]))
    assert 0.3 < float(np.median(fit.stiffness_std_n_per_m[tail])) / scatter < 3.0


def test_recursive_estimators_follow_a_step_within_their_memory() -> None:
    t_s = np.arange(6000) / 1000.0
    stiffness = np.where(t_s < 3.0, 1500.0, 3000.0)
    t, y, f = _kv_log(2, stiffness)
    rate = local_rate(t, y, 0.02)
    rls = rls_kelvin_voigt(t, y, rate, f, memory_s=0.5).stiffness_n_per_m
    window = window_kelvin_voigt(t, y, rate, f, window_s=0.5).stiffness_n_per_m
    for name, k in (("rls", rls), ("window", window)):
        before, after = k[2900], k[3000 + 2500]   # just before the step, 5 memories after it
        assert before == pytest.approx(1500.0, rel=0.02), name
        assert after == pytest.approx(3000.0, rel=0.02), name
    assert window[3000 + 510] == pytest.approx(3000.0, rel=0.01)   # the window has forgotten the old one
    assert abs(rls[3000 + 510] / 3000.0 - 1.0) > 0.01                 # RLS still remembers e^-1 of it


def test_rls_fixed_forgetting_factor_and_nan_samples() -> None:
    t, y, f = _kv_log(3, 1800.0)
    rate = local_rate(t, y, 0.02)
    f[1000:1010] = np.nan
    fit = rls_kelvin_voigt(t, y, rate, f, forgetting=1.0 - 1e-3 / 0.5)
    assert np.all(fit.stiffness_n_per_m[1000:1010] == fit.stiffness_n_per_m[999])
    assert float(np.mean(fit.stiffness_n_per_m[2000:])) == pytest.approx(1800.0, rel=0.005)
    with pytest.raises(ValueError, match="forgetting"):
        rls_kelvin_voigt(t, y, rate, f, forgetting=1.5)


def test_window_estimator_needs_enough_samples() -> None:
    t, y, f = _kv_log(4, 1800.0)
    fit = window_kelvin_voigt(t, y, local_rate(t, y, 0.02), f, window_s=0.5, min_samples=50)
    assert np.isnan(fit.stiffness_n_per_m[:48]).all() and np.isfinite(fit.stiffness_n_per_m[100:]).all()


@pytest.mark.parametrize(("exponent", "k"), [(1.5, 2e5), (1.0, 1800.0), (2.0, 3e6)])
def test_hunt_crossley_fit_recovers_k_n_and_the_rest_error(exponent: float, k: float) -> None:
    rng = np.random.default_rng(5)
    t, depth, rate = _press(5)
    force = hunt_crossley_force(depth, rate, k, exponent, 0.0) + rng.normal(0.0, 0.15, len(t))
    measured = depth + 3e-4 + rng.normal(0.0, 1e-5, len(t))   # δ measured from a surface 0.3 mm too shallow
    fit = fit_hunt_crossley((t * 1e9).astype(np.int64), measured, force)
    assert fit.converged
    assert fit.exponent == pytest.approx(exponent, abs=0.03)
    assert fit.k == pytest.approx(k, rel=0.1)
    assert fit.rest_shift_m == pytest.approx(3e-4, abs=4e-5)
    assert 0 < fit.exponent_std < 0.02 and 0 < fit.k_std < 0.1 * k
    slope = exponent * k * fit.working_deformation_m ** (exponent - 1.0)
    assert fit.equivalent_stiffness_n_per_m == pytest.approx(slope, rel=0.02)
    # what is left is the noise of the window means: force noise and the deformation noise times dF/dδ
    assert fit.residual_rms_n < 1.3 * math.hypot(0.15, slope * 1e-5) / math.sqrt(20)
    kv = fit_kelvin_voigt((t * 1e9).astype(np.int64), measured, force)
    if exponent != 1.0:   # a power law fits a stiffening body better than eq. (6)
        assert fit.residual_rms_n < 0.5 * kv.window_residual_rms_n
    else:
        assert fit.equivalent_stiffness_n_per_m == pytest.approx(kv.stiffness_n_per_m, rel=0.01)


def test_hunt_crossley_without_shift_and_degenerate_input() -> None:
    t, depth, rate = _press(6)
    force = hunt_crossley_force(depth, rate, 2e5, 1.5, 0.0)
    t_ns = (t * 1e9).astype(np.int64)
    fit = fit_hunt_crossley(t_ns, depth, force, fit_rest_shift=False)
    assert fit.rest_shift_m == 0.0 and fit.exponent == pytest.approx(1.5, abs=1e-3)
    for bad in (np.full(len(t), np.nan), -depth):
        nothing = fit_hunt_crossley(t_ns, bad, force)
        assert math.isnan(nothing.exponent) and not nothing.converged
    few = fit_hunt_crossley(t_ns[:40], depth[:40], force[:40])
    assert math.isnan(few.k)


def test_equivalent_stiffness() -> None:
    out = equivalent_stiffness(np.array([-1e-3, 0.0, 1e-3, 4e-3]), 2e5, 1.5)
    assert np.isnan(out[:2]).all()
    np.testing.assert_allclose(out[2:], 1.5 * 2e5 * np.sqrt([1e-3, 4e-3]))


def _stretches(stiffness: np.ndarray, depth: np.ndarray, exponent: float = 1.0) -> list[tuple[float, float]]:
    from deftrack_cli.methods import steady_stretches

    rng = np.random.default_rng(7)
    t_s = np.arange(len(depth)) / 1000.0
    t_ns = (t_s * 1e9).astype(np.int64)
    force = stiffness * np.maximum(depth, 0.0) ** exponent + rng.normal(0.0, 0.15, len(t_s))
    measured = depth + rng.normal(0.0, 1e-5, len(t_s))
    rate = local_rate(t_ns, measured, 0.02)
    fit = window_kelvin_voigt(t_ns, measured, rate, force, window_s=0.5)
    return [(t_s[s.start], t_s[s.stop - 1]) for s in
            steady_stretches(t_ns, measured, fit.stiffness_n_per_m, fit.stiffness_std_n_per_m, 0.5)]


def test_steady_stretches_cut_steps_and_the_release_but_not_stiffening() -> None:
    t_s = np.arange(10000) / 1000.0
    approach = 0.003 * (1.0 - np.exp(-t_s / 0.3))
    # a Kelvin-Voigt body that softens at 5 s: the controller lets the tool sink 1 mm deeper
    softer = np.where(t_s < 5.0, 3000.0, 1000.0)
    sink = approach + 0.001 * (1.0 - np.exp(-np.maximum(t_s - 5.0, 0.0) / 0.2))
    cut = _stretches(softer, sink)
    assert len(cut) == 2 and cut[0][0] == 0.0 and 4.3 < cut[0][1] < 5.0 and 5.0 < cut[1][0] < 6.0
    # a stiffening (Hunt-Crossley) body on the way in is one stretch
    assert len(_stretches(np.full(len(t_s), 2e5), approach, 1.5)) == 1
    # the release at the end is left out
    release = np.where(t_s < 8.0, approach, approach * np.maximum(0.0, 1.0 - (t_s - 8.0)))
    (only,) = _stretches(np.full(len(t_s), 2000.0), release)
    assert 8.0 < only[1] < 8.2
