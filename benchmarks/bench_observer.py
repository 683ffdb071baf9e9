"""Observer speed: numba kernel vs numpy reference vs filterpy on the same 1,000,000-sample run.

The numba kernel runs all 1,000,000 events; the numpy reference and filterpy are timed on the
first ``--subset`` events and extrapolated per step (said in the output).  filterpy's
ExtendedKalmanFilter is discrete: each step computes F = expm(A dt) and Q_d with the same closed
forms (numpy) and propagates the state with (8), then a scalar update (dim_z = 1), which is how a
user would run this model with it.

    python benchmarks/bench_observer.py [--events 1000000] [--subset 20000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def make_events(n_events: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Pose 1 kHz + wrench 500 Hz (jittered), Kelvin-Voigt with stiffness steps; n_events merged samples."""
    rng = np.random.default_rng(seed)
    duration = n_events / 1500.0
    base_p = np.arange(0, duration, 0.001)
    base_w = np.arange(0.00037, duration, 0.002)
    tp = np.sort(base_p + rng.normal(0, 30e-6, len(base_p)))
    tw = np.sort(base_w + rng.normal(0, 30e-6, len(base_w)))
    k = lambda t: np.where((t // 5) % 2 == 0, 1000.0, 3000.0)  # noqa: E731
    d = lambda t: 0.002 + 0.0003 * np.sin(2 * np.pi * t)  # noqa: E731
    v = lambda t: 0.0003 * 2 * np.pi * np.cos(2 * np.pi * t)  # noqa: E731
    zx = d(tp) + rng.normal(0, 20e-6, len(tp))
    zf = k(tw) * d(tw) + 20 * v(tw) + rng.normal(0, 0.15, len(tw))
    t = np.concatenate([tp, tw])
    kind = np.concatenate([np.zeros(len(tp), np.int8), np.ones(len(tw), np.int8)])
    z = np.concatenate([zx, zf])
    order = np.lexsort((kind, t))[:n_events]
    t_ns = np.round(t[order] * 1e9).astype(np.int64)
    kind = kind[order]
    pose_row = np.where(kind == 0, np.cumsum(kind == 0) - 1, -1).astype(np.int64)
    return t_ns, kind, z[order], pose_row, int((kind == 0).sum())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=1_000_000)
    parser.add_argument("--subset", type=int, default=20_000)
    args = parser.parse_args()

    from filterpy.kalman import ExtendedKalmanFilter

    from deftrack_cli.observer import ObserverConfig, kernel, model

    t_ns, kind, z, pose_row, n_pose = make_events(args.events)
    params = ObserverConfig().params(2, 1000.0)
    active = np.ones(len(t_ns), dtype=np.bool_)
    kernel.run_axis(t_ns[:100], kind[:100], z[:100], active[:100], pose_row[:100], n_pose, params)  # compile/load
    start = time.perf_counter()
    states, _, _, _ = kernel.run_axis(t_ns, kind, z, active, pose_row, n_pose, params)
    numba_s = time.perf_counter() - start
    numba_ns = numba_s / len(t_ns) * 1e9

    m = min(args.subset, len(t_ns))
    sub_rows = np.where(pose_row[:m] >= 0, np.arange(m), -1)
    start = time.perf_counter()
    ref_states, _, _, _ = model.run_axis(t_ns[:m], kind[:m], z[:m], active[:m], sub_rows, m, params)
    numpy_ns = (time.perf_counter() - start) / m * 1e9
    idx = np.flatnonzero(pose_row[:m] >= 0)
    ref_k, nb_k = ref_states[idx, 1], states[pose_row[idx], 1]
    ok = np.isfinite(ref_k) & np.isfinite(nb_k)
    agree = float(np.max(np.abs(ref_k[ok] / nb_k[ok] - 1))) if ok.any() else float("nan")

    psd = np.array([*params[2:6], params[13]])
    rel = bool(params[14] > 0.5)

    class Exact(ExtendedKalmanFilter):  # type: ignore[misc]
        dt_s = 0.0

        def predict_x(self, u: object = 0) -> None:
            state, _ = model.predict(self.x[:, 0], np.zeros((5, 5)), self.dt_s, psd, rel)
            self.x = state.reshape(5, 1)

    ekf = Exact(dim_x=5, dim_z=1)
    ekf.x = np.array([[z[0]], [params[6]], [params[7]], [z[1]], [0.0]])
    ekf.P = model.initial_covariance(params)
    h_pose = np.array([[1.0, 0, 0, 0, 1.0]])
    h_force = np.array([[0, 0, 0, 1.0, 0]])
    mf = min(m, 10_000)
    start = time.perf_counter()
    for i in range(1, mf):
        dt = (t_ns[i] - t_ns[i - 1]) * 1e-9
        a = np.zeros((5, 5))
        a[0] = model.dynamics_row(ekf.x[:, 0])
        phi, _, _ = model.phi_integrals(a[0, 0], dt)
        _, qd = model.predict(ekf.x[:, 0], np.zeros((5, 5)), dt, psd, rel)
        ekf.F, ekf.Q, ekf.dt_s = np.eye(5) + a * phi, qd, dt
        ekf.predict()
        h = h_pose if kind[i] == 0 else h_force
        ekf.update(np.array([[z[i]]]), HJacobian=lambda _x, h=h: h, Hx=lambda x, h=h: h @ x,
                   R=params[0] if kind[i] == 0 else params[1])
    filterpy_ns = (time.perf_counter() - start) / (mf - 1) * 1e9

    print(f"events: {len(t_ns):,} (pose {n_pose:,} at 1 kHz + wrench at 500 Hz, one axis)")
    print(f"numba kernel     {numba_ns:10.1f} ns/step   ({numba_s:.3f} s for all {len(t_ns):,} events)")
    print(f"numpy reference  {numpy_ns:10.1f} ns/step   (timed on the first {m:,} events, extrapolated)")
    print(f"filterpy EKF     {filterpy_ns:10.1f} ns/step   (timed on the first {mf:,} events, extrapolated)")
    print(f"ratios: numpy/numba = {numpy_ns / numba_ns:.0f}x, filterpy/numba = {filterpy_ns / numba_ns:.0f}x "
          f"(target >= 150x)")
    print(f"numba vs numpy stiffness over the subset: max relative difference {agree:.2e}")


if __name__ == "__main__":
    main()
