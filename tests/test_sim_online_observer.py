"""The simulator's online observer: batched kernel calls give exactly the per-sample filter."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from deftrack_cli.contact import ContactGeometry
from deftrack_cli.observer import ObserverConfig, OnlineObserver, Restart
from deftrack_cli.observer import kernel as K


class PerSampleObserver:
    """The reference: one predict / update / project / health check per sample, in Python."""

    def __init__(self, config: ObserverConfig, geometry: ContactGeometry, t0_ns: int) -> None:
        self.g, self.t0_ns = geometry, t0_ns
        self.params = {a: config.params(a, geometry.fitted_stiffness_n_per_m[a]) for a in geometry.axes}
        self.means = {a: np.zeros(7) for a in geometry.axes}  # the step detector's (kernel.adapt)
        self.state = {a: np.zeros(K.N) for a in geometry.axes}
        self.cov = {a: np.zeros((K.N, K.N)) for a in geometry.axes}
        self.last: dict[int, Any] = {}
        self.running, self.t_prev = False, 0
        self.restarts: list[Restart] = []

    def sample(self, t_ns: int, index: int, value: np.ndarray) -> None:
        if not np.isfinite(value).all():
            return
        row = value.reshape(1, 3)
        self.last[index] = (self.g.deformation_m(row) if index == 0 else self.g.environment_force_n(row))[0]
        if t_ns < self.t0_ns or len(self.last) < 2:
            return
        x, f = self.last[0], self.last[3]
        if not self.running:
            for a in self.g.axes:
                K.initialise(self.state[a], self.cov[a], float(x[a]), float(f[a]), self.params[a])
                self.means[a][:] = 0.0
                self.restarts.append(Restart(t_ns, a, "contact"))
            self.running, self.t_prev = True, t_ns
            return
        dt_s = (t_ns - self.t_prev) * 1e-9
        self.t_prev = max(self.t_prev, t_ns)
        for a in self.g.axes:
            s, p, par = self.state[a], self.cov[a], self.params[a]
            K.predict(s, p, dt_s, par)
            nis = K.update(s, p, float(self.last[index][a]), index, float(par[0] if index == 0 else par[1]))
            K.project(s, par)
            K.adapt(s, p, nis, index == 0, max(dt_s, 0.0), par, self.means[a])
            if not K.healthy(s, p):
                K.initialise(s, p, float(x[a]), float(f[a]), par)
                self.means[a][:] = 0.0
                self.restarts.append(Restart(t_ns, a, "breakdown"))


def _samples(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A Kelvin-Voigt contact on x, y, z with noise, a stiffness step, NaN samples and an absurd force."""
    rng = np.random.default_rng(seed)
    t = 1_700_000_000_000_000_000 + 1_000_000 * np.arange(n, dtype=np.int64)
    depth = 0.002 + 0.001 * np.sin(np.linspace(0.0, 6.0, n))[:, None] * np.array([1.0, 0.5, 2.0])
    k = np.where(np.arange(n)[:, None] < n // 2, 1500.0, 3000.0) * np.array([1.0, 2.0, 0.7])
    rest = np.array([0.5, -0.1, 0.3])
    position = rest + depth * np.array([1.0, -1.0, -1.0]) + rng.normal(0, 1e-5, (n, 3))
    force = -(k * depth) * np.array([1.0, -1.0, -1.0]) + rng.normal(0, 0.15, (n, 3))  # on the tool
    valid = np.ones(n, dtype=bool)
    valid[1::3] = False  # a slower F/T sensor on some rows
    position[37] = np.nan
    force[52, 1] = np.inf
    force[n // 2 + 50] = 1e308  # a numerical breakdown of every axis
    valid[n // 2 + 50] = True
    return t, position, force, valid


def _geometry() -> ContactGeometry:
    return ContactGeometry(np.array([0.5, -0.1, 0.3]), np.array([0.0, 0.0, -1.0]), (0, 1, 2),
                           np.array([1.0, -1.0, -1.0]), -1.0, np.array([0.05, -0.02, 0.1]), 0,
                           np.array([1400.0, np.nan, 1200.0]))


def _assert_same(online: OnlineObserver, ref: PerSampleObserver) -> None:
    online.flush()
    for a in ref.g.axes:
        np.testing.assert_array_equal(online._state[a], ref.state[a])
        np.testing.assert_array_equal(online._cov[a], ref.cov[a])
    assert [(r.t_ns, r.axis, r.reason) for r in online.restarts] == [(r.t_ns, r.axis, r.reason)
                                                                       for r in ref.restarts]


@pytest.mark.parametrize("batch_rows", [1, 7, 10, 1000])
def test_batched_rows_equal_one_update_per_sample(batch_rows: int) -> None:
    t, position, force, valid = _samples(700)
    t0 = int(t[20])
    online = OnlineObserver(ObserverConfig(), _geometry(), t0)
    ref = PerSampleObserver(ObserverConfig(), _geometry(), t0)
    for start in range(0, len(t), batch_rows):
        online.update_rows(t, position, force, None, valid, start, min(start + batch_rows, len(t)))
        for i in range(start, min(start + batch_rows, len(t))):
            ref.sample(int(t[i]), 0, position[i])
            if valid[i]:
                ref.sample(int(t[i]), 3, force[i])
        _assert_same(online, ref)
    assert any(r.reason == "breakdown" for r in ref.restarts)
    assert np.isfinite(online.stiffness_n_per_m).all()


def test_per_sample_calls_flushed_when_read_equal_the_reference_and_restart_works() -> None:
    t, position, force, valid = _samples(400, seed=1)
    online = OnlineObserver(ObserverConfig(), _geometry(), int(t[0]))
    ref = PerSampleObserver(ObserverConfig(), _geometry(), int(t[0]))
    for i in range(len(t)):
        if i == 200:  # contact regained: both start again at the next sample
            online.restart()
            ref.running = False
        online.update_position(int(t[i]), position[i])
        ref.sample(int(t[i]), 0, position[i])
        if valid[i]:
            online.update_force(int(t[i]), force[i])
            ref.sample(int(t[i]), 3, force[i])
        if i % 13 == 0:
            _assert_same(online, ref)
    _assert_same(online, ref)
    assert [r.reason for r in online.restarts].count("contact") == 6  # 3 axes, twice
    np.testing.assert_array_equal(online.stiffness_n_per_m, [ref.state[a][1] for a in range(3)])


def test_nothing_before_the_start_time() -> None:
    t, position, force, _ = _samples(200)
    online = OnlineObserver(ObserverConfig(), _geometry(), int(t[-1]) + 1)
    online.update_rows(t, position, force)
    assert not online.running
    assert np.isnan(online.stiffness_n_per_m).all()
