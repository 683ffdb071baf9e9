from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from deftrack_cli.contact import ContactConfig, ContactGeometry, detect_contacts, locate_environment
from deftrack_cli.observer import ObserverConfig, OnlineObserver, run_observer
from deftrack_cli.observer import kernel as K
from deftrack_cli.observer import model as M
from deftrack_cli.synthetic import SyntheticSpec, generate


def _setup(duration_s: float = 2.0, **kw):  # type: ignore[no-untyped-def]
    run = generate(SyntheticSpec(duration_s=duration_s, **kw))
    p, w = run.pose, run.wrench
    cfg = ContactConfig()
    contacts = detect_contacts(w.t_ns, w.force_n, cfg)
    g = locate_environment(p.t_ns, p.position_m, w.t_ns, w.force_n, contacts[0], cfg)
    return run, g, [(c.start_ns, c.end_ns) for c in contacts]


@pytest.mark.parametrize("rest_std", [0.0, 1e-4])
def test_numba_kernel_matches_numpy_reference(rest_std: float) -> None:
    run, g, windows = _setup(1.6, seed=5)
    p, w = run.pose, run.wrench
    cfg = ObserverConfig(rest_offset_std_m=rest_std)
    a = run_observer(p.t_ns, p.position_m, w.t_ns, w.force_n, g, cfg, windows=windows, backend="numba")
    b = run_observer(p.t_ns, p.position_m, w.t_ns, w.force_n, g, cfg, windows=windows, backend="numpy")
    for name in ("stiffness_n_per_m", "stiffness_std_n_per_m", "damping_ns_per_m", "deformation_m", "force_n"):
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        ok = np.isfinite(x)
        assert ok.sum() > 500
        np.testing.assert_allclose(x[ok], y[ok], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(a.nis_force[2], b.nis_force[2], rtol=1e-9)


def test_phi_integrals_agree_across_series_limit() -> None:
    for x in (0.0999999, 0.1000001, -0.0999999, -0.1000001, 1e-9, -3.0, 5.0):
        a = M.phi_integrals(x, 0.01)
        b = K.phi_integrals(x, 0.01)
        np.testing.assert_allclose(a, b, rtol=1e-12)
    lo, hi = M.phi_integrals(0.0999999, 1.0), M.phi_integrals(0.1000001, 1.0)
    np.testing.assert_allclose(lo, hi, rtol=1e-5)


@pytest.mark.parametrize("relative", [False, True])
def test_prediction_matches_matrix_exponential(relative: bool) -> None:
    from scipy.linalg import expm

    state = np.array([0.002, 1500.0, 8.0, 2.5, 0.0])
    cov = np.diag([1e-9, 1e5, 10.0, 0.01, 0.0])
    psd = np.array([0.1, 4e6, 1.0, 10.0, 0.0])
    dt = 0.0037
    new_state, new_cov = M.predict(state, cov, dt, psd, relative)
    a = np.zeros((5, 5))
    a[0] = M.dynamics_row(state)
    qc = M.process_density(state, psd, relative)
    # Van Loan: discrete Q from the block exponential
    block = np.zeros((10, 10))
    block[:5, :5], block[:5, 5:], block[5:, 5:] = -a, qc, a.T
    e = expm(block * dt)
    phi = e[5:, 5:].T
    qd = phi @ e[:5, 5:]
    expected_cov = phi @ cov @ phi.T + qd
    scale = 1.0 / np.sqrt(np.maximum(np.diag(expected_cov), 1e-300))
    np.testing.assert_allclose(new_cov * np.outer(scale, scale), expected_cov * np.outer(scale, scale),
                               rtol=1e-9, atol=1e-12)
    # exact solution of (8) with K, D, f held
    f_over_k = state[3] / state[1]
    expected = f_over_k + (state[0] - f_over_k) * np.exp(-state[1] / state[2] * dt)
    assert new_state[0] == pytest.approx(expected, rel=1e-12)


def test_reference_matches_filterpy_synchronous() -> None:
    """Same model and data, pose and force at the same stamps; filterpy's discrete EKF with F, Q from
    the exact discretisation and the state propagated by (8)."""
    from filterpy.kalman import ExtendedKalmanFilter

    rng = np.random.default_rng(1)
    n = 400
    t_ns = np.cumsum(rng.integers(800_000, 1_200_000, n)).astype(np.int64)
    true_k, true_d = 2000.0, 15.0
    dx = 0.002 + 0.0003 * np.sin(np.arange(n) * 0.02)
    vel = np.gradient(dx, t_ns * 1e-9)
    f = true_k * dx + true_d * vel
    z_x = dx + rng.normal(0, 2e-5, n)
    z_f = f + rng.normal(0, 0.15, n)
    cfg = ObserverConfig()
    params = cfg.params(2, 1800.0)
    psd = np.array([*params[2:6], params[13]])
    rel = bool(params[14] > 0.5)  # the default: relative stiffness noise
    assert rel

    class Exact(ExtendedKalmanFilter):  # type: ignore[misc]
        dt_s = 0.0

        def predict_x(self, u: object = 0) -> None:
            state, _ = M.predict(self.x[:, 0], np.eye(5), self.dt_s, psd, rel)
            self.x = state.reshape(5, 1)

    ekf = Exact(dim_x=5, dim_z=2)
    ekf.x = np.array([[z_x[0]], [params[6]], [params[7]], [z_f[0]], [0.0]])
    ekf.P = M.initial_covariance(params)
    ekf.R = np.diag([params[0], params[1]])
    h = np.array([[1.0, 0, 0, 0, 1.0], [0, 0, 0, 1.0, 0]])
    mine_state = ekf.x[:, 0].copy()
    mine_cov = ekf.P.copy()
    for i in range(1, n):
        dt = (t_ns[i] - t_ns[i - 1]) * 1e-9
        # discretisation of (13) at the prior state: F = expm(A dt), Q = Q_d
        a = np.zeros((5, 5))
        a[0] = M.dynamics_row(ekf.x[:, 0])
        phi, _, _ = M.phi_integrals(a[0, 0], dt)
        zero_cov = np.zeros((5, 5))
        _, qd = M.predict(ekf.x[:, 0], zero_cov, dt, psd, rel)
        ekf.F = np.eye(5) + a * phi
        ekf.Q = qd
        ekf.dt_s = dt
        ekf.predict()
        ekf.update(np.array([[z_x[i]], [z_f[i]]]), HJacobian=lambda _x: h, Hx=lambda x: h @ x)
        mine_state, mine_cov = M.predict(mine_state, mine_cov, dt, psd, rel)
        mine_state, mine_cov, _ = M.update(mine_state, mine_cov, z_x[i], 0, params[0])
        mine_state, mine_cov, _ = M.update(mine_state, mine_cov, z_f[i], 3, params[1])
        assert mine_state[1] > params[10] and mine_state[2] > params[11]  # no projection in this case
        np.testing.assert_allclose(mine_state, ekf.x[:, 0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(mine_cov, ekf.P, rtol=1e-9, atol=1e-15)


def test_covariance_stays_symmetric_psd_and_parameters_positive() -> None:
    run, g, windows = _setup(2.0, seed=2, damping_knots=((0.0, 5.0),))
    p, w = run.pose, run.wrench
    cfg = ObserverConfig(process_psd=np.array([10.0, 1e8, 1e4, 100.0]), min_damping_ns_per_m=0.5)
    res = run_observer(p.t_ns, p.position_m, w.t_ns, w.force_n, g, cfg, windows=windows)
    k = res.stiffness_n_per_m[:, 2]
    ok = np.isfinite(k)
    assert (k[ok] >= 1.0).all() and (res.damping_ns_per_m[ok, 2] >= 0.5).all()
    assert np.isfinite(res.stiffness_std_n_per_m[ok, 2]).all()
    # symmetric PSD after a long run of Joseph updates (reference, step by step)
    params = cfg.params(2)
    state = np.array([0.002, 1000.0, 20.0, 2.0, 0.0])
    cov = M.initial_covariance(params)
    rng = np.random.default_rng(0)
    psd = np.array([*params[2:6], params[13]])
    for _ in range(300):
        state, cov = M.predict(state, cov, 0.001, psd)
        state, cov, _ = M.update(state, cov, 0.002 + rng.normal(0, 2e-5), 0, params[0])
        state, cov, _ = M.update(state, cov, 2.0 + rng.normal(0, 0.15), 3, params[1])
        assert np.array_equal(cov, cov.T)
        assert np.linalg.eigvalsh(cov).min() >= -1e-12 * np.abs(cov).max()


def test_breakdown_restarts_instead_of_nan() -> None:
    t = np.arange(200, dtype=np.int64) * 1_000_000
    kind = np.tile(np.array([0, 1], dtype=np.int8), 100)
    z = np.where(kind == 0, 0.002, 2.0)
    z[101] = 1e308  # absurd force sample -> non-finite covariance
    pose_row = np.where(kind == 0, np.arange(200) // 2, -1).astype(np.int64)
    params = ObserverConfig().params(2)
    states, _, _, codes = K.run_axis(t, kind, z, np.ones(200, dtype=np.bool_), pose_row, 100, params)
    assert (codes == K.RESTART_BREAKDOWN).any()
    assert np.isfinite(states[1:]).all()


def test_online_observer_matches_offline() -> None:
    run, g, windows = _setup(1.5, seed=4)
    p, w = run.pose, run.wrench
    cfg = ObserverConfig()
    # the online filter is causal: compared with the offline forward pass (no backward smoothing)
    offline = run_observer(p.t_ns, p.position_m, w.t_ns, w.force_n, g, cfg, windows=[(windows[0][0], None)],
                           smooth=False)
    online = OnlineObserver(cfg, g, windows[0][0])
    events = sorted([(int(t), 0, i) for i, t in enumerate(p.t_ns)] + [(int(t), 1, i) for i, t in enumerate(w.t_ns)])
    k_online = np.full(len(p.t_ns), np.nan)
    for t, kind, i in events:
        if kind == 0:
            online.update_position(t, p.position_m[i])
            k_online[i] = online.stiffness_n_per_m[2]
        else:
            online.update_force(t, w.force_n[i])
    ok = np.isfinite(offline.stiffness_n_per_m[:, 2])
    np.testing.assert_allclose(k_online[ok], offline.stiffness_n_per_m[ok, 2], rtol=1e-9)


def test_free_space_axes_are_nan() -> None:
    run, g, windows = _setup(1.5, seed=0)
    p, w = run.pose, run.wrench
    res = run_observer(p.t_ns, p.position_m, w.t_ns, w.force_n, g, ObserverConfig(), windows=windows)
    assert np.isnan(res.stiffness_n_per_m[:, :2]).all()
    before = p.t_ns < windows[0][0]
    assert np.isnan(res.stiffness_n_per_m[before, 2]).all()
    assert [r.reason for r in res.restarts] == ["contact"]
    assert isinstance(g, ContactGeometry)


def test_step_detection_speeds_up_settling_and_keeps_the_estimate_quiet() -> None:
    """With a small ν_K the estimate is quiet but slow after a step; the innovation test restores the speed."""
    from deftrack_cli.metrics import segment_metrics, truth_at
    from deftrack_cli.model import Role

    knots = ((0.0, 3000.0), (3.5, 3000.0), (3.5, 600.0), (6.0, 600.0))
    run, g, windows = _setup(6.0, seed=3, stiffness_knots=knots)
    p, w, truth = run.pose, run.wrench, run.require(Role.TRUTH_STIFFNESS)
    t_s = (p.t_ns - run.start_ns) * 1e-9
    settle = {}
    for ratio in (0.0, 4.0):
        cfg = ObserverConfig(step_nis_ratio=ratio)
        out = run_observer(p.t_ns, p.position_m, w.t_ns, w.force_n, g, cfg, windows=windows)
        segs = segment_metrics(t_s, out.stiffness_n_per_m[:, 2], truth_at(p.t_ns, truth.t_ns, truth.values)[:, 2])
        settle[ratio] = segs[1].settling_time_s
        assert segs[1].steady_state_error < 0.01
    assert settle[4.0] is not None and settle[4.0] < 0.3
    assert settle[0.0] is None or settle[0.0] > 2 * settle[4.0]


@pytest.mark.parametrize("floor", [0.0, 100.0])
def test_relative_noise_floor_frees_an_estimate_stuck_at_its_bound(floor: float) -> None:
    """Relative stiffness noise (and inflation) at K̂_e = K_min is worth (K_min)²: nothing moves it unless floored."""
    run, g, windows = _setup(4.0, seed=2, stiffness_knots=((0.0, 1000.0),))
    p, w = run.pose, run.wrench
    g = replace(g, fitted_stiffness_n_per_m=np.full(3, 1.0))  # collapsed onto the projection bound
    cfg = ObserverConfig(stiffness_noise_floor_n_per_m=floor, initial_stiffness_std_n_per_m=1.0)
    out = run_observer(p.t_ns, p.position_m, w.t_ns, w.force_n, g, cfg, windows=windows)
    final = float(np.nanmean(out.stiffness_n_per_m[-500:, 2]))
    if floor > 0:
        assert abs(final - 1000.0) < 30.0
    else:
        assert final < 100.0


@pytest.mark.parametrize(("n", "width"), [(500, 31), (31, 31), (7, 3), (100, 1)])
def test_box_mean_is_the_centred_moving_average(n: int, width: int) -> None:
    from deftrack_cli.observer import _box_mean

    values = np.random.default_rng(n).normal(0.0, 50.0, n)
    np.testing.assert_allclose(_box_mean(values, width), np.convolve(values, np.ones(width) / width, mode="same"),
                               rtol=0, atol=1e-10)
