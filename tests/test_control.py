from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from deftrack_cli.control import ControlConfig, ControlLaw, force_setpoint, reference_update, replay_control
from deftrack_cli.errors import ConfigError


def test_equations_1_and_2() -> None:
    k = np.array([2000.0, np.nan, 500.0])
    f_d = force_setpoint(k, np.array([0.002, 0.002, 0.004]))
    np.testing.assert_allclose(f_d[[0, 2]], [4.0, 2.0])
    dx = reference_update(np.array([4.0, 0.0, 2.0]), np.array([3.0, 0.0, 2.5]), np.array([0.5, 1, 1]),
                          np.array([1000.0, 1000.0, 2000.0]))
    np.testing.assert_allclose(dx, [0.0005, 0.0, -0.00025])


def test_resolve_sources_and_bad_values() -> None:
    meta = {"deftrack.robot_stiffness_n_per_m": "800,900,1000", "deftrack.kp": "0.5,0.5,0.5"}
    cfg = ControlConfig.resolve({"period_s": 0.02, "kp": [], "robot_stiffness_n_per_m": []}, meta, 0.003)
    np.testing.assert_array_equal(cfg.robot_stiffness_n_per_m, [800, 900, 1000])
    assert cfg.sources["kp"].startswith("log metadata")
    assert cfg.sources["desired_deformation_m"] == "--deformation"
    cfg2 = ControlConfig.resolve({"robot_stiffness_n_per_m": [1500.0]}, meta)
    assert cfg2.sources["robot_stiffness_n_per_m"] == "config"
    assert cfg2.sources["desired_deformation_m"].startswith("default")
    with pytest.raises(ConfigError):
        ControlConfig.resolve({"period_s": 5.0})


def test_control_law_runs_at_its_period_with_zoh() -> None:
    law = ControlLaw(ControlConfig(period_s=0.01), t0_ns=0)
    normal = np.array([0.0, 0.0, -1.0])
    ticks = [t for t in range(0, 50_000_000, 1_000_000)
             if law.step(t, np.array([np.nan, np.nan, 1000.0]), np.array([0, 0, 1.0]), normal) is not None]
    assert ticks == [0, 10_000_000, 20_000_000, 30_000_000, 40_000_000]
    out = law.last_update_m
    # f_d = 1000 * 0.002 = 2 N > 1 N: move further into the environment, i.e. -z
    assert out[2] == pytest.approx(-1.0 / 1000.0) and out[0] == 0.0


def test_replay_matches_stepping_the_law() -> None:
    t = np.arange(0, 200) * 1_000_000 + 123
    k = np.full((200, 3), np.nan)
    k[:, 2] = np.linspace(800, 1200, 200)
    f = np.zeros((200, 3))
    f[:, 2] = np.linspace(1.0, 2.5, 200)
    cfg = ControlConfig(period_s=0.015)
    normal = np.array([0, 0, -1.0])
    replay = replay_control(t, k, f, normal, cfg, np.array([0.1, 0.2, 0.3]))
    law = ControlLaw(cfg, int(t[0]))
    x0 = np.array([0.1, 0.2, 0.3])
    for i in range(200):
        up = law.step(int(t[i]), k[i], f[i], normal)
        if up is not None:
            x0 = x0 + up
        np.testing.assert_allclose(replay.ref_pose_m[i], x0)
    assert np.isnan(replay.force_setpoint_n[:, 0]).all()
    assert len(replay.tick_t_ns) == 14


def _numpy_replay(t_ns: Any, k: Any, f: Any, normal: Any, config: ControlConfig, x0_start: Any,
                  start_ns: int | None = None) -> tuple[Any, ...]:
    """The vectorised numpy replay that the compiled one replaced (the reference, bit for bit)."""
    n = len(t_ns)
    f_d, upd, ref = (np.full((n, 3), np.nan) for _ in range(3))
    finite = np.isfinite(k).any(axis=1)
    if not finite.any():
        return f_d, upd, ref, np.zeros(0, np.int64)
    first = int(t_ns[np.argmax(finite)]) if start_ns is None else int(start_ns)
    i0 = int(np.searchsorted(t_ns, first))
    period_ns = round(config.period_s * 1e9)
    bins = (t_ns[i0:] - first) // period_ns
    tick = np.ones(len(bins), dtype=bool)
    tick[1:] = bins[1:] != bins[:-1]
    rows = np.flatnonzero(tick) + i0
    held = np.cumsum(tick) - 1
    signs = np.where(normal < 0, -1.0, 1.0)
    gain = np.asarray(config.kp) / np.asarray(config.robot_stiffness_n_per_m)
    desired = np.asarray(config.desired_deformation_m)
    for a in range(3):
        kt, ft = k[rows, a], f[rows, a]
        valid = np.isfinite(kt) & np.isfinite(ft)
        fd_t = np.where(valid, np.where(valid, kt, 0.0) * desired[a], np.nan)
        dx = gain[a] * (np.where(valid, fd_t, 0.0) - np.where(valid, ft, 0.0))
        up_t = np.where(valid, dx * signs[a], 0.0)
        x0_t = x0_start[a] + np.cumsum(up_t)
        est = np.isfinite(k[i0:, a])
        f_d[i0:, a] = np.where(est, fd_t[held], np.nan)
        upd[i0:, a] = np.where(est, up_t[held], np.nan)
        ref[i0:, a] = x0_t[held]
    return f_d, upd, ref, t_ns[rows]


def test_compiled_replay_equals_the_numpy_replay_bit_for_bit() -> None:
    rng = np.random.default_rng(21)
    for case in range(300):
        n = int(rng.integers(1, 150))
        t = 1_700_000_000_000_000_000 + np.cumsum(rng.integers(1, 4_000_000, n)).astype(np.int64)
        k = 1000 + rng.random((n, 3)) * 3000
        f = rng.standard_normal((n, 3))
        k[rng.random((n, 3)) < 0.2] = np.nan
        f[rng.random((n, 3)) < 0.05] = np.inf
        if case % 4 == 0:
            k[: n // 2] = np.nan
        if case % 9 == 0:
            k[:] = np.nan
        cfg = ControlConfig(period_s=float(rng.choice([0.001, 0.002, 0.01, 0.0033])))
        start = None if case % 3 else int(t[rng.integers(0, n)] + rng.integers(-5, 5))
        normal, x0 = rng.standard_normal(3), rng.standard_normal(3)
        got = replay_control(t, k, f, normal, cfg, x0, start_ns=start)
        want = _numpy_replay(t, k, f, normal, cfg, x0, start_ns=start)
        for value, expected in zip((got.force_setpoint_n, got.ref_update_m, got.ref_pose_m, got.tick_t_ns), want,
                                   strict=True):
            assert value.tobytes() == np.asarray(expected).tobytes()
