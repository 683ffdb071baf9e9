from __future__ import annotations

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
