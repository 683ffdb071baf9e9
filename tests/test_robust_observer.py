"""The observer on any input: K_e, D_e positive, P symmetric PSD, breakdowns restart (no NaN output);
force-saturation plateaus are flagged and left out of the estimation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from deftrack_cli.contact import ContactGeometry, flagged_intervals, saturation_mask
from deftrack_cli.observer import ObserverConfig, OnlineObserver, kernel, run_observer
from deftrack_cli.observer import model as reference

T0 = 1_700_000_000_000_000_000


def geometry_z(rest_z_m: float = 0.0, k0: float = 1000.0) -> ContactGeometry:
    return ContactGeometry(rest_position_m=np.array([0.0, 0.0, rest_z_m]), normal=np.array([0.0, 0.0, -1.0]),
                           axes=(2,), axis_signs=np.array([1.0, 1.0, -1.0]), force_sign=-1.0,
                           bias_n=np.zeros(3), fitted_stiffness_n_per_m=np.array([np.nan, np.nan, k0]))


def press(n: int = 3000, k: float = 2000.0, d: float = 20.0, seed: int = 0) -> tuple[np.ndarray, ...]:
    """1 kHz press along -z on a K, D surface at z = 0 (logged force on the tool, +z when pressing)."""
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    ts = np.arange(n) * 1e-3
    depth = 0.002 + 0.0005 * np.sin(2 * np.pi * 1.0 * ts)
    velocity = 0.0005 * 2 * np.pi * np.cos(2 * np.pi * ts)
    pos = np.zeros((n, 3))
    pos[:, 2] = -depth + rng.normal(0, 2e-5, n)
    force = np.zeros((n, 3))
    force[:, 2] = k * depth + d * velocity + rng.normal(0, 0.15, n)
    return t, pos, t.copy(), force


# ---------------------------------------------------------------- saturation detection (pure)


def test_clipped_plateau_is_flagged_and_only_it() -> None:
    _, _, _, force = press()
    limit = float(np.quantile(force[:, 2], 0.8))
    clipped = force.copy()
    clipped[:, 2] = np.minimum(force[:, 2], limit)
    mask = saturation_mask(clipped)
    np.testing.assert_array_equal(mask, clipped[:, 2] == limit)  # every sample on the limit, nothing else


def test_clipping_on_the_negative_side() -> None:
    _, _, _, force = press()
    clipped = -force
    clipped[:, 2] = np.maximum(clipped[:, 2], -4.5)
    assert saturation_mask(clipped).sum() > 100


def test_unclipped_noisy_and_quantised_signals_are_not_flagged() -> None:
    _, _, _, force = press()
    assert not saturation_mask(force).any()
    quantised = np.round(force / 0.05) * 0.05  # a 50 mN quantised sensor: repeats values, no clipping
    assert not saturation_mask(quantised).any()
    rest = np.zeros((500, 3))
    rest[200:260, 2] = np.round(np.random.default_rng(1).normal(0, 0.02, 60), 1)  # zeros at rest repeat
    assert not saturation_mask(rest).any()
    assert not saturation_mask(np.full((100, 3), 3.0)).any()  # constant: nothing to tell a plateau from


def test_short_runs_at_the_peak_are_not_plateaus() -> None:
    f = np.zeros((50, 3))
    f[10:14, 0] = 9.0  # 4 samples at the maximum: a peak, not a plateau
    assert not saturation_mask(f).any()
    f[30:36, 0] = 9.0  # 6 samples: a plateau, so the earlier touches of that limit are clipped too
    mask = saturation_mask(f)
    assert mask[30:36].all() and mask[10:14].all() and mask.sum() == 10
    assert flagged_intervals(np.arange(50, dtype=np.int64) * 10, mask) == ((100, 130), (300, 350))


def test_saturation_mask_ignores_non_finite() -> None:
    f = np.zeros((40, 3))
    f[5:15, 1] = 2.0
    f[20, 1] = np.nan
    f[21, 1] = np.inf
    mask = saturation_mask(f)
    assert mask[5:15].all() and not mask[20:22].any()


def test_saturated_samples_are_excluded_from_the_estimate() -> None:
    t, pos, wt, force = press(n=6000, k=2000.0)
    clipped = force.copy()
    clipped[:, 2] = np.minimum(force[:, 2], float(np.quantile(force[:, 2], 0.6)))  # the top 40 % of each press
    cfg = ObserverConfig()
    kept = run_observer(t, pos, wt, clipped, geometry_z(), cfg)
    used = run_observer(t, pos, wt, clipped, geometry_z(), cfg, skip_saturated=False)
    assert kept.saturated_samples == int(saturation_mask(clipped).sum()) > 2000
    assert len(kept.saturated_intervals) >= 6 and used.saturated_samples == 0
    rms_kept = float(np.sqrt(np.mean((kept.stiffness_n_per_m[3000:, 2] - 2000.0) ** 2)))
    rms_used = float(np.sqrt(np.mean((used.stiffness_n_per_m[3000:, 2] - 2000.0) ** 2)))
    assert rms_kept < 0.5 * rms_used  # clipped forces drag K_e low; leaving them out removes most of it
    assert np.isfinite(kept.stiffness_n_per_m[1:, 2]).all()


# ---------------------------------------------------------------- PSD check


def test_healthy_rejects_an_indefinite_covariance_with_a_positive_diagonal() -> None:
    state = np.array([0.001, 1000.0, 20.0, 1.0, 0.0])
    cov = np.diag([1e-9, 1e6, 4.0, 0.02, 0.0])
    assert kernel.healthy(state, cov) and reference.healthy(state, cov)
    bad = cov.copy()
    bad[0, 1] = bad[1, 0] = 2.0 * np.sqrt(cov[0, 0] * cov[1, 1])  # |correlation| 2
    assert not kernel.healthy(state, bad) and not reference.healthy(state, bad)
    asym = cov.copy()
    asym[0, 1] = 1e-3
    assert not kernel.healthy(state, asym)
    coupled_fixed_b = cov.copy()
    coupled_fixed_b[4, 0] = coupled_fixed_b[0, 4] = 1e-6  # b's variance is 0 but it is correlated
    assert not kernel.healthy(state, coupled_fixed_b)


# ---------------------------------------------------------------- any input


finite_or_garbage = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False),
    st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1e300, -1e300, 1e-300]),
)


@st.composite
def series(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    n = draw(st.integers(2, 200))
    m = draw(st.integers(2, 200))
    scale_x = draw(st.sampled_from([1e-4, 1e-2, 1.0, 1e3]))
    scale_f = draw(st.sampled_from([1e-3, 1.0, 1e3, 1e6]))
    pos = draw(hnp.arrays(np.float64, (n, 3), elements=finite_or_garbage)) * scale_x
    force = draw(hnp.arrays(np.float64, (m, 3), elements=finite_or_garbage)) * scale_f
    step_ns = draw(st.sampled_from([0, 1, 1_000, 1_000_000, 10**9, 10**12]))
    pose_t = T0 + np.cumsum(draw(hnp.arrays(np.int64, n, elements=st.integers(0, 3)))) * max(step_ns, 1)
    wrench_t = T0 + np.cumsum(draw(hnp.arrays(np.int64, m, elements=st.integers(0, 3)))) * max(step_ns, 1)
    return pose_t, pos, wrench_t, force


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=series(), backend=st.sampled_from(["numba", "numpy"]))
def test_any_input_gives_positive_finite_estimates(data: tuple[np.ndarray, ...], backend: str) -> None:
    pose_t, pos, wrench_t, force = data
    with np.errstate(all="ignore"):  # the input itself may overflow; the output must not
        result = run_observer(pose_t, pos, wrench_t, force, geometry_z(), ObserverConfig(), backend=backend,
                              skip_saturated=False)
        held = run_observer(pose_t, pos, wrench_t, force, geometry_z(), ObserverConfig(), backend=backend)
    k_held = held.stiffness_n_per_m[:, 2]
    assert (k_held[np.isfinite(k_held)] > 0).all() and not np.isinf(k_held).any()
    k, d = result.stiffness_n_per_m[:, 2], result.damping_ns_per_m[:, 2]
    ks, ds = result.stiffness_std_n_per_m[:, 2], result.damping_std_ns_per_m[:, 2]
    est = np.isfinite(k)
    # once the filter has a finite position and force it runs: every later pose row is estimated
    good_x = np.isfinite(pos).all(axis=1)
    good_f = np.isfinite(force).all(axis=1)
    if good_x.any() and good_f.any():
        first = max(pose_t[np.argmax(good_x)], wrench_t[np.argmax(good_f)])
        after = pose_t > first
        assert est[after].all(), "NaN estimate while the filter should be running"
    assert (k[est] > 0).all() and (d[est] > 0).all()
    assert np.isfinite(d[est]).all() and np.isfinite(ks[est]).all() and np.isfinite(ds[est]).all()
    assert (ks[est] >= 0).all() and (ds[est] >= 0).all()
    for other in (0, 1):
        assert np.isnan(result.stiffness_n_per_m[:, other]).all()


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(zs=st.lists(st.tuples(st.booleans(), finite_or_garbage, st.integers(0, 10**10)), min_size=1, max_size=60))
def test_covariance_stays_symmetric_psd_step_by_step(zs: list[tuple[bool, float, int]]) -> None:
    """Drive the kernel's predict/update/project by hand; whenever it reports healthy, P is PSD."""
    params = ObserverConfig().params(2, 1500.0)
    state, cov = np.zeros(kernel.N), np.zeros((kernel.N, kernel.N))
    kernel.initialise(state, cov, 0.001, 2.0, params)
    with np.errstate(all="ignore"):
        for is_pose, z, dt_ns in zs:
            kernel.predict(state, cov, dt_ns * 1e-9, params)
            if np.isfinite(z):
                kernel.update(state, cov, float(z), 0 if is_pose else 3, float(params[0] if is_pose else params[1]))
            kernel.project(state, params)
            if not kernel.healthy(state, cov):
                kernel.initialise(state, cov, 0.001, 2.0, params)
                continue
            assert np.allclose(cov, cov.T, rtol=1e-9, atol=0)
            scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
            corr = np.divide(cov, scale, out=np.zeros_like(cov), where=scale > 0)
            assert np.linalg.eigvalsh(corr).min() >= -1e-6
            assert state[1] >= params[10] > 0 and state[2] >= params[11] > 0


def test_numerical_breakdown_restarts_the_filter() -> None:
    t, pos, wt, force = press(n=2000)
    pos = pos.copy()
    pos[1000, 2] = -1e300  # a corrupted sample: the update overflows
    with np.errstate(all="ignore"):
        result = run_observer(t, pos, wt, force, geometry_z(), ObserverConfig())
    reasons = [r.reason for r in result.restarts]
    assert "breakdown" in reasons
    assert np.isfinite(result.stiffness_n_per_m[1:, 2]).all()  # row 0: no force sample yet
    assert (result.stiffness_n_per_m[1:, 2] > 0).all()


def test_nan_samples_are_missing_measurements_not_nan_output() -> None:
    t, pos, wt, force = press(n=2000)
    pos, force = pos.copy(), force.copy()
    pos[500:520] = np.nan
    force[700:750, 2] = np.inf
    result = run_observer(t, pos, wt, force, geometry_z(), ObserverConfig())
    assert result.nonfinite_samples == 70
    assert np.isfinite(result.stiffness_n_per_m[1:, 2]).all()
    assert not [r for r in result.restarts if r.reason == "breakdown"]


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_online_observer_skips_non_finite_samples(bad: float) -> None:
    t, pos, wt, force = press(n=400)
    obs = OnlineObserver(ObserverConfig(), geometry_z(), int(t[0]))
    for i in range(len(t)):
        obs.update_position(int(t[i]), np.full(3, bad) if i % 7 == 0 else pos[i])
        obs.update_force(int(wt[i]), np.full(3, bad) if i % 5 == 0 else force[i])
    assert np.isfinite(obs.stiffness_n_per_m[2]) and obs.stiffness_n_per_m[2] > 0


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(p=st.lists(st.integers(0, 30), max_size=40), w=st.lists(st.integers(0, 30), max_size=40))
def test_sorted_merge_equals_the_general_sort(p: list[int], w: list[int]) -> None:
    """The binary-search merge of sorted streams gives what a stable sort by (stamp, pose first) gives."""
    from deftrack_cli.observer import merge_events

    pose_t, wrench_t = np.sort(np.array(p, dtype=np.int64)), np.sort(np.array(w, dtype=np.int64))
    t_all, kind, index, pose_row = merge_events(pose_t, wrench_t)
    all_t = np.concatenate([pose_t, wrench_t])
    all_kind = np.concatenate([np.zeros(len(p), np.int8), np.ones(len(w), np.int8)])
    order = np.lexsort((all_kind, all_t))
    np.testing.assert_array_equal(t_all, all_t[order])
    np.testing.assert_array_equal(kind, all_kind[order])
    np.testing.assert_array_equal(index, np.concatenate([np.arange(len(p)), np.arange(len(w))])[order])
    np.testing.assert_array_equal(pose_row, np.where(kind == 0, index, -1))
