"""The simulated robot alone: impedance law (4)-(5) in series with a Kelvin-Voigt body (6)."""

from __future__ import annotations

import numpy as np
import pytest

from deftrack_cli.sim.config import SimConfig
from deftrack_cli.sim.robot import ImpedanceGains, SimWorld, orientation_error
from deftrack_cli.sim.scenarios import kelvin_voigt_force_n


@pytest.mark.parametrize("k_env", [500.0, 2000.0, 5000.0])
def test_static_contact_force_is_the_series_spring_value(k_env: float) -> None:
    k_robot = 1000.0
    gains = ImpedanceGains(np.full(3, k_robot), np.full(3, 100.0), np.full(3, 60.0), np.full(3, 0.25), 0.5)
    world = SimWorld(gains, model_period_steps=SimConfig().model_period_steps)
    try:
        start = world.state.position_m
        surface_z = start[2] - 0.001
        penetration = 0.004  # commanded: the reference is this far below the surface
        x0 = (start[0], start[1], surface_z - penetration)
        q0 = world.state.quaternion_xyzw
        forces = []
        for _ in range(2500):
            s = world.state
            f = kelvin_voigt_force_n(surface_z - s.position_m[2], -s.velocity_m_s[2], k_env, 20.0)
            world.step(x0, q0, (0.0, 0.0, f))
            forces.append(f)
        expected = k_robot * k_env / (k_robot + k_env) * penetration
        assert np.mean(forces[-200:]) == pytest.approx(expected, rel=0.01)
        # the tool stays on its line: no lateral drift, no rotation
        assert abs(world.state.position_m[0] - start[0]) < 1e-4
        assert np.linalg.norm(orientation_error(world.state.quaternion_xyzw, q0)) < 1e-3
    finally:
        world.close()


def test_free_space_holds_the_reference_without_chatter() -> None:
    gains = ImpedanceGains(np.full(3, 1000.0), np.full(3, 100.0), np.full(3, 60.0), np.full(3, 0.25), 0.5)
    world = SimWorld(gains, model_period_steps=SimConfig().model_period_steps)
    try:
        start, q0 = world.state.position_m, world.state.quaternion_xyzw
        target = (start[0] + 0.01, start[1] - 0.005, start[2] - 0.01)
        wrist = []
        for _ in range(3500):
            s = world.step(target, q0, read_joints=True)
            wrist.append(s.dq_rad_s[-1])
        assert np.allclose(world.state.position_m, target, atol=1e-5)  # gravity compensated
        # no 500 Hz wrist chatter: the light last joint has come to rest
        assert max(np.abs(wrist[-500:])) < 1e-3
    finally:
        world.close()


def test_kelvin_voigt_is_unilateral() -> None:
    assert kelvin_voigt_force_n(-0.001, 0.0, 1000.0, 10.0) == 0.0
    assert kelvin_voigt_force_n(0.002, 0.0, 1000.0, 10.0) == pytest.approx(2.0)
    assert kelvin_voigt_force_n(0.002, 0.1, 1000.0, 10.0) == pytest.approx(3.0)
    assert kelvin_voigt_force_n(0.001, -1.0, 1000.0, 10.0) == 0.0  # never pulls


def test_a_joint_at_its_limit_stops_the_run_with_one_sentence() -> None:
    from dataclasses import replace

    from deftrack_cli.errors import SimError

    gains = ImpedanceGains(np.full(3, 1000.0), np.full(3, 100.0), np.full(3, 60.0), np.full(3, 0.25), 0.5)
    world = SimWorld(gains)
    try:
        # the iiwa's limits, read from its URDF (pybullet's solver does not get them: check() does)
        assert len(world.joint_limits_rad) == len(world.joints) == 7
        assert world.joint_limits_rad[1] == pytest.approx((-2.0944, 2.0944), abs=1e-4)
        world.check(0.5)  # the home pose is well inside
        q = list(world.state.q_rad)
        q[3] = -2.2
        world.state = replace(world.state, q_rad=tuple(q))
        with pytest.raises(SimError, match=r"joint lbr_iiwa_joint_4 reached its limit .* at t = 1\.250 s"):
            world.check(1.25)
    finally:
        world.close()


def test_the_environment_force_through_the_joints_is_what_pybullet_applies_at_the_tcp() -> None:
    """J_vᵀ·f added to the torques (what step() does) moves the robot as applyExternalForce at the TCP."""
    gains = ImpedanceGains(np.full(3, 1000.0), np.full(3, 100.0), np.full(3, 60.0), np.full(3, 0.25), 0.5)
    folded, applied = SimWorld(gains, model_period_steps=1), SimWorld(gains, model_period_steps=1)
    try:
        x0, q0 = folded.state.position_m, folded.state.quaternion_xyzw
        force = (2.0, -1.0, 6.0)
        for _ in range(400):
            folded.step(x0, q0, force)
            pb = applied.pb
            pb.applyExternalForce(applied.robot, applied.ee_link, force, applied.state.position_m, pb.WORLD_FRAME,
                                  physicsClientId=applied.client)
            applied.step(x0, q0)
        moved = np.subtract(folded.state.position_m, x0)
        assert np.linalg.norm(moved) > 2e-3  # the force really pushed the tool (about f / K)
        np.testing.assert_allclose(folded.state.position_m, applied.state.position_m, rtol=0, atol=1e-7)
    finally:
        folded.close()
        applied.close()
